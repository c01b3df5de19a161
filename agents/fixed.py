"""The baseline that never tunes: the same weights at every repetition.

``FixedWeightsTuner(q, r)`` runs its weights from the first repetition on (``reset`` with them)
and proposes them again at every step (purpose ``"fixed"``). It is what a line does without a
tuner: identity weights, or weights found once on the nominal plant (by a landscape sweep, by
offline Bayesian optimisation: the paper's Controller 1) and then left alone.

On ``TetraWinding-v1`` the weights carry the pose weights as well: ``pose=None`` holds the env's
initial pose (``env.unwrapped.config.initial_weights()["pose"]``, ``(0.1, 1.0)`` by default),
``pose=(w_axis, w_posture)`` fixes them; a ``pose`` given on a v0 env is refused when the run starts.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.base import Tuner
from winding_env.envs import weights as wmap

FloatArray = NDArray[np.float64]


class FixedWeightsTuner(Tuner):
    """Always the same weights.

    Args:
        q_diag: diag(Q), 3 values inside the bounds (default identity).
        r_diag: diag(R), 6 values inside the bounds (default identity).
        name: Name in result files.
        pose: ``[w_axis, w_posture]`` inside their bounds (v1 only), or None: the env's initial pose on
            v1, nothing on v0.

    Raises:
        ValueError: If the weights are outside the bounds or of the wrong shape; at :meth:`run`, if
            ``pose`` is given and the env's action has no pose weights (``TetraWinding-v0``).
    """

    def __init__(self, q_diag: ArrayLike = (1.0,) * 3, r_diag: ArrayLike = (1.0,) * 6, name: str = "fixed",
                 pose: ArrayLike | None = None) -> None:
        super().__init__()
        self._action = wmap.weights_to_action(q_diag, r_diag)  # validates
        # the weights the action selects (equal to the given ones to round-off): reset and step run the same
        q, r = wmap.action_to_weights(self._action)
        self._weights: dict[str, list[float]] = {"Q": q.tolist(), "R": r.tolist()}
        self._pose: list[float] | None = None
        if pose is not None:
            a = wmap.V1_MAP.to_action({"Q": q, "R": r, "pose": pose})  # validates
            self._pose = wmap.V1_MAP.to_weights(a)["pose"].tolist()
        self._base_weights = dict(self._weights)
        self._base_action = self._action
        self.name = name

    def setup(self, env: gym.Env[Any, Any], seed: int | None) -> None:
        """Fit the weights to the env: on v1 the pose (given, else the env's initial one); a pose on v0 is refused."""
        if self._pose is not None and not self.action_map.pose:
            raise ValueError("FixedWeightsTuner(pose=...) needs an env whose action carries the pose weights "
                             "(TetraWinding-v1); this env's action has none")
        self._weights = self.full_weights({**self._base_weights, **({"pose": self._pose} if self._pose else {})})
        if self.action_map.pose:
            self._action = self.action_map.to_action(self._weights)
            self._weights = {k: v.tolist() for k, v in self.action_map.to_weights(self._action).items()}
        else:  # v0: the action and weights of the constructor, exactly
            self._action, self._weights = self._base_action, dict(self._base_weights)

    def initial_weights(self) -> dict[str, list[float]] | None:
        """The fixed weights, from the first repetition on."""
        return {k: list(v) for k, v in self._weights.items()}

    def ask(self) -> FloatArray:
        """The fixed weights again."""
        self.purpose = "fixed"
        return self._action.copy()

    def tell(self, action: FloatArray, obs: FloatArray, reward: float, info: dict[str, Any]) -> None:
        """Nothing to learn."""

    def final_weights(self) -> dict[str, list[float]] | None:
        """The fixed weights."""
        return {k: list(v) for k, v in self._weights.items()}

    def config_dict(self) -> dict[str, Any]:
        """The weights."""
        return {k: list(v) for k, v in self._weights.items()}
