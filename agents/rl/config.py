"""The RL baseline's configuration (:class:`RLConfig`)."""

from __future__ import annotations

import math
import numbers
import re
from dataclasses import dataclass, fields
from typing import Any

#: The stable-baselines3 algorithms the RL tuner offers.
ALGORITHMS = ("sac", "td3", "ppo")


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

    def __post_init__(self) -> None:
        """Validate the fields.

        Raises:
            ValueError: Naming the field and its accepted values: ``algo`` in :data:`ALGORITHMS`,
                ``param`` ``"tied"``/``"diag"``, ``learning_rate`` in (0, 1], ``gamma`` in [0, 1],
                integers ``learning_starts`` in [0, 10^7], ``batch_size`` in [1, 10^6], ``n_steps``
                in [2, 10^6] (PPO needs more than one sample per rollout), ``gradient_steps`` -1 (as
                many as env steps) or in [1, 1000], ``buffer_size`` in [1, 10^8], ``torch_threads``
                in [0, 1024], ``net_arch`` a sequence of layer widths in [1, 4096], ``device``
                ``"auto"``, ``"cpu"``, ``"mps"``, ``"cuda"`` or ``"cuda:N"``, ``stop_on_targets`` a bool.
        """
        for name, allowed in (("algo", ALGORITHMS), ("param", ("tied", "diag"))):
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

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RLConfig:
        """From :meth:`Tuner.config_dict`'s form (lists back to tuples; unknown keys ignored)."""
        known = {f.name for f in fields(cls)}
        kw = {k: v for k, v in d.items() if k in known}
        if "net_arch" in kw:
            kw["net_arch"] = tuple(int(x) for x in kw["net_arch"])
        return cls(**kw)
