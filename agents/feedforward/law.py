"""The feedforward learning law as pure functions: lead, zero-phase Q-filter, one P-type update.

P-type iterative learning control with a phase lead and a zero-phase Q-filter (Bristow, Tharayil and
Alleyne, "A survey of iterative learning control", IEEE Control Systems Magazine 26(3), 2006): with the
correction ``c_j`` of repetition ``j`` (one row per reference sample) and its error ``e_j = r - y_j``
(true reference minus measured),

    c_{j+1}[k] = Q( c_j + gamma * e_j[. + lead] )[k]

The lead shifts the error ``lead`` samples earlier (what the closed loop delays, the correction asks for
that much sooner; the tail is held at the last sample). ``Q`` is a zero-phase low-pass (a centred moving
average, or a Butterworth filter run forward and backward), so it adds no delay of its own. Within ``Q``'s
pass band the update contracts the error when ``|1 - gamma * z^lead * G| < 1`` for the closed loop ``G``
from the reference the NMPC tracks to the measured path (near 1 with a delay of a few samples): the
repetition-to-repetition error norm falls monotonically there, and ``Q`` cuts off the band where ``G``'s
phase lag would make the update diverge.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: The zero-phase Q-filters: a centred moving average, or a 2nd-order Butterworth run both ways.
FILTERS: tuple[str, ...] = ("moving-average", "butterworth")


def lead_shift(error: FloatArray, lead: int) -> FloatArray:
    """``error`` (K, n) shifted ``lead`` samples earlier: row k is ``error[k + lead]``, the last row held."""
    e = np.asarray(error, dtype=np.float64)
    if lead <= 0 or e.shape[0] == 0:
        return e.copy()
    idx = np.minimum(np.arange(e.shape[0]) + lead, e.shape[0] - 1)
    return e[idx]


def moving_average(x: FloatArray, window: int) -> FloatArray:
    """Centred moving average of each column over ``window`` (odd) samples, the ends padded with their values.

    Symmetric, hence zero-phase: a pure smoothing of the signal, no delay.
    """
    a = np.asarray(x, dtype=np.float64)
    if window <= 1 or a.shape[0] == 0:
        return a.copy()
    half = window // 2
    padded = np.concatenate([np.repeat(a[:1], half, axis=0), a, np.repeat(a[-1:], half, axis=0)])
    csum = np.cumsum(np.vstack([np.zeros((1, a.shape[1])), padded]), axis=0)
    out: FloatArray = (csum[window:] - csum[:-window]) / window
    return out


def butterworth(x: FloatArray, cutoff_hz: float, dt: float) -> FloatArray:
    """2nd-order Butterworth low-pass of each column run forward and backward (zero phase, 4th order overall).

    The ends are padded with their values (a correction that starts and ends flat stays so); a signal of
    fewer than 10 samples, or a cut-off at or above the Nyquist frequency, is returned as it is.
    """
    from scipy.signal import butter, filtfilt

    a = np.asarray(x, dtype=np.float64)
    nyquist = 0.5 / dt
    if cutoff_hz >= nyquist or a.shape[0] < 10:
        return a.copy()
    b, den = butter(2, cutoff_hz / nyquist)
    out: FloatArray = filtfilt(b, den, a, axis=0, padtype="constant", padlen=min(a.shape[0] - 1, 60))
    return out


def q_filter(x: FloatArray, kind: str, window: int, cutoff_hz: float, dt: float) -> FloatArray:
    """The zero-phase Q-filter ``kind`` (:data:`FILTERS`) applied to each column of ``x``."""
    if kind == "moving-average":
        return moving_average(x, window)
    if kind == "butterworth":
        return butterworth(x, cutoff_hz, dt)
    raise ValueError(f"unknown Q-filter {kind!r}; known: {', '.join(FILTERS)}")


def p_type_update(correction: FloatArray, error: FloatArray, gain: float, lead: int, kind: str = "moving-average",
                  window: int = 9, cutoff_hz: float = 5.0, dt: float = 0.008) -> FloatArray:
    """One P-type update ``Q(c + gain * lead_shift(e, lead))``; ``error`` is the true reference minus the measured.

    Args:
        correction: (K, n) the correction that produced ``error``.
        error: (K, n) true reference minus the measured path (rows past an early stop are zero).
        gain: The learning gain gamma, in (0, 2).
        lead: Phase lead in samples.
        kind: The Q-filter (:data:`FILTERS`).
        window: The moving average's length, samples (odd).
        cutoff_hz: The Butterworth filter's cut-off, Hz.
        dt: Sampling time, s.
    """
    step = np.asarray(correction, dtype=np.float64) + gain * lead_shift(error, lead)
    return q_filter(step, kind, window, cutoff_hz, dt)
