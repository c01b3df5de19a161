"""Any weight tuner with the feedforward learner beside it: :class:`FeedforwardTuner`.

The weights are the wrapped tuner's: every ``ask``, ``tell``, stopping rule and held weight is its own.
Beside it, the learner (:class:`~agents.feedforward.learner.FeedforwardLearner`) reads the error
trajectory of every repetition in ``tell`` (``info["tracking_error"]``) and hands the env the correction
of the next one: with ``env.unwrapped.set_correction`` before a ``step``, in the ``reset`` options
(:meth:`reset_options`) before a new episode's first repetition. The learner keeps learning while the
wrapped tuner holds its weights (:attr:`learns_while_holding`): every repetition is a real part, and
every one teaches the correction.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from agents.base import Evaluation, Tuner
from agents.feedforward.config import FeedforwardConfig
from agents.feedforward.learner import FeedforwardLearner

FloatArray = NDArray[np.float64]


class FeedforwardTuner(Tuner):
    """``base``'s weights, and a feedforward correction of the reference learnt across repetitions.

    Args:
        base: The weight tuner (any :class:`~agents.base.Tuner`; e.g. :class:`~agents.fixed.FixedWeightsTuner`
            with the nominal-best weights).
        config: The learner's configuration (default :class:`FeedforwardConfig`).
        name: Name in result files (default ``"ff-" + base.name``).

    Raises:
        ValueError: At :meth:`run`, if the env has no ``set_correction`` (not a ``TetraWinding`` env).
    """

    learns_while_holding = True

    def __init__(self, base: Tuner, config: FeedforwardConfig | None = None, name: str | None = None) -> None:
        super().__init__()
        if not isinstance(base, Tuner):
            raise ValueError(f"FeedforwardTuner wraps a Tuner, got {type(base).__name__}")
        self.base = base
        self.config = config if config is not None else FeedforwardConfig()
        self.learner = FeedforwardLearner(self.config)
        self.name = name if name is not None else f"ff-{base.name}"
        self._env: Any = None

    # ------------------------------------------------------------------ the env and the wrapped tuner
    def setup(self, env: gym.Env[Any, Any], seed: int | None) -> None:
        """Bind the wrapped tuner to ``env`` as its own run would, start the learner afresh."""
        if not callable(getattr(env.unwrapped, "set_correction", None)):
            raise ValueError("the feedforward learner needs an env with set_correction (TetraWinding-v0 or -v1)")
        self._env = env.unwrapped
        self.learner = FeedforwardLearner(self.config)
        self.base._env_ref = env
        self.base._bind_env(env)
        self.base.setup(env, seed)

    def reset_options(self) -> dict[str, Any]:
        """The wrapped tuner's, and the current correction (a ``reset`` clears the env's)."""
        return {**self.base.reset_options(), "correction": self.learner.correction}

    def initial_weights(self) -> dict[str, list[float]] | None:
        """The wrapped tuner's."""
        return self.base.initial_weights()

    def ask(self) -> FloatArray:
        """The wrapped tuner's proposal, with its purpose."""
        action = self.base.ask()
        self.purpose = self.base.purpose
        return action

    def tell(self, action: FloatArray, obs: FloatArray, reward: float, info: dict[str, Any]) -> None:
        """Tell the wrapped tuner (not while it holds: it stopped), learn the correction, set it on the env."""
        self.base.purpose = self.purpose
        if self.purpose != "hold" or not self.base.done:
            self.base.tell(action, obs, reward, info)
        self.learner.observe(info)
        if self._env is not None:
            self._env.set_correction(self.learner.correction)

    # ------------------------------------------------------------------ everything else is the wrapped tuner's
    @property
    def done(self) -> bool:
        """The wrapped tuner's stopping rule."""
        return self.base.done

    def is_candidate(self, ev: Evaluation) -> bool:
        """The wrapped tuner's."""
        return self.base.is_candidate(ev)

    def final_weights(self) -> dict[str, list[float]] | None:
        """The wrapped tuner's."""
        return self.base.final_weights()

    def hold_weights(self, evaluations: list[Evaluation] | tuple[Evaluation, ...]) -> dict[str, list[float]]:
        """The wrapped tuner's."""
        return self.base.hold_weights(evaluations)

    def summary(self) -> dict[str, Any]:
        """The wrapped tuner's summary, and the learner's: its error norms, resets and back-offs."""
        history = self.learner.history
        return {**self.base.summary(), "feedforward": {
            "resets": self.learner.resets, "backoffs": self.learner.backoffs,
            "norm_mm": [h["norm_mm"] for h in history], "actions": [h["action"] for h in history]}}

    def config_dict(self) -> dict[str, Any]:
        """The learner's configuration and the wrapped tuner's (under ``"base"``)."""
        from dataclasses import asdict

        return {"feedforward": asdict(self.config), "base": {"name": self.base.name, **self.base.config_dict()}}
