"""Statistics over a benchmark's held-out seeds: bootstrap intervals and paired comparisons.

The unit of replication is the episode (one held-out seed): its repetitions share one schedule of
conditions, so they are not independent. Every function here takes one value per seed.

* :func:`bootstrap_interval`: the percentile bootstrap of the mean over the seeds (resampling seeds
  with replacement), seeded so that a report is reproducible.
* :func:`sign_flip_p_value`: the two-sided paired permutation test of a zero mean difference. Under the
  null hypothesis each seed's difference is as likely to have either sign; the p-value is the fraction
  of sign assignments whose mean is at least as far from zero as the observed one. It is exact (every
  assignment) up to :data:`EXACT_MAX_N` seeds and a seeded Monte Carlo estimate beyond.
* :func:`paired_comparison`: a tuner against a reference on the same seeds: mean difference, its
  bootstrap interval, the test, and the wins, ties and losses.
* :func:`ratio_of_means`: the ratio of two paired means (the share of a gap a tuner closes), with the
  percentile bootstrap interval of the ratio (resampling seeds, both means from the same resample).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import Any

import numpy as np

#: Resamples of the bootstrap and of the Monte Carlo sign-flip test.
N_RESAMPLES = 10_000

#: Up to this many seeds the sign-flip test enumerates every sign assignment (2^n of them).
EXACT_MAX_N = 16

#: Coverage of the intervals.
LEVEL = 0.95


def _values(values: Sequence[float], name: str) -> np.ndarray:
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if v.size == 0:
        raise ValueError(f"{name} needs at least one value")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite, got {v.tolist()}")
    return v


def _check_level(level: float) -> None:
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level!r}")


def bootstrap_interval(values: Sequence[float], level: float = LEVEL, n_resamples: int = N_RESAMPLES,
                       seed: int = 0) -> tuple[float, float]:
    """The percentile bootstrap interval of the mean of ``values`` (one per seed).

    One value gives a zero-width interval at it: the data say nothing about the spread.

    Raises:
        ValueError: If ``values`` is empty or not finite, or ``level`` is not in (0, 1).
    """
    v = _values(values, "bootstrap_interval")
    _check_level(level)
    if v.size == 1 or np.ptp(v) == 0.0:
        return float(v[0] if v.size == 1 else v.mean()), float(v[0] if v.size == 1 else v.mean())
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, v.size, size=(n_resamples, v.size))].mean(axis=1)
    tail = (1.0 - level) / 2.0
    lo, hi = np.quantile(means, [tail, 1.0 - tail])
    return float(lo), float(hi)


def sign_flip_p_value(differences: Sequence[float], n_resamples: int = N_RESAMPLES, seed: int = 0) -> float:
    """Two-sided p-value of the paired sign-flip test that the mean difference is zero (module docstring).

    All-zero differences give 1.0.

    Raises:
        ValueError: If ``differences`` is empty or not finite.
    """
    d = _values(differences, "sign_flip_p_value")
    observed = abs(float(d.mean()))
    if observed == 0.0:
        return 1.0
    if d.size <= EXACT_MAX_N:
        signs = np.array(list(itertools.product((1.0, -1.0), repeat=d.size)))
        extreme = np.abs(signs @ d / d.size) >= observed * (1.0 - 1e-12)
        return float(extreme.mean())
    rng = np.random.default_rng(seed)
    signs = rng.choice((1.0, -1.0), size=(n_resamples, d.size))
    extreme = np.abs(signs @ d / d.size) >= observed * (1.0 - 1e-12)
    return float((1 + extreme.sum()) / (1 + n_resamples))


def paired_comparison(values: Sequence[float], reference: Sequence[float], level: float = LEVEL,
                      seed: int = 0) -> dict[str, Any]:
    """``values`` against ``reference``, both one per seed in the same seed order.

    Returns:
        ``{"n", "mean_difference", "interval", "p_value", "wins", "ties", "losses"}``: the mean of
        ``values - reference``, its bootstrap interval, the sign-flip p-value, and how many seeds the
        difference is positive, zero or negative on.

    Raises:
        ValueError: If the two have different lengths, or either is empty or not finite.
    """
    v, r = _values(values, "paired_comparison"), _values(reference, "paired_comparison")
    if v.shape != r.shape:
        raise ValueError(f"paired values need one per seed on both sides, got {v.size} and {r.size}")
    d = v - r
    lo, hi = bootstrap_interval(d, level=level, seed=seed)
    return {"n": int(d.size), "mean_difference": float(d.mean()), "interval": [lo, hi],
            "p_value": sign_flip_p_value(d, seed=seed), "wins": int((d > 0).sum()), "ties": int((d == 0).sum()),
            "losses": int((d < 0).sum())}


def ratio_of_means(numerator: Sequence[float], denominator: Sequence[float], level: float = LEVEL,
                   n_resamples: int = N_RESAMPLES, seed: int = 0) -> dict[str, Any]:
    """``mean(numerator) / mean(denominator)``, both one value per seed in the same seed order, with the
    percentile bootstrap interval of the ratio: each resample draws seeds with replacement and divides the
    two means of the same draw. A resample whose denominator's mean is zero has no ratio; it is counted in
    ``undefined`` and left out of the interval.

    Returns:
        ``{"n", "ratio", "interval", "undefined"}``; ``ratio`` and ``interval`` are None when the mean of
        ``denominator`` is zero.

    Raises:
        ValueError: If the two have different lengths, or either is empty or not finite, or ``level`` is not
            in (0, 1).
    """
    a, b = _values(numerator, "ratio_of_means"), _values(denominator, "ratio_of_means")
    if a.shape != b.shape:
        raise ValueError(f"paired values need one per seed on both sides, got {a.size} and {b.size}")
    _check_level(level)
    if b.mean() == 0.0:
        return {"n": int(a.size), "ratio": None, "interval": None, "undefined": n_resamples}
    ratio = float(a.mean() / b.mean())
    rng = np.random.default_rng(seed)
    draw = rng.integers(0, a.size, size=(n_resamples, a.size))
    num, den = a[draw].mean(axis=1), b[draw].mean(axis=1)
    defined = den != 0.0
    ratios = num[defined] / den[defined]
    tail = (1.0 - level) / 2.0
    lo, hi = np.quantile(ratios, [tail, 1.0 - tail])
    return {"n": int(a.size), "ratio": ratio, "interval": [float(lo), float(hi)],
            "undefined": int((~defined).sum())}


__all__ = ["EXACT_MAX_N", "LEVEL", "N_RESAMPLES", "bootstrap_interval", "paired_comparison", "ratio_of_means",
           "sign_flip_p_value"]
