"""The safe monitoring law of :class:`agents.ilc.ILCTuner` (``ILCConfig(safe=True)``; the module docstring of
:mod:`agents.ilc` and agents/README.md say what it does and why): the state it keeps between repetitions and
how a held or an update repetition moves it. A mixin: the methods read the tuner's law (its space, residual,
history, hold state).
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from agents.ilc_config import ILCConfig
    from agents.space import WeightSpace

FloatArray = NDArray[np.float64]
logger = logging.getLogger("agents.ilc")


class SafeMonitoring:
    """What ``safe=True`` adds to the ILC tuner: a box of weights known to make no scrap, the best weights of
    the current arming, the fallback to them and the exponential back-off of the next arming."""

    config: ILCConfig
    space: WeightSpace | None
    theta: FloatArray | None
    e: FloatArray | None
    history: list[dict[str, Any]]
    _held: dict[str, Any] | None
    _arm_best: dict[str, Any] | None
    _ok_lo: FloatArray | None
    _ok_hi: FloatArray | None
    _failures: int
    _wait: int
    _holding: bool
    _queue: list[tuple[FloatArray, int, float]]
    _stop_reason: str | None
    _armed_at: int
    _n_told: int
    n_fallbacks: int
    n_rearms: int

    if TYPE_CHECKING:  # the law's, defined by the tuner (agents.ilc)
        def _residual_norm(self, e: FloatArray) -> float: ...

        def _check_stop(self, targets_met: bool) -> None: ...

    def _safe_key(self, entry: dict[str, Any]) -> tuple[bool, float]:
        """How good a repetition was: it met every target first, then the smaller residual."""
        return (not entry["targets_met"], self._residual_norm(np.asarray(entry["e"], dtype=np.float64)))

    def _note_ok(self, theta: FloatArray, e: FloatArray, info: dict[str, Any]) -> None:
        """Widen the box of weights seen making no scrap (every error within twice its target, no abort, no
        collision: the benchmark's scrap rule, :func:`agents.benchmark.metrics.is_scrap`)."""
        ok = float(np.max(e)) <= 1.0 and not info.get("aborted") and not info.get("collision")
        if ok and self._ok_lo is not None and self._ok_hi is not None:
            self._ok_lo, self._ok_hi = np.minimum(self._ok_lo, theta), np.maximum(self._ok_hi, theta)

    def _hold(self, entry: dict[str, Any], reason: str) -> None:
        self._held, self._stop_reason = entry, reason
        self._holding, self._queue = True, []

    def _fall_back(self) -> None:
        """Hold the best weights of this arming; defer the next arming (exponential back-off)."""
        assert self._arm_best is not None
        self._failures += 1
        self._wait = min(2**self._failures - 1, 1023)
        self.n_fallbacks += 1
        self._hold(self._arm_best, "fallback")

    def _tell_safe_hold(self, e: FloatArray, met: bool, info: dict[str, Any]) -> None:
        assert self.space is not None
        w = info["weights"]
        theta = self.space.from_weights(w["Q"], w["R"], w.get("pose"))
        self._note_ok(theta, e, info)
        if met:
            self._failures = self._wait = 0
            return
        if self._wait > 0:  # back-off: the last armings found nothing better
            self._wait -= 1
            return
        logger.info("held weights missed a target (e=%s): re-arming the safe law", np.round(e, 3))
        self.theta, self.e, self._holding = theta, e, False
        self._armed_at, self._stop_reason = len(self.history), None
        self._arm_best = {"update": None, "evaluation": self._n_told, "theta": theta.tolist(), "weights": w,
                          "e": e.tolist(), "targets_met": met, "cost": None}
        self.n_rearms += 1

    def _tell_safe_update(self, e: FloatArray, met: bool, info: dict[str, Any]) -> None:
        assert self.theta is not None and self._arm_best is not None
        entry = self.history[-1]
        self._note_ok(self.theta, e, info)
        if met:
            self._failures = 0
        if self._safe_key(entry) < self._safe_key(self._arm_best):
            self._arm_best = entry
        elif not met:  # the step did not help: back to the best weights of this arming
            logger.info("safe ILC: the step to theta %s did not improve: falling back", np.round(self.theta, 4))
            self._fall_back()
            return
        self._check_stop(met)
