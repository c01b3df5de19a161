"""The baseline that never tunes: the same weights at every repetition.

``FixedWeightsTuner(q, r)`` runs its weights from the first repetition on (``reset`` with them)
and proposes them again at every step (purpose ``"fixed"``). It is what a line does without a
tuner: identity weights, or weights found once on the nominal plant (by a landscape sweep, by
offline Bayesian optimisation: the paper's Controller 1) and then left alone.
"""

from __future__ import annotations

from typing import Any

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

    Raises:
        ValueError: If the weights are outside the bounds or of the wrong shape.
    """

    def __init__(self, q_diag: ArrayLike = (1.0,) * 3, r_diag: ArrayLike = (1.0,) * 6, name: str = "fixed") -> None:
        super().__init__()
        self._action = wmap.weights_to_action(q_diag, r_diag)  # validates
        # the weights the action selects (equal to the given ones to round-off): reset and step run the same
        q, r = wmap.action_to_weights(self._action)
        self._weights = {"Q": q.tolist(), "R": r.tolist()}
        self.name = name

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
        return {"Q": list(self._weights["Q"]), "R": list(self._weights["R"])}
