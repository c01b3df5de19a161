"""The robust law under a changing plant (``ILCConfig(monitor=True)``, ``law="robust"``; the benchmark's
``ilc-robust``): what it does once its first arming holds weights. The tuner's docstring says what it does and
why; :class:`DriftLaw` keeps its state between repetitions and makes its decisions, the tuner applies them.

Every decision is one of three (:data:`HOLD`, :data:`STEP`, :data:`RETURN`): hold the anchor (the weights held),
run a step of the law from it, or hold the weights that last did best below a loop measured unstable.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.ilc.law import model_step
from agents.ilc.sweep import NominalSweep

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)

#: Decisions of :class:`DriftLaw`.
HOLD, STEP, RETURN = "hold", "step", "return"

#: A repetition is scrap past this error (the benchmark's rule, :data:`agents.benchmark.metrics.SCRAP_ERROR`).
SCRAP_ERROR = 1.0

#: Two measurements of the same weights at most this many repetitions apart give the plant's drift per repetition.
DRIFT_SPAN = 3


def is_scrap(e: FloatArray, info: dict[str, Any]) -> bool:
    """An error past :data:`SCRAP_ERROR`, an abort or a collision (the benchmark's scrap rule)."""
    return bool(float(np.max(e)) > SCRAP_ERROR or info.get("aborted") or info.get("collision"))


class DriftLaw:
    """The robust law's monitoring of held weights on a changing plant (see the tuner's docstring).

    Args:
        sweep: The nominal sweep (the model of every step; its lowest unstable setting the first stability edge).
        radius: The largest step of an arming from held weights, and how far below the stability edge a step stays
            (``ILCConfig.rearm_radius``, decades of Q/R).
        rearm_below: Once a step has done worse since the targets were last met, a held repetition that misses with
            its worst error, one repetition of drift ahead, above this (and no scrap) re-arms no step
            (``ILCConfig.rearm_below``).
        residual: The tuner's residual ``(e, S) -> (r, J)``.
        residual_norm: The tuner's residual norm of an error vector.
        chaotic: ``(e, info) -> bool``: the repetition's loop is past its stability limit, or it was aborted.
        alpha: The KPI weights of the step.
        beta: The step regularisation.
        bounds: ``(lo, hi)`` of x.
        min_step: A step below this is no step.
    """

    def __init__(self, sweep: NominalSweep, radius: float, rearm_below: float,
                 residual: Callable[[FloatArray, FloatArray], tuple[FloatArray, FloatArray]],
                 residual_norm: Callable[[FloatArray], float], chaotic: Callable[[FloatArray, dict[str, Any]], bool],
                 alpha: FloatArray, beta: float, bounds: tuple[float, float], min_step: float) -> None:
        self.sweep, self.radius, self.rearm_below = sweep, radius, rearm_below
        self._residual, self._norm, self._chaotic = residual, residual_norm, chaotic
        self.alpha, self.beta, self.bounds, self.min_step = alpha, beta, bounds, min_step
        unstable = [x for x, e, a in zip(sweep.xs, sweep.errors, sweep.aborted, strict=True)
                    if a or (len(e) > 1 and e[1] >= 1.0)]
        #: The lowest x at which a loop was seen past its stability limit: the sweep's, then as measured.
        self.edge = float(min(unstable)) if unstable else float(bounds[1]) + radius
        self.anchor: dict[str, Any] | None = None  # the held weights: theta, weights, e, at, met, scrap
        self.stack: list[dict[str, Any]] = []  # the anchors before it (the weights that did best before)
        self.pending: dict[str, Any] | None = None  # the step being run: theta, dx
        self.rate: FloatArray | None = None  # the plant's drift of e per repetition, when trusted
        self._changes: list[FloatArray] = []  # the last changes per repetition of the weights held
        self.refuted: set[float] = set()  # the directions of x measured worse than the anchor (since a step did better)
        self.failures = 0  # steps in a row that did worse
        self.wait = 0  # missed held repetitions still to sit out before the next step
        self.n_returns = 0
        self.n_edge_moves = 0
        self.n_guarded = 0

    # ------------------------------------------------------------------ state
    def start(self, entry: dict[str, Any], info: dict[str, Any] | None = None) -> None:
        """The first weights held (the best of the first arming, ``entry`` a law entry of the tuner)."""
        e = np.asarray(entry["e"], dtype=np.float64)
        self.anchor = {"theta": list(entry["theta"]), "weights": entry["weights"], "e": e, "at": entry["evaluation"],
                       "met": bool(entry["targets_met"]), "scrap": is_scrap(e, info or {})}

    @property
    def x(self) -> float:
        """The anchor's x."""
        assert self.anchor is not None
        return float(self.anchor["theta"][0])

    def predicted(self, at: int) -> FloatArray:
        """The anchor's errors at repetition ``at``: its last ones moved on by the drift last measured."""
        assert self.anchor is not None
        e = np.asarray(self.anchor["e"], dtype=np.float64)
        if self.rate is None:
            return e
        return e + self.rate * max(at - int(self.anchor["at"]), 0)

    def _measure(self, e: FloatArray, met: bool, at: int, info: dict[str, Any]) -> None:
        """A held repetition of the anchor: its errors now, and the drift since its last one.

        The drift is trusted (:attr:`rate`) only when the last two changes of the weights held, each over at most
        :data:`DRIFT_SPAN` repetitions and neither with a scrapped part, agree (they differ by at most half the
        larger): a steady drift, not the jump of an abrupt change, which no later repetition repeats.
        """
        assert self.anchor is not None
        span = at - int(self.anchor["at"])
        if 0 < span <= DRIFT_SPAN and not (self.anchor["scrap"] or is_scrap(e, info)):
            change = (e - np.asarray(self.anchor["e"], dtype=np.float64)) / span
            self._changes = [*self._changes[-1:], change]
        else:
            self._changes = []
        self.rate = None
        if len(self._changes) == 2:
            a, b = self._changes
            if float(np.max(np.abs(b - a))) <= 0.5 * max(float(np.max(np.abs(a))), float(np.max(np.abs(b)))):
                self.rate = b
        self.anchor.update(e=e, at=at, met=met, scrap=is_scrap(e, info))

    def _key(self, e: FloatArray) -> tuple[bool, float]:
        return (not bool(np.all(e <= 0.0)), self._norm(e))

    # ------------------------------------------------------------------ decisions
    def after_hold(self, e: FloatArray, met: bool, info: dict[str, Any], at: int, on_curve: bool) -> str:
        """A held repetition of the anchor: :data:`HOLD`, :data:`STEP` (``pending`` set) or :data:`RETURN`."""
        assert self.anchor is not None
        self._measure(e, met, at, info)
        x = self.x
        if met:
            self.failures = self.wait = 0
            return HOLD
        if self._chaotic(e, info):  # the loop at the held weights turned unstable: the edge moved down to them
            self._lower_edge(x)
            below = [a for a in self.stack if float(a["theta"][0]) <= self.edge - self.radius + 1e-9]
            self.refuted = {1.0}  # stiffer is the way into the unstable loop
            if below:  # the weights that last did best below the edge
                while self.stack and self.stack[-1] is not below[-1]:
                    self.stack.pop()
                self.anchor = self.stack.pop()
                self.n_returns += 1
                logger.info("robust ILC (drift): the loop at x = %.3f is unstable: back to x = %.3f", x, self.x)
                return RETURN
            return self._plan(e, at, on_curve)
        if is_scrap(e, info):  # holding scraps parts already: a step can only help
            return self._plan(e, at, on_curve)
        if self._guarded(at):
            return HOLD
        if self.wait > 0:
            self.wait -= 1
            return HOLD
        return self._plan(e, at, on_curve)

    def after_step(self, entry: dict[str, Any], e: FloatArray, info: dict[str, Any], at: int) -> str:
        """The repetition of a step (``entry`` the tuner's law entry): :data:`HOLD` (the anchor, or the step's
        weights when they did better and met) or :data:`STEP` (on from the step's weights, which did better)."""
        assert self.anchor is not None and self.pending is not None
        dx = float(self.pending["dx"])
        self.pending = None
        chaotic = self._chaotic(e, info)
        if chaotic:
            self._lower_edge(float(entry["theta"][0]))
        ahead = self.predicted(at)
        anchor_scrap = float(np.max(ahead)) > SCRAP_ERROR or bool(self.anchor["scrap"])
        worse = chaotic or (is_scrap(e, info) and not anchor_scrap) or self._key(e) >= self._key(ahead)
        if worse:  # back to the anchor; that way is refuted, and the next step waits (exponential back-off)
            self.refuted.add(float(np.sign(dx)))
            self.failures += 1
            self.wait = min(2**self.failures - 1, 1023)
            logger.info("robust ILC (drift): the step to x = %.3f did worse: back to x = %.3f", entry["theta"][0],
                        self.x)
            return HOLD
        self.stack.append(self.anchor)
        self.anchor = {"theta": list(entry["theta"]), "weights": entry["weights"], "e": e, "at": at,
                       "met": bool(entry["targets_met"]), "scrap": is_scrap(e, info)}
        self.refuted = {-float(np.sign(dx))}  # the way back did worse
        if entry["targets_met"]:
            self.failures = self.wait = 0
            return HOLD
        if not is_scrap(e, info) and self._guarded(at):
            return HOLD
        return self._plan(e, at, True)

    def _guarded(self, at: int) -> bool:
        """No step from the anchor (not scrap) now: a step has done worse since the targets were last met (the
        window may be closing), and the anchor's worst error a repetition ahead is past ``rearm_below``, too near
        the scrap line for a step that may do worse again."""
        if self.failures > 0 and float(np.max(self.predicted(at + 1))) > self.rearm_below:
            self.n_guarded += 1
            return True
        return False

    def _lower_edge(self, x: float) -> None:
        if x < self.edge:
            logger.info("robust ILC (drift): the loop's stability edge measured at x = %.3f (was %.3f)", x, self.edge)
            self.edge = x
            self.n_edge_moves += 1

    def _plan(self, e: FloatArray, at: int, on_curve: bool) -> str:
        """A step of the law from the anchor (:data:`STEP`, ``pending`` set), or :data:`HOLD` when there is none."""
        assert self.anchor is not None
        if self.refuted >= {1.0, -1.0}:  # both ways did worse: hold, and start afresh at the next arming
            self.refuted = set()
            return HOLD
        x = self.x
        lo, hi = self.bounds[0], min(self.bounds[1], self.edge - self.radius)
        if hi < lo + self.min_step:
            return HOLD
        dx, _ = model_step(e, x, self.sweep.model, self._residual, self.alpha, self.beta, self.radius,
                           (lo, max(hi, x)), use_offset=on_curve)  # the local descent: which way, within the radius
        direction = float(np.sign(dx)) if abs(dx) >= self.min_step else 0.0
        if direction == 0.0 or direction in self.refuted:
            # the model sees nothing better, or points the way measured worse: the other way (the softer one when
            # nothing was refuted: a softer loop does not go unstable)
            direction = -min(self.refuted) if self.refuted else -1.0
        # a step of the radius: the model's direction, not its length (the nominal plant's curve, offset by the
        # errors measured, says which way, not how far, on a plant that drifted from it)
        x_new = float(np.clip(x + direction * self.radius, lo, hi))
        if abs(x_new - x) < self.min_step or float(np.sign(x_new - x)) in self.refuted:
            return HOLD
        self.pending = {"theta": [x_new], "dx": x_new - x}
        logger.info("robust ILC (drift): step x %.3f -> %.3f", x, x_new)
        return STEP
