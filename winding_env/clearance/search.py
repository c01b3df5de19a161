"""Exact minima of expensive distances over a grid of (sample, item), skipping what a lower bound rules out.

``bounds[k, i] <= exact(k, i) + slack`` must hold for every sample ``k`` and item ``i`` (a
link, or a pair of links). Both searches return what evaluating ``exact`` everywhere would
give, bit for bit, while calling it only where the bound leaves a doubt:

* :func:`minimum`: the smallest value and its ``(k, i)``, ties going to the smallest ``k``,
  then the smallest ``i`` (the first in row-major order, as ``numpy.argmin`` of the full grid);
  samples are visited in the order of their smallest bound and the search stops when the next
  bound exceeds the best value found;
* :func:`first_below`: the first sample (smallest ``k``) at which some item is below a level,
  with its smallest value there.

A sample whose bounds are all ``+inf`` (a non-finite joint row) is never evaluated.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Hit:
    """One exact value on the grid.

    Attributes:
        value: The exact value.
        sample: Its sample index ``k``.
        item: Its item index ``i``.
    """

    value: float
    sample: int
    item: int


def minimum(bounds: FloatArray, exact: Callable[[int, int], float], slack: float) -> Hit | None:
    """The exact minimum over the grid (None when every bound is ``+inf``).

    Raises:
        ValueError: If ``bounds`` is not a 2-D array or ``slack`` is negative.
    """
    bounds = _checked(bounds, slack)
    row_min = bounds.min(axis=1)
    best: tuple[float, int, int] = (math.inf, -1, -1)
    for k in np.argsort(row_min, kind="stable").tolist():
        if not row_min[k] - slack <= best[0]:
            break
        row = bounds[k]
        for i in np.argsort(row, kind="stable").tolist():
            if not row[i] - slack <= best[0]:
                break
            value = float(exact(k, i))
            best = min(best, (value, k, i))
    return None if best[1] < 0 else Hit(*best)


def first_below(bounds: FloatArray, exact: Callable[[int, int], float], level: float, slack: float) -> Hit | None:
    """The first sample with an exact value below ``level``, and its smallest value there (None: none).

    Raises:
        ValueError: If ``bounds`` is not a 2-D array or ``slack`` is negative.
    """
    bounds = _checked(bounds, slack)
    doubtful = bounds - slack < level
    for k in np.flatnonzero(np.any(doubtful, axis=1)).tolist():
        low = min((float(exact(k, i)), k, i) for i in np.flatnonzero(doubtful[k]).tolist())
        if low[0] < level:
            return Hit(*low)
    return None


def _checked(bounds: FloatArray, slack: float) -> FloatArray:
    arr = np.asarray(bounds, dtype=float)
    if arr.ndim != 2:
        raise ValueError(f"bounds must be a (samples, items) array, got shape {arr.shape}")
    if not (math.isfinite(slack) and slack >= 0.0):
        raise ValueError(f"slack must be a non-negative finite number, got {slack!r}")
    return np.where(np.isnan(arr), math.inf, arr)
