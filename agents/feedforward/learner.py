"""The feedforward learner: a correction of the reference learned across repetitions, with its safeguard.

:class:`FeedforwardLearner` reads the error trajectory of every repetition (``info["tracking_error"]``:
the measured TCP path and joints minus the true reference) and proposes the correction of the next one
(:class:`~winding_env.envs.correction.ReferenceCorrection`, handed to the env with ``set_correction`` or
``reset(options={"correction": ...})``) by the P-type law of :mod:`agents.feedforward.law`.

The safeguard watches the error norm ``||e_j||`` (the RMS over the samples of the TCP error: the KPI
``rmse``) from repetition to repetition:

* a corrected repetition whose norm exceeds ``1 + growth_tolerance`` times that of the last accepted one is
  a failed step: the learner backs off, making the update again from the last accepted correction and its
  error with the gain halved for each failed step in a row (a line search along the same direction); a
  backed-off repetition within ``growth_tolerance`` of the failed one is accepted (the plant moved, a step
  change, not the step: learning goes on from the new level, the gain doubling back after each accepted
  repetition);
* after ``max_backoffs`` failed steps in a row, or as soon as the norm exceeds ``reset_ratio`` times that of
  the last repetition run without a correction, it falls back to no correction (a reset): the next
  repetition runs on the true reference, and learning starts again from it, with the configured gain halved
  for every reset so far (a law that diverged once is not run at the same gain again);
* an aborted repetition, one without an error trajectory (replayed from a run log) or one of another
  product (another number of samples) also resets the learner.

The safeguard is a backstop: what keeps the error norm falling is the Q-filter (its band is where the
update contracts); a slow creep of a few per cent a repetition looks like drift to any norm test.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agents.feedforward.config import FeedforwardConfig
from agents.feedforward.law import p_type_update, q_filter
from winding_env.envs.correction import MAX_JOINT_OFFSET, MAX_TCP_OFFSET, ReferenceCorrection

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class _Accepted:
    """A repetition the learner accepted: the correction it ran with and its error (true minus measured)."""

    tcp: FloatArray
    joints: FloatArray
    e_tcp: FloatArray
    e_joints: FloatArray
    norm: float


class FeedforwardLearner:
    """P-type ILC of the reference with a lead, a zero-phase Q-filter and a fallback to no correction.

    Args:
        config: The law's and the safeguard's parameters (default :class:`FeedforwardConfig`).

    Attributes:
        history: One dict per observed repetition: ``norm_mm`` (the error norm the safeguard watches, the
            TCP RMSE), ``filtered_mm`` (that of the Q-filtered error), ``corrected`` (whether a correction was
            applied), ``action`` (``"update"``, ``"backoff"``, ``"reset"`` or ``"skip"``) and ``gain`` (that of
            the next update); the norms are None for a repetition without an error trajectory.
        resets: How many times the safeguard fell back to no correction.
        backoffs: How many failed steps it backed off from.
    """

    def __init__(self, config: FeedforwardConfig | None = None) -> None:
        self.config = config if config is not None else FeedforwardConfig()
        self._next: ReferenceCorrection | None = None
        self._accepted: _Accepted | None = None
        self._failed_norm = 0.0
        self._baseline: float | None = None
        self._gain = self.config.gain
        self._failed = 0
        self._dt = 0.008
        self.history: list[dict[str, Any]] = []
        self.resets = 0
        self.backoffs = 0

    @property
    def correction(self) -> ReferenceCorrection | None:
        """The correction for the next repetition (None: run the true reference)."""
        return self._next

    @property
    def _start_gain(self) -> float:
        """The gain learning starts with: the configured one, halved for every reset so far."""
        return self.config.gain * 0.5**self.resets

    def restart(self) -> None:
        """Forget the correction: the next repetition runs without one (the resets so far are remembered)."""
        self._next, self._accepted, self._baseline = None, None, None
        self._gain, self._failed = self._start_gain, 0

    @staticmethod
    def error_norm(e_tcp: FloatArray) -> float:
        """The error norm the safeguard watches: the RMS over the samples of the TCP error, m (the KPI ``rmse``)."""
        return float(np.sqrt(np.mean(np.sum(np.asarray(e_tcp) ** 2, axis=1))))

    def filtered_norm(self, e_tcp: FloatArray) -> float:
        """``||Q e||``: the RMS of the Q-filtered TCP error, m: the part of the error inside the law's band."""
        cfg = self.config
        return self.error_norm(q_filter(e_tcp, cfg.q_filter, cfg.window, cfg.cutoff_hz, self._dt))

    def _reset(self, why: str) -> str:
        logger.info("feedforward: falling back to no correction (%s)", why)
        self.resets += 1
        self.restart()
        return "reset"

    def _update(self, tcp: FloatArray, joints: FloatArray, e_tcp: FloatArray, e_joints: FloatArray,
                gain: float) -> ReferenceCorrection:
        cfg = self.config
        args = (gain, cfg.lead, cfg.q_filter, cfg.window, cfg.cutoff_hz, self._dt)
        new_tcp = np.clip(p_type_update(tcp, e_tcp, *args), -MAX_TCP_OFFSET, MAX_TCP_OFFSET)
        new_joints = np.clip(p_type_update(joints, e_joints, *args), -MAX_JOINT_OFFSET, MAX_JOINT_OFFSET) \
            if cfg.joints else np.zeros_like(joints)
        new_tcp[0] = 0.0
        new_joints[0] = 0.0  # the repetition starts on the true first sample
        return ReferenceCorrection(new_tcp, new_joints if cfg.joints else None)

    def observe(self, info: dict[str, Any]) -> None:
        """Learn from one repetition's ``info`` and set :attr:`correction` for the next one."""
        applied = self._next if info.get("correction") is not None else None
        record: dict[str, Any] = {"norm_mm": None, "filtered_mm": None, "corrected": applied is not None}
        record["action"] = self._observe(info, applied, record)
        record["gain"] = self._gain
        self.history.append(record)

    def _observe(self, info: dict[str, Any], applied: ReferenceCorrection | None, record: dict[str, Any]) -> str:
        tracking = info.get("tracking_error")
        if tracking is None:  # replayed from a log: nothing to learn from
            self.restart()
            return "skip"
        e_tcp = -np.asarray(tracking["tcp"], dtype=np.float64)
        e_joints = -np.asarray(tracking["joints"], dtype=np.float64)
        t = (info.get("trajectory") or {}).get("t")
        if t is not None and len(t) > 1:
            self._dt = float(t[1] - t[0])
        if info.get("aborted") is not None or not np.all(np.isfinite(e_tcp)) or not np.all(np.isfinite(e_joints)):
            return self._reset("the repetition was aborted")
        n = e_tcp.shape[0]
        if self._next is not None and self._next.n_samples != n:
            self.restart()  # another product: start again on it
            applied = None
        norm = self.error_norm(e_tcp)
        record["norm_mm"] = 1e3 * norm
        record["filtered_mm"] = 1e3 * self.filtered_norm(e_tcp)
        cfg = self.config
        zeros_tcp, zeros_joints = np.zeros((n, 3)), np.zeros((n, 6))
        if applied is None:  # ran on the true reference: a baseline, and the first step from it
            self._baseline, self._gain, self._failed = norm, self._start_gain, 0
            self._accept(_Accepted(zeros_tcp, zeros_joints, e_tcp, e_joints, norm))
            return "update"
        assert self._baseline is not None and self._accepted is not None
        if norm > cfg.reset_ratio * self._baseline:
            return self._reset(f"error norm {1e3 * norm:.3f} mm above {cfg.reset_ratio:g} x the uncorrected "
                               f"{1e3 * self._baseline:.3f} mm")
        tol = cfg.growth_tolerance
        ok = norm <= (1.0 + tol) * self._accepted.norm
        if not ok and self._failed:  # a backed-off step about as bad as the failed one: the plant moved (a step
            # change), not the law; accepted, learning goes on from the new level. Much better: the step was at fault
            ok = (1.0 - tol) * self._failed_norm <= norm <= (1.0 + tol) * self._failed_norm
        if not ok:
            self._failed += 1
            if self._failed > cfg.max_backoffs:
                return self._reset(f"{self._failed} failed steps in a row")
            self.backoffs += 1
            self._gain *= 0.5  # half the gain of the step that failed
            self._failed_norm = norm
            last = self._accepted
            self._next = self._update(last.tcp, last.joints, last.e_tcp, last.e_joints, self._gain)
            logger.info("feedforward: error norm %.3f mm, above %.3f mm: backing off (gain %.3g)",
                        1e3 * norm, 1e3 * self._accepted.norm, self._gain)
            return "backoff"
        self._failed = 0
        self._gain = min(self._start_gain, 2.0 * self._gain)
        joints = applied.joints if applied.joints is not None else zeros_joints
        self._accept(_Accepted(np.array(applied.tcp), np.array(joints), e_tcp, e_joints, norm))
        return "update"

    def _accept(self, accepted: _Accepted) -> None:
        """Keep ``accepted`` as the last accepted repetition and make the next step from it."""
        self._accepted = accepted
        self._next = self._update(accepted.tcp, accepted.joints, accepted.e_tcp, accepted.e_joints, self._gain)
