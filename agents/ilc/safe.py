"""The safe monitoring law of :class:`agents.ilc.ILCTuner` (``ILCConfig(safe=True)``; the tuner's docstring says
what it does and why): the state it keeps between repetitions, and the decisions a held or an update repetition
leads to. The tuner holds one :class:`SafeLaw` and applies what it decides (hold, fall back, re-arm).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.space import WeightSpace

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)


class SafeLaw:
    """What ``safe=True`` adds to the ILC tuner: a box of weights known to make no scrap, the best weights of
    the current arming, the fallback to them and the exponential back-off of the next arming.

    Args:
        step: The largest step of the law, and how far past the box of weights seen making no scrap it may go
            (``ILCConfig.safe_step``, in the parameters of the tuner's space).
        residual_norm: The tuner's residual norm of an error vector (met first, then the smallest of it ranks
            two repetitions).
        rearm_below: Once a step has done worse since the targets were last met, a held repetition that misses with
            its worst error, one repetition of drift ahead, above this and no scrap re-arms nothing
            (``ILCConfig.rearm_below``; 1: every miss re-arms).
    """

    def __init__(self, step: float, residual_norm: Callable[[FloatArray], float], rearm_below: float = 1.0) -> None:
        self.step = step
        self._residual_norm = residual_norm
        self.rearm_below = rearm_below
        self._last_hold: tuple[FloatArray, FloatArray, int] | None = None  # theta, e, evaluation of the last hold
        self.n_guarded = 0
        self.held: dict[str, Any] | None = None  # the law entry whose weights are held
        self.arm_best: dict[str, Any] | None = None  # the best entry of the current arming
        self.ok_lo: FloatArray | None = None  # the box of theta seen making no scrap
        self.ok_hi: FloatArray | None = None
        self.failures = 0  # fallbacks in a row
        self.wait = 0  # missed held repetitions still to sit out before the next arming
        self.n_fallbacks = 0

    def start(self, theta: FloatArray, entry: dict[str, Any]) -> None:
        """The start's weights: where the box of weights known to do no harm begins, and the first arming's best."""
        self.ok_lo, self.ok_hi = theta.copy(), theta.copy()
        self.arm_best = entry

    def key(self, entry: dict[str, Any]) -> tuple[bool, float]:
        """How good a law repetition was: it met every target first, then the smaller residual."""
        return (not entry["targets_met"], self._residual_norm(np.asarray(entry["e"], dtype=np.float64)))

    def note(self, theta: FloatArray, e: FloatArray, info: dict[str, Any]) -> None:
        """Widen the box of weights seen making no scrap (every error within twice its target, no abort, no
        collision: the benchmark's scrap rule, :func:`agents.benchmark.metrics.is_scrap`)."""
        ok = float(np.max(e)) <= 1.0 and not info.get("aborted") and not info.get("collision")
        if ok and self.ok_lo is not None and self.ok_hi is not None:
            self.ok_lo, self.ok_hi = np.minimum(self.ok_lo, theta), np.maximum(self.ok_hi, theta)

    def limit(self, space: WeightSpace, pending: FloatArray) -> FloatArray:
        """``pending`` kept within ``step`` of the box of weights seen making no scrap, and inside the bounds."""
        assert self.ok_lo is not None and self.ok_hi is not None
        return space.project(np.clip(pending, self.ok_lo - self.step, self.ok_hi + self.step))

    def fall_back(self) -> dict[str, Any]:
        """The best entry of this arming, to hold; the next arming is deferred (exponential back-off)."""
        assert self.arm_best is not None
        self.failures += 1
        self.wait = min(2**self.failures - 1, 1023)
        self.n_fallbacks += 1
        return self.arm_best

    def after_hold(self, theta: FloatArray, e: FloatArray, met: bool, info: dict[str, Any],
                   evaluation: int) -> bool:
        """A held repetition: True if the law re-arms from it (it missed a target, the back-off is over, and, once a
        step has done worse since the targets were last met, it is not too near the scrap line: :meth:`ahead`
        is at most ``rearm_below``, or it is scrap already)."""
        self.note(theta, e, info)
        ahead = self.ahead(theta, e, evaluation)
        if met:
            self.failures = self.wait = 0
            return False
        scrap = float(np.max(e)) > 1.0 or bool(info.get("aborted")) or bool(info.get("collision"))
        if self.failures > 0 and not scrap and float(np.max(ahead)) > self.rearm_below:
            # a step did worse since the targets were last met (the window may be closing), and the held weights are
            # too near the scrap line, where the plant is heading: a step that does worse again may scrap a part
            # the held weights do not
            self.n_guarded += 1
            return False
        if self.wait > 0:  # back-off: the last armings found nothing better
            self.wait -= 1
            return False
        self.arm_best = {"update": None, "evaluation": evaluation, "theta": theta.tolist(), "weights": info["weights"],
                         "e": e.tolist(), "targets_met": met, "cost": None}
        return True

    def ahead(self, theta: FloatArray, e: FloatArray, evaluation: int) -> FloatArray:
        """The held weights' errors one repetition on: ``e`` plus the drift per repetition of the last two held
        repetitions, when they ran the same weights one after the other (else ``e``)."""
        last, self._last_hold = self._last_hold, (theta.copy(), e.copy(), evaluation)
        if last is None or evaluation - last[2] != 1 or not np.allclose(last[0], theta, rtol=0.0, atol=1e-12):
            return e
        return e + (e - last[1])

    def after_update(self, entry: dict[str, Any], theta: FloatArray, e: FloatArray, met: bool,
                     info: dict[str, Any]) -> bool:
        """An update repetition (``entry``, the law's log of it): True if the tuner must fall back (the step did
        not improve on the best of this arming and missed a target)."""
        assert self.arm_best is not None
        self.note(theta, e, info)
        if met:
            self.failures = 0
        if self.key(entry) < self.key(self.arm_best):
            self.arm_best = entry
            return False
        if met:
            return False
        logger.info("safe ILC: the step to theta %s did not improve: falling back", np.round(theta, 4))
        return True
