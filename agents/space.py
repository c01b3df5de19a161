"""Parameterisations of the NMPC weights that the tuners work in.

A :class:`WeightSpace` maps a tuner's parameter vector ``theta`` to the weights of an env's action
(``(diag Q, diag R)`` on ``TetraWinding-v0``; ``(diag Q, diag R, [w_axis, w_posture])`` on
``TetraWinding-v1``, ``pose=True``) and back, and projects ``theta`` onto the action's bounds
(``Q in [1, 1e6]``, ``R in [1e-6, 1]``; on v1 also ``w_axis in [1e-4, 1e2]``,
``w_posture in [1e-3, 1e3]``, :class:`winding_env.envs.weights.ActionMap`).

* ``structure="diag"``: one parameter per weight: 9 on v0, 11 on v1 (the two pose weights too).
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

**The pose weights on v1** (``pose=True``). ``diag`` tunes them as its last two parameters (the
log10, or on the raw scale the value, of ``w_axis`` and ``w_posture``). ``tied`` and ``ratio``
*hold* them at ``base_pose`` (the env's initial pose, ``(0.1, 1.0)`` on v1 by default): on v1 the
pose terms are absolute weights beside the Q/R tracking cost, so scaling Q and R together changes
their balance against the pose terms only mildly, and the point of the tied spaces is few probes
(2 and 1). ``tune_pose=True`` adds the two pose weights to ``tied`` and ``ratio`` as free
parameters after the others (4 and 3 parameters; log10 of each pose weight, or the weight on the
raw scale, not a multiplier of ``base_pose``). ``diag`` always tunes them (``tune_pose`` has no
effect there).
"""

from __future__ import annotations

import numbers
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from winding_env.envs import weights as wmap

FloatArray = NDArray[np.float64]

STRUCTURES = ("diag", "tied", "ratio")
SCALES = ("log10", "raw")

#: The pose weights' bounds, in action order ``[w_axis, w_posture]``.
_POSE_LO = np.array([wmap.AXIS_BOUNDS[0], wmap.POSTURE_BOUNDS[0]])
_POSE_HI = np.array([wmap.AXIS_BOUNDS[1], wmap.POSTURE_BOUNDS[1]])


def action_map_of(env: Any) -> wmap.ActionMap:
    """The action map of an env (``env.unwrapped.action_map``); v0's 9-weight map for an env without one."""
    amap = getattr(getattr(env, "unwrapped", env), "action_map", None)
    return amap if isinstance(amap, wmap.ActionMap) else wmap.V0_MAP


def initial_weights_of(env: Any) -> dict[str, list[float]] | None:
    """The weights an env's ``reset`` runs (``env.unwrapped.config.initial_weights()``), None if it cannot say."""
    config = getattr(getattr(env, "unwrapped", env), "config", None)
    get = getattr(config, "initial_weights", None)
    return get() if callable(get) else None


def _checked_tuple(name: str, value: Any, bounds: list[tuple[float, float]]) -> None:
    n = len(bounds)
    if isinstance(value, str | bytes) or not hasattr(value, "__len__") or len(value) != n or not all(
            isinstance(v, numbers.Real) and not isinstance(v, bool) and b[0] <= float(v) <= b[1]
            for v, b in zip(value, bounds, strict=False)):  # NaN fails the comparison
        shown = ", ".join(f"[{b[0]:g}, {b[1]:g}]" for b in dict.fromkeys(bounds))
        raise ValueError(f"{name} must be {n} weights within the bounds {shown}, got {value!r}")


@dataclass(frozen=True)
class WeightSpace:
    """A parameterisation of the weights of an env's action (see the module docstring).

    Attributes:
        structure: ``"diag"`` (9 parameters; 11 with ``pose``), ``"tied"`` (2: one scale for Q,
            one for R) or ``"ratio"`` (1: log10 of the Q/R ratio); ``tied``/``ratio`` with
            ``tune_pose``: 2 more.
        scale: ``"log10"`` or ``"raw"``.
        base_q: Base ``diag Q`` that the tied scales multiply (ignored by ``"diag"``).
        base_r: Base ``diag R`` that the tied scales multiply (ignored by ``"diag"``).
        pose: The env's action carries the pose weights ``[w_axis, w_posture]`` (``TetraWinding-v1``).
        base_pose: The pose weights that ``tied`` and ``ratio`` hold (with ``pose``, without
            ``tune_pose``): the env's initial pose.
        tune_pose: ``tied``/``ratio`` with ``pose``: tune the two pose weights as well.
    """

    structure: str = "tied"
    scale: str = "log10"
    base_q: tuple[float, ...] = (1.0, 1.0, 1.0)
    base_r: tuple[float, ...] = (1.0,) * 6
    pose: bool = False
    base_pose: tuple[float, ...] = (0.1, 1.0)
    tune_pose: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.structure, str) or self.structure not in STRUCTURES:
            raise ValueError(f"structure must be one of {STRUCTURES}, got {self.structure!r}")
        if not isinstance(self.scale, str) or self.scale not in SCALES:
            raise ValueError(f"scale must be one of {SCALES}, got {self.scale!r}")
        if self.structure == "ratio" and self.scale != "log10":
            raise ValueError("structure 'ratio' works on the log10 scale only (scale='log10')")
        _checked_tuple("base_q", self.base_q, [wmap.Q_BOUNDS] * wmap.N_Q)
        _checked_tuple("base_r", self.base_r, [wmap.R_BOUNDS] * wmap.N_R)
        for name in ("pose", "tune_pose"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be True or False, got {getattr(self, name)!r}")
        _checked_tuple("base_pose", self.base_pose, [wmap.AXIS_BOUNDS, wmap.POSTURE_BOUNDS])
        if self.tune_pose and not self.pose:
            raise ValueError("tune_pose=True needs an action with the pose weights (pose=True, TetraWinding-v1)")

    @classmethod
    def for_env(cls, env: Any, structure: str = "tied", scale: str = "log10", tune_pose: bool = False,
                weights: Mapping[str, Any] | None = None) -> WeightSpace:
        """The space of ``env``'s action, its base the given ``weights`` (default: the env's initial ones)."""
        amap = action_map_of(env)
        w = dict(weights) if weights is not None else initial_weights_of(env) or {}
        kw: dict[str, Any] = {}
        if "Q" in w:
            kw["base_q"] = tuple(float(x) for x in w["Q"])
        if "R" in w:
            kw["base_r"] = tuple(float(x) for x in w["R"])
        if amap.pose and "pose" in w:
            kw["base_pose"] = tuple(float(x) for x in w["pose"])
        return cls(structure=structure, scale=scale, pose=amap.pose, tune_pose=tune_pose, **kw)

    # ------------------------------------------------------------------ sizes
    @property
    def action_map(self) -> wmap.ActionMap:
        """The env action map this space maps into."""
        return wmap.V1_MAP if self.pose else wmap.V0_MAP

    @property
    def _free_pose(self) -> bool:
        """The last two parameters are the pose weights."""
        return self.pose and (self.structure == "diag" or self.tune_pose)

    @property
    def _n_qr(self) -> int:
        """Parameters of the Q/R part."""
        return {"diag": wmap.N_WEIGHTS, "tied": 2, "ratio": 1}[self.structure]

    @property
    def dim(self) -> int:
        """Number of parameters."""
        return self._n_qr + (wmap.N_POSE if self._free_pose else 0)

    @property
    def names(self) -> list[str]:
        """Parameter names, for tables."""
        if self.structure == "diag":
            out = [f"Q{i + 1}" for i in range(wmap.N_Q)] + [f"R{i + 1}" for i in range(wmap.N_R)]
        else:
            out = ["Q", "R"] if self.structure == "tied" else ["log10(Q/R)"]
        return out + (["w_axis", "w_posture"] if self._free_pose else [])

    # ------------------------------------------------------------------ maps
    def _base(self) -> FloatArray:
        return np.concatenate([np.asarray(self.base_q, float), np.asarray(self.base_r, float)])

    def _groups(self) -> NDArray[np.int_]:
        """Index of the tied parameter of each of the 9 weights."""
        return np.array([0] * wmap.N_Q + [1] * wmap.N_R)

    def _check_theta(self, theta: ArrayLike) -> FloatArray:
        t = np.asarray(theta, dtype=np.float64).reshape(-1)
        if t.shape != (self.dim,):
            raise ValueError(f"theta must have {self.dim} elements, got shape {np.shape(theta)}")
        return t

    def _factors(self, theta: FloatArray) -> FloatArray:
        """The 9 weights (diag) or the 9 multipliers of the base (tied) selected by the Q/R part of ``theta``."""
        t = theta[: self._n_qr]
        if self.structure == "ratio":
            return 10.0 ** (0.5 * t[0] * np.where(self._groups() == 0, 1.0, -1.0))
        v = 10.0**t if self.scale == "log10" else t
        return v if self.structure == "diag" else v[self._groups()]

    def _pose_weights(self, theta: FloatArray) -> FloatArray:
        """``[w_axis, w_posture]`` of a projected ``theta`` (held: ``base_pose``)."""
        if not self._free_pose:
            return np.asarray(self.base_pose, dtype=np.float64)
        p = theta[self._n_qr :]
        v = 10.0**p if self.scale == "log10" else p
        return np.clip(v, _POSE_LO, _POSE_HI)  # rounding only: theta is already inside

    def to_weights(self, theta: ArrayLike) -> tuple[FloatArray, ...]:
        """``(diag Q, diag R)`` of ``theta`` (projected onto the bounds first); with ``pose``
        ``(diag Q, diag R, [w_axis, w_posture])``."""
        t = self.project(self._check_theta(theta))
        w = self._factors(t)
        if self.structure != "diag":
            w = w * self._base()
        lo, hi = wmap.weight_bounds()
        w = np.clip(w, lo, hi)  # rounding only: theta is already inside
        if self.pose:
            return w[: wmap.N_Q], w[wmap.N_Q :], self._pose_weights(t)
        return w[: wmap.N_Q], w[wmap.N_Q :]

    def weights_dict(self, theta: ArrayLike) -> dict[str, list[float]]:
        """The weights dict of ``theta`` (``"Q"``, ``"R"`` and, with ``pose``, ``"pose"``), JSON-ready."""
        return {k: v.tolist() for k, v in zip(self.action_map.keys, self.to_weights(theta), strict=True)}

    def to_action(self, theta: ArrayLike) -> FloatArray:
        """The env action of ``theta`` (9 elements; 11 with ``pose``)."""
        parts = self.to_weights(theta)
        if not self.pose:
            return wmap.weights_to_action(*parts)
        return self.action_map.to_action(dict(zip(self.action_map.keys, parts, strict=True)))

    def from_weights(self, q_diag: ArrayLike, r_diag: ArrayLike, pose: ArrayLike | None = None) -> FloatArray:
        """``theta`` of given weights (tied: the geometric mean of each group's multipliers).

        Args:
            q_diag: diag(Q), 3 weights.
            r_diag: diag(R), 6 weights.
            pose: ``[w_axis, w_posture]``: needed by a space that tunes them; a space that holds
                them accepts ``None`` or ``base_pose`` (to round-off); refused without ``pose``.

        Raises:
            ValueError: If a weight is outside its bounds or of the wrong shape, or ``pose`` does
                not fit the space (see above).
        """
        w = np.concatenate([np.asarray(q_diag, float).reshape(-1), np.asarray(r_diag, float).reshape(-1)])
        wmap.weights_to_action(w[: wmap.N_Q], w[wmap.N_Q :])  # validates
        p = self._checked_pose(pose)
        if self.structure != "diag":
            m = np.log10(w / self._base())
            g = self._groups()
            logs = np.array([m[g == k].mean() for k in range(2)])
            if self.structure == "ratio":
                logs = np.array([logs[0] - logs[1]])
        else:
            logs = np.log10(w)
        if p is not None:
            logs = np.concatenate([logs, np.log10(p)])
        return logs if self.scale == "log10" else 10.0**logs

    def _checked_pose(self, pose: ArrayLike | None) -> FloatArray | None:
        """The pose part of :meth:`from_weights`: the two weights to tune, or None when held."""
        if pose is None:
            if self._free_pose:
                raise ValueError(f"this {self.structure} space tunes the pose weights: from_weights needs pose "
                                 "[w_axis, w_posture]")
            return None
        if not self.pose:
            raise ValueError("pose weights given to a space without them (pose=False, TetraWinding-v0)")
        p = wmap.V1_MAP.flat({"Q": self.base_q, "R": self.base_r, "pose": pose})[wmap.N_WEIGHTS:]  # validates
        if self._free_pose:
            return p
        if not np.allclose(p, self.base_pose, rtol=1e-9, atol=0.0):
            raise ValueError(f"this {self.structure} space holds the pose weights at {list(self.base_pose)}, "
                             f"got {p.tolist()} (tune_pose=True tunes them)")
        return None

    def bounds(self) -> tuple[FloatArray, FloatArray]:
        """Lower and upper bounds of ``theta`` that keep every weight inside its bounds."""
        lo, hi = self._qr_bounds()
        if self._free_pose:
            p_lo, p_hi = (np.log10(_POSE_LO), np.log10(_POSE_HI)) if self.scale == "log10" else (_POSE_LO, _POSE_HI)
            return np.concatenate([lo, p_lo]), np.concatenate([hi, p_hi])
        return lo, hi

    def _qr_bounds(self) -> tuple[FloatArray, FloatArray]:
        lo, hi = wmap.weight_bounds()
        if self.structure == "ratio":  # Q = bq 10^(t/2) and R = br 10^(-t/2) both inside their bounds
            base = self._base()
            g = self._groups()
            log_lo, log_hi = np.log10(lo / base), np.log10(hi / base)
            t_lo = max(2.0 * np.max(log_lo[g == 0]), -2.0 * np.min(log_hi[g == 1]))
            t_hi = min(2.0 * np.min(log_hi[g == 0]), -2.0 * np.max(log_lo[g == 1]))
            return np.array([t_lo]) + 0.0, np.array([t_hi]) + 0.0  # + 0.0: no negative zero at an identity base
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
