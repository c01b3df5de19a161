"""The RL baseline's configuration (:class:`RLConfig`)."""

from __future__ import annotations

import math
import numbers
import re
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

#: The stable-baselines3 algorithms the RL tuner offers.
ALGORITHMS = ("sac", "td3", "ppo")
#: The rewards the policy can be trained on (:func:`agents.rl.session.session_reward`).
REWARDS = ("cost", "worst")
#: Keys of a weights dict and their lengths (``"pose"``: ``TetraWinding-v1`` only).
_WEIGHT_SIZES = {"Q": 3, "R": 6, "pose": 2}


def _is_real(value: object) -> bool:
    """A finite real number (numpy scalars included; bools and strings are not)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


def is_int_in(value: object, lo: int, hi: int) -> bool:
    """An integer (not a bool) in ``[lo, hi]``."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool) and lo <= int(value) <= hi


@dataclass(frozen=True)
class RLConfig:
    """Hyper-parameters of :class:`RLTuner`.

    Attributes:
        algo: ``"sac"`` (default), ``"td3"`` or ``"ppo"``.
        param: ``"tied"`` (2 actions) or ``"diag"`` (9).
        learning_rate: Optimiser step size.
        learning_starts: Off-policy algorithms: random-action steps before learning.
        batch_size: Minibatch size.
        gamma: Discount per repetition.
        n_steps: PPO rollout length.
        net_arch: Hidden layers of actor and critic.
        gradient_steps: Off-policy algorithms: gradient steps per env step (repetitions are
            expensive, so more than one update per sample is worthwhile).
        device: torch device.
        buffer_size: Off-policy algorithms: replay-buffer capacity in transitions (a training run
            of fewer steps keeps every transition; the buffer is part of every checkpoint).
        torch_threads: torch's intra-op threads, set process-wide by :meth:`RLTuner.learn` and
            :meth:`RLTuner.load` (0: leave torch's setting). 1 suits these small networks: on a
            loaded 2-core machine a training step took a quarter of the time it took with 2 threads.
        stop_on_targets: When applying the policy (:meth:`RLTuner.run`), stop at the first
            repetition that meets the targets (the paper's rule; right for ``nominal``, where the
            env also terminates there). False: the policy acts at every repetition of the session
            (changing scenarios, where meeting the targets once does not end the job).
        reward: What the policy is trained to maximise: ``"cost"`` (default), ``-log1p(cost)`` of the
            env's cost ``sum_i w_i e_i^2`` (which also penalises errors below their target, so its
            optimum sits on the edge of the spec); ``"worst"``, ``-g(max_i e_i)`` with
            ``g(v) = sign(v) log1p(|v|)``: positive exactly when every target is met, higher with
            more margin on the worst one (the adaptive BO's objective, :mod:`agents.bo.adaptive`).
        initial_weights: The weights of every session's first repetition (the ``reset``), a weights
            dict ``{"Q": 3, "R": 6[, "pose": 2]}`` (e.g. the nominal-best weights); None: the env's
            initial weights (identity Q and R).
    """

    algo: str = "sac"
    param: str = "tied"
    learning_rate: float = 1e-3
    learning_starts: int = 30
    batch_size: int = 64
    gamma: float = 0.9
    n_steps: int = 32
    net_arch: tuple[int, ...] = (64, 64)
    gradient_steps: int = 4
    device: str = "cpu"
    buffer_size: int = 10_000
    torch_threads: int = 1
    stop_on_targets: bool = True
    reward: str = "cost"
    initial_weights: Mapping[str, tuple[float, ...]] | None = None

    def __post_init__(self) -> None:
        """Validate the fields.

        Raises:
            ValueError: Naming the field and its accepted values: ``algo`` in :data:`ALGORITHMS`,
                ``param`` ``"tied"``/``"diag"``, ``learning_rate`` in (0, 1], ``gamma`` in [0, 1],
                integers ``learning_starts`` in [0, 10^7], ``batch_size`` in [1, 10^6], ``n_steps``
                in [2, 10^6] (PPO needs more than one sample per rollout), ``gradient_steps`` -1 (as
                many as env steps) or in [1, 1000], ``buffer_size`` in [1, 10^8], ``torch_threads``
                in [0, 1024], ``net_arch`` a sequence of layer widths in [1, 4096], ``device``
                ``"auto"``, ``"cpu"``, ``"mps"``, ``"cuda"`` or ``"cuda:N"``, ``stop_on_targets`` a bool,
                ``reward`` in :data:`REWARDS`, ``initial_weights`` None or a weights dict of positive numbers.
        """
        for name, allowed in (("algo", ALGORITHMS), ("param", ("tied", "diag")), ("reward", REWARDS)):
            if not isinstance(getattr(self, name), str) or getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")
        for name, lo, hi, lo_open in (("learning_rate", 0.0, 1.0, True), ("gamma", 0.0, 1.0, False)):
            v = getattr(self, name)
            if not (_is_real(v) and (lo < v if lo_open else lo <= v) and v <= hi):
                raise ValueError(f"{name} must be a number in {'(' if lo_open else '['}{lo:g}, {hi:g}], got {v!r}")
        for name, lo, hi in (("learning_starts", 0, 10**7), ("batch_size", 1, 10**6), ("n_steps", 2, 10**6),
                             ("buffer_size", 1, 10**8), ("torch_threads", 0, 1024)):
            if not is_int_in(getattr(self, name), lo, hi):
                raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {getattr(self, name)!r}")
        if not (is_int_in(self.gradient_steps, -1, -1) or is_int_in(self.gradient_steps, 1, 1000)):
            raise ValueError(f"gradient_steps must be -1 or an integer in [1, 1000], got {self.gradient_steps!r}")
        arch = self.net_arch
        if isinstance(arch, str | bytes) or not hasattr(arch, "__iter__") or not all(is_int_in(w, 1, 4096)
                                                                                      for w in arch):
            raise ValueError(f"net_arch must be a sequence of layer widths (integers in [1, 4096]), got {arch!r}")
        if not isinstance(self.device, str) or not re.fullmatch(r"auto|cpu|mps|cuda(:\d+)?", self.device):
            raise ValueError(f"device must be 'auto', 'cpu', 'mps', 'cuda' or 'cuda:N', got {self.device!r}")
        if not isinstance(self.stop_on_targets, bool):
            raise ValueError(f"stop_on_targets must be True or False, got {self.stop_on_targets!r}")
        if self.initial_weights is not None:
            object.__setattr__(self, "initial_weights", _checked_weights(self.initial_weights))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RLConfig:
        """From :meth:`Tuner.config_dict`'s form (lists back to tuples; unknown keys ignored)."""
        known = {f.name for f in fields(cls)}
        kw = {k: v for k, v in d.items() if k in known}
        if "net_arch" in kw:
            kw["net_arch"] = tuple(int(x) for x in kw["net_arch"])
        return cls(**kw)


def _checked_weights(weights: Any) -> dict[str, tuple[float, ...]]:
    """``initial_weights`` as a dict of float tuples; the env checks the bounds when it runs them."""
    ok = isinstance(weights, Mapping) and {"Q", "R"} <= set(weights) <= set(_WEIGHT_SIZES)
    out: dict[str, tuple[float, ...]] = {}
    for key in _WEIGHT_SIZES if ok else ():
        if key not in weights:
            continue
        v = weights[key]
        if isinstance(v, str | bytes) or not hasattr(v, "__len__") or len(v) != _WEIGHT_SIZES[key] or not all(
                _is_real(x) and x > 0 for x in v):
            ok = False
            break
        out[key] = tuple(float(x) for x in v)
    if not ok:
        raise ValueError("initial_weights must be None or a weights dict {'Q': 3, 'R': 6[, 'pose': 2]} of positive "
                         f"numbers, got {weights!r}")
    return out
