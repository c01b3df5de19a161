"""The feedforward learner's configuration (:class:`FeedforwardConfig`), validated on construction."""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

from agents.feedforward.law import FILTERS


def _real(value: object) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(float(value))


def _integer(value: object) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


@dataclass(frozen=True)
class FeedforwardConfig:
    """Hyper-parameters of :class:`~agents.feedforward.learner.FeedforwardLearner`.

    Attributes:
        gain: Learning gain gamma of the P-type update, in (0, 2).
        lead: Phase lead, samples (the error of sample ``k + lead`` corrects sample ``k``), in [0, 50].
        q_filter: The zero-phase Q-filter: ``"moving-average"`` or ``"butterworth"``.
        window: Length of the moving average, samples, odd, in [1, 201].
        cutoff_hz: Cut-off of the Butterworth filter, Hz, in (0, 62.5) (below the 8 ms sampling's Nyquist).
        joints: Also correct the planned joints (the pose-aware NMPC's posture target) by their error.
        growth_tolerance: A corrected repetition whose error norm (the TCP RMSE) exceeds ``1 + growth_tolerance``
            times that of the last accepted one is a failed step: the learner backs off (the update is made
            again from the last accepted correction, the gain halved for each failed step in a row), in
            [0, 10]. 0.2 lets a drift of a few per cent a repetition through (the ``wear`` ramp's).
        max_backoffs: Failed steps in a row after which the learner falls back to no correction, in [0, 10].
        reset_ratio: A corrected repetition whose error norm exceeds this times that of the last uncorrected
            one makes the learner fall back to no correction at once, in [0.5, 100].

    Raises:
        ValueError: Naming the field and its accepted range.
    """

    gain: float = 0.8
    lead: int = 2
    q_filter: str = "moving-average"
    window: int = 9
    cutoff_hz: float = 5.0
    joints: bool = True
    growth_tolerance: float = 0.2
    max_backoffs: int = 2
    reset_ratio: float = 3.0

    def __post_init__(self) -> None:
        checks = (
            ("gain", _real(self.gain) and 0.0 < self.gain < 2.0, "a number in (0, 2)"),
            ("lead", _integer(self.lead) and 0 <= self.lead <= 50, "an integer in [0, 50]"),
            ("q_filter", self.q_filter in FILTERS, f"one of {', '.join(FILTERS)}"),
            ("window", _integer(self.window) and 1 <= self.window <= 201 and self.window % 2 == 1,
             "an odd integer in [1, 201]"),
            ("cutoff_hz", _real(self.cutoff_hz) and 0.0 < self.cutoff_hz < 62.5, "a number in (0, 62.5) Hz"),
            ("joints", isinstance(self.joints, bool), "True or False"),
            ("growth_tolerance", _real(self.growth_tolerance) and 0.0 <= self.growth_tolerance <= 10.0,
             "a number in [0, 10]"),
            ("max_backoffs", _integer(self.max_backoffs) and 0 <= self.max_backoffs <= 10, "an integer in [0, 10]"),
            ("reset_ratio", _real(self.reset_ratio) and 0.5 <= self.reset_ratio <= 100.0, "a number in [0.5, 100]"),
        )
        for name, ok, text in checks:
            if not ok:
                raise ValueError(f"FeedforwardConfig.{name} must be {text}, got {getattr(self, name)!r}")
