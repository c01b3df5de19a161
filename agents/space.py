"""Parameterisations of the 9 NMPC weights that the tuners work in.

A :class:`WeightSpace` maps a tuner's parameter vector ``theta`` to ``(diag Q, diag R)`` and
back, and projects ``theta`` onto the paper's bounds ``Q in [1, 1e6]``, ``R in [1e-6, 1]``.

* ``structure="diag"``: 9 parameters, one per weight.
* ``structure="tied"``: 2 parameters, one common scale for all of ``diag Q`` and one for all
  of ``diag R`` (the paper's Tables 2-3: every ``Q_ii`` equal, every ``R_ii`` equal). The
  scales multiply a base diagonal (the initial weights, identity by default), so the tied
  space keeps the initial *shape* of each diagonal.
* ``structure="ratio"``: 1 parameter, the log10 of the ratio of the Q scale to the R scale,
  split evenly (``Q = base_q 10^(theta/2)``, ``R = base_r 10^(-theta/2)``). Scaling Q and R
  together leaves the NMPC's minimiser unchanged (its cost is divided by a weight-dependent
  constant), so with tied weights the KPIs depend on this ratio only: the tied space's two
  sensitivity probes return identical KPIs, and this space needs one. log10 scale only.
* ``scale="log10"`` (default): ``theta`` is ``log10`` of the weight (diag) or of the scale (tied).
  Steps are relative changes, and the weights span 12 decades, so this is the natural scale.
* ``scale="raw"``: ``theta`` is the weight (diag) or the scale factor (tied) itself, as in the
  paper's update ``W_{l+1} = W_l + dW``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from winding_env.envs import weights as wmap

FloatArray = NDArray[np.float64]

STRUCTURES = ("diag", "tied", "ratio")
SCALES = ("log10", "raw")


@dataclass(frozen=True)
class WeightSpace:
    """A parameterisation of ``[diag Q, diag R]``.

    Attributes:
        structure: ``"diag"`` (9 parameters), ``"tied"`` (2: one scale for Q, one for R) or
            ``"ratio"`` (1: log10 of the Q/R ratio).
        scale: ``"log10"`` or ``"raw"``.
        base_q: Base ``diag Q`` that the tied scales multiply (ignored by ``"diag"``).
        base_r: Base ``diag R`` that the tied scales multiply (ignored by ``"diag"``).
    """

    structure: str = "tied"
    scale: str = "log10"
    base_q: tuple[float, ...] = (1.0, 1.0, 1.0)
    base_r: tuple[float, ...] = (1.0,) * 6

    def __post_init__(self) -> None:
        if self.structure not in STRUCTURES:
            raise ValueError(f"structure must be one of {STRUCTURES}, got {self.structure!r}")
        if self.scale not in SCALES:
            raise ValueError(f"scale must be one of {SCALES}, got {self.scale!r}")
        if self.structure == "ratio" and self.scale != "log10":
            raise ValueError("structure 'ratio' works on the log10 scale only (scale='log10')")
        wmap.weights_to_action(self.base_q, self.base_r)  # validates shape and bounds

    @property
    def dim(self) -> int:
        """Number of parameters."""
        return {"diag": wmap.N_WEIGHTS, "tied": 2, "ratio": 1}[self.structure]

    @property
    def names(self) -> list[str]:
        """Parameter names, for tables."""
        if self.structure == "diag":
            return [f"Q{i + 1}" for i in range(wmap.N_Q)] + [f"R{i + 1}" for i in range(wmap.N_R)]
        return ["Q", "R"] if self.structure == "tied" else ["log10(Q/R)"]

    # ------------------------------------------------------------------ maps
    def _base(self) -> FloatArray:
        return np.concatenate([np.asarray(self.base_q, float), np.asarray(self.base_r, float)])

    def _groups(self) -> NDArray[np.int_]:
        """Index of the tied parameter of each of the 9 weights."""
        return np.array([0] * wmap.N_Q + [1] * wmap.N_R)

    def _factors(self, theta: FloatArray) -> FloatArray:
        """The 9 weights (diag) or the 9 multipliers of the base (tied) selected by ``theta``."""
        t = np.asarray(theta, dtype=np.float64).reshape(-1)
        if t.shape != (self.dim,):
            raise ValueError(f"theta must have {self.dim} elements, got shape {np.shape(theta)}")
        if self.structure == "ratio":
            return 10.0 ** (0.5 * t[0] * np.where(self._groups() == 0, 1.0, -1.0))
        v = 10.0**t if self.scale == "log10" else t
        return v if self.structure == "diag" else v[self._groups()]

    def to_weights(self, theta: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """``(diag Q, diag R)`` of ``theta`` (projected onto the bounds first)."""
        w = self._factors(self.project(np.asarray(theta, dtype=np.float64)))
        if self.structure != "diag":
            w = w * self._base()
        lo, hi = wmap.weight_bounds()
        w = np.clip(w, lo, hi)  # rounding only: theta is already inside
        return w[: wmap.N_Q], w[wmap.N_Q :]

    def to_action(self, theta: ArrayLike) -> FloatArray:
        """The env action of ``theta``."""
        return wmap.weights_to_action(*self.to_weights(theta))

    def from_weights(self, q_diag: ArrayLike, r_diag: ArrayLike) -> FloatArray:
        """``theta`` of given weights (tied: the geometric mean of each group's multipliers)."""
        w = np.concatenate([np.asarray(q_diag, float).reshape(-1), np.asarray(r_diag, float).reshape(-1)])
        wmap.weights_to_action(w[: wmap.N_Q], w[wmap.N_Q :])  # validates
        if self.structure != "diag":
            m = np.log10(w / self._base())
            g = self._groups()
            logs = np.array([m[g == k].mean() for k in range(2)])
            if self.structure == "ratio":
                return np.array([logs[0] - logs[1]])
        else:
            logs = np.log10(w)
        return logs if self.scale == "log10" else 10.0**logs

    def bounds(self) -> tuple[FloatArray, FloatArray]:
        """Lower and upper bounds of ``theta`` that keep every weight inside its bounds."""
        lo, hi = wmap.weight_bounds()
        if self.structure == "ratio":  # Q = bq 10^(t/2) and R = br 10^(-t/2) both inside their bounds
            base = self._base()
            g = self._groups()
            log_lo, log_hi = np.log10(lo / base), np.log10(hi / base)
            t_lo = max(2.0 * np.max(log_lo[g == 0]), -2.0 * np.min(log_hi[g == 1]))
            t_hi = min(2.0 * np.min(log_hi[g == 0]), -2.0 * np.max(log_lo[g == 1]))
            return np.array([t_lo]), np.array([t_hi])
        if self.structure == "tied":
            base = self._base()
            g = self._groups()
            lo = np.array([np.max(lo[g == k] / base[g == k]) for k in range(2)])
            hi = np.array([np.min(hi[g == k] / base[g == k]) for k in range(2)])
        if self.scale == "log10":
            return np.log10(lo), np.log10(hi)
        return lo, hi

    def project(self, theta: ArrayLike) -> FloatArray:
        """Euclidean projection of ``theta`` onto its box (element-wise clip)."""
        lo, hi = self.bounds()
        return np.clip(np.asarray(theta, dtype=np.float64).reshape(-1), lo, hi)
