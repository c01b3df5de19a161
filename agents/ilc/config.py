"""The ILC tuner's configuration (:class:`ILCConfig`) and the storage of a sensitivity matrix.

What each field means and why the defaults are what they are: the docstring of :mod:`agents.ilc`
and ``agents/README.md``.
"""

from __future__ import annotations

import json
import math
import numbers
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.space import SCALES, STRUCTURES, WeightSpace
from winding_env.envs import weights as wmap

FloatArray = NDArray[np.float64]

LAWS = ("robust", "paper")
MODES = ("signed", "hinge")
REFRESH = ("secant", "perturb", "none")
DIFFERENCES = ("forward", "central")


# ---------------------------------------------------------------------------------------------- storage
def save_sensitivity(path: str | Path, S: ArrayLike, meta: dict[str, Any] | None = None) -> None:
    """Store ``S`` as ``.npy`` (the array only) or ``.json`` (``{"S": [[...]], **meta}``)."""
    p = Path(path)
    arr = np.asarray(S, dtype=np.float64)
    if p.suffix == ".npy":
        np.save(p, arr)
    else:
        p.write_text(json.dumps({"S": arr.tolist(), **(meta or {})}, indent=2))


def load_sensitivity(path: str | Path) -> FloatArray:
    """Load an ``S`` stored by :func:`save_sensitivity` (``.npy``, or ``.json`` with key ``"S"``)."""
    p = Path(path)
    if p.suffix == ".npy":
        return np.asarray(np.load(p), dtype=np.float64)
    data = json.loads(p.read_text())
    return np.asarray(data["S"] if isinstance(data, dict) else data, dtype=np.float64)


# ---------------------------------------------------------------------------------------------- the tuner
@dataclass(frozen=True)
class ILCConfig:
    """Hyper-parameters of :class:`ILCTuner`.

    ``ILCConfig()`` is the robust law; ``ILCConfig(law="paper")`` (or :meth:`paper`) the paper's, with the
    defaults it has always had (the tied space, probes of S, the secant refresh).

    Attributes:
        law: ``"robust"`` (default: the sensitivity from the cached nominal sweep, no probe on a real part, a
            trust-region step along log10(Q/R) that backs out of a chaotic or aborted loop; the docstring of
            :mod:`agents.ilc.tuner`) or ``"paper"`` (eq:ilc:closedform with probed S, Algorithm alg:ilc_nmpc).
        param: ``"tied"`` (one scale for Q, one for R), ``"ratio"`` (the Q/R ratio) or ``"diag"``
            (every weight of the action: 9 on ``TetraWinding-v0``, 11 on v1). None (default): ``"ratio"``
            for the robust law (the only one it takes), ``"tied"`` for the paper's.
        scale: ``"log10"`` (default) or ``"raw"`` (the paper's weights themselves).
        mode: ``"hinge"`` or ``"signed"`` (see the module docstring).
        delta: Perturbation of the sensitivity runs: decades (log10) or relative (raw).
        differences: ``"forward"`` (``n_w`` runs) or ``"central"`` (``2 n_w`` runs).
        alpha: Diagonal of alpha, KPI weights in the order of e: ``[rmse, du, sat, max]`` (4), or
            one per component of a longer e (v1: 6, ``[..., tilt, clear]``). 4 weights on an env whose
            e is longer weigh its further components 1 each.
        beta: Diagonal of beta (one value for every parameter).
        margin: Hinge mode: aim at ``e = -margin`` (0.5: half of each target).
        refresh: ``"secant"``, ``"perturb"`` or ``"none"``.
        l_max: Maximum repetitions with the law's weights (initial + updates).
        eps: Stop when ``||r||_2 <= eps`` (r: the mode's residual).
        stop_on_targets: Stop as soon as every target is met (the paper's rule); False: refine
            toward the mode's aim for the rest of ``l_max`` (see the module docstring).
        max_step: Trust radius (not in the paper): a step whose infinity norm exceeds it is scaled
            down to it (None: off). 1.5 decades never binds in the measured runs from identity with a
            measured ``S`` (largest step 1.33) but stops a stale or stored ``S`` from throwing the
            weights onto the bounds (the tied ratio Q/R moves at most 3 decades per update).
        min_step: A projected step smaller than this (inf-norm), i.e. one that would rerun the last
            weights, triggers a fresh perturbation estimate of ``S`` at that point (once per point).
        initial_q: diag(Q) of the first repetition (None: the env's, identity).
        initial_r: diag(R) of the first repetition (None: the env's, identity).
        sensitivity: Path of a stored ``S`` (``.npy`` / ``.json``) to reuse, or None to measure it.
        monitor: Keep watching the held weights and re-arm the law when a held repetition misses a
            target (see the module docstring); needs ``stop_on_targets``.
        tune_pose: ``TetraWinding-v1``, ``param`` ``"tied"``/``"ratio"``: tune the pose weights
            ``w_axis``, ``w_posture`` as two more parameters (False: hold them at the initial pose;
            ``"diag"`` always tunes them). Refused on a v0 env when the run starts.
        initial_pose: ``[w_axis, w_posture]`` of the first repetition (v1 only; None: the env's).
        safe: Monitoring that does no harm (needs ``monitor`` and a given ``S``; see the module docstring of
            :mod:`agents.ilc`): no perturbation probe ever runs (``S`` is measured offline and refreshed by
            the secant of the law's own steps), every step is at most ``safe_step`` and stays within
            ``safe_step`` of the weights seen making no scrap, and a step that does not improve on the
            weights it left falls back to the best weights of that arming, with the next arming deferred
            (1, 3, 7, ... missed held repetitions: an exponential back-off where no step helps).
        safe_step: The largest step of the safe law, and how far past the weights known to make no scrap it
            may go, in the law's parameters (decades on the log10 scale: 0.25, the nominal-best sweep's spacing).
        trust_radius: The robust law's largest step, decades of Q/R; halved after a step that made the
            residual worse than the best weights so far (the law then steps again from those).
        rearm_radius: The robust law with ``monitor`` (the benchmark's ``ilc-robust``): the step of an arming from
            held weights, decades of Q/R, and how far below the loop's stability edge (the sweep's, lowered to
            where a repetition was measured unstable) every such step stays (0.25: the sweep's spacing).
        rearm_below: Monitoring that does no harm (the robust law with ``monitor``, and ``safe``): once a step of
            the law has done worse since the targets were last met (the window of good weights may be closing), a
            held repetition that misses re-arms the law only if its worst error ``max_i e_i``, one repetition of
            drift ahead (the change between the last two held repetitions of the same weights), is at most this;
            past it (but no scrap: e <= 1) the weights are held. 0.5: half-way from the targets (e = 0) to the
            scrap line (e = 1); 1: every miss re-arms.
    """

    law: str = "robust"
    param: str | None = None
    scale: str = "log10"
    mode: str = "hinge"
    delta: float = 0.5
    differences: str = "forward"
    alpha: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)
    beta: float = 1.0
    margin: float = 0.5
    refresh: str = "secant"
    l_max: int = 10
    eps: float = 1e-3
    stop_on_targets: bool = True
    max_step: float | None = 1.5
    min_step: float = 1e-3
    initial_q: tuple[float, ...] | None = None
    initial_r: tuple[float, ...] | None = None
    sensitivity: str | None = None
    monitor: bool = False
    tune_pose: bool = False
    initial_pose: tuple[float, ...] | None = None
    safe: bool = False
    safe_step: float = 0.25
    trust_radius: float = 3.0
    rearm_radius: float = 0.25
    rearm_below: float = 0.5

    @classmethod
    def paper(cls, **fields: Any) -> ILCConfig:
        """The paper's law (``law="paper"``, the tied space unless ``param`` says otherwise) with ``fields``."""
        return cls(**{"law": "paper", **fields})

    def __post_init__(self) -> None:
        """Validate the fields.

        Raises:
            ValueError: Naming the field and its accepted values: ``param`` in
                :data:`agents.space.STRUCTURES`, ``scale`` in :data:`agents.space.SCALES`, ``mode``,
                ``refresh``, ``differences`` in :data:`MODES`, :data:`REFRESH`, :data:`DIFFERENCES`;
                ``delta`` in (0, 6], ``alpha`` 4 or 6 finite non-negative numbers not all zero, ``beta``
                finite positive, ``margin`` in [0, 1], ``l_max`` an integer in [1, 1000], ``eps`` and
                ``min_step`` finite non-negative, ``max_step`` None or finite positive,
                ``stop_on_targets`` a bool, ``initial_q``/``initial_r`` None or 3/6 weights within the
                bounds of the action space, ``initial_pose`` None or 2 weights within the pose bounds,
                ``tune_pose`` a bool, ``sensitivity`` None or a path, ``safe`` a bool that needs ``monitor``
                and a ``refresh`` other than ``"perturb"``, ``safe_step`` in (0, 6]; ``law`` in :data:`LAWS`,
                ``trust_radius`` in (0, 12], ``rearm_radius`` in (0, 3], ``rearm_below`` in (0, 1]; the robust
                law refuses the fields of the paper's it does not use (another ``param`` than ``"ratio"``,
                ``scale="raw"``, ``tune_pose``, ``safe``, ``sensitivity``, ``refresh="perturb"``).
        """
        if not isinstance(self.law, str) or self.law not in LAWS:
            raise ValueError(f"law must be one of {LAWS}, got {self.law!r}")
        if self.param is None:
            object.__setattr__(self, "param", "ratio" if self.law == "robust" else "tied")
        for name, allowed in (("param", STRUCTURES), ("scale", SCALES), ("mode", MODES), ("refresh", REFRESH),
                              ("differences", DIFFERENCES)):
            if not isinstance(getattr(self, name), str) or getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")
        _check_real("delta", self.delta, 0.0, 6.0, lo_open=True)
        alpha = self.alpha
        if isinstance(alpha, str | bytes) or not hasattr(alpha, "__len__") or len(alpha) not in (4, 6) \
                or not all(_is_real(a) and a >= 0 for a in alpha) or not any(a > 0 for a in alpha):
            raise ValueError(f"alpha must be 4 (or 6, one per component of v1's e) finite non-negative numbers, "
                             f"not all zero, got {alpha!r}")
        _check_real("beta", self.beta, 0.0, math.inf, lo_open=True)
        _check_real("margin", self.margin, 0.0, 1.0)
        if not (_is_real(self.l_max) and int(self.l_max) == self.l_max and 1 <= self.l_max <= 1000):
            raise ValueError(f"l_max must be an integer in [1, 1000], got {self.l_max!r}")
        _check_real("eps", self.eps, 0.0, math.inf)
        _check_real("min_step", self.min_step, 0.0, math.inf)
        if self.max_step is not None:
            _check_real("max_step", self.max_step, 0.0, math.inf, lo_open=True)
        if not isinstance(self.stop_on_targets, bool):
            raise ValueError(f"stop_on_targets must be True or False, got {self.stop_on_targets!r}")
        for name, n, bounds in (("initial_q", wmap.N_Q, wmap.Q_BOUNDS), ("initial_r", wmap.N_R, wmap.R_BOUNDS)):
            value = getattr(self, name)
            if value is not None and (isinstance(value, str | bytes) or not hasattr(value, "__len__")
                                      or len(value) != n or not all(_is_real(v) and bounds[0] <= v <= bounds[1]
                                                                    for v in value)):
                raise ValueError(f"{name} must be None or {n} weights within the bounds [{bounds[0]:g}, "
                                 f"{bounds[1]:g}], got {value!r}")
        if self.sensitivity is not None and not isinstance(self.sensitivity, str | os.PathLike):
            raise ValueError(f"sensitivity must be None or the path of a stored S (.npy/.json), "
                             f"got {self.sensitivity!r}")
        if not isinstance(self.tune_pose, bool):
            raise ValueError(f"tune_pose must be True or False, got {self.tune_pose!r}")
        pose = self.initial_pose
        if pose is not None and (isinstance(pose, str | bytes) or not hasattr(pose, "__len__") or len(pose) != 2
                                 or not all(_is_real(v) and b[0] <= v <= b[1]
                                            for v, b in zip(pose, (wmap.AXIS_BOUNDS, wmap.POSTURE_BOUNDS),
                                                            strict=True))):
            raise ValueError(f"initial_pose must be None or [w_axis, w_posture] within {wmap.AXIS_BOUNDS} and "
                             f"{wmap.POSTURE_BOUNDS}, got {pose!r}")
        # combinations: 'ratio' works on log10 only
        WeightSpace(structure=str(self.param), scale=self.scale, pose=True, tune_pose=self.tune_pose)
        if not isinstance(self.monitor, bool):
            raise ValueError(f"monitor must be True or False, got {self.monitor!r}")
        if self.monitor and not self.stop_on_targets:
            raise ValueError("monitor=True re-arms the law from held weights: it needs stop_on_targets=True")
        if not isinstance(self.safe, bool):
            raise ValueError(f"safe must be True or False, got {self.safe!r}")
        _check_real("safe_step", self.safe_step, 0.0, 6.0, lo_open=True)
        if self.safe and not self.monitor:
            raise ValueError("safe=True is a way of monitoring held weights: it needs monitor=True")
        if self.safe and self.refresh == "perturb":
            raise ValueError("safe=True runs no perturbation probe: refresh must be 'secant' or 'none', "
                             "not 'perturb'")
        _check_real("trust_radius", self.trust_radius, 0.0, 12.0, lo_open=True)
        _check_real("rearm_radius", self.rearm_radius, 0.0, 3.0, lo_open=True)
        _check_real("rearm_below", self.rearm_below, 0.0, 1.0, lo_open=True)
        if self.law == "robust":
            refused = [name for name, bad in (("param", self.param != "ratio"), ("scale", self.scale != "log10"),
                                               ("tune_pose", self.tune_pose), ("safe", self.safe),
                                               ("sensitivity", self.sensitivity is not None),
                                               ("refresh", self.refresh == "perturb")) if bad]
            if refused:
                raise ValueError(f"law='robust' steps along log10(Q/R) with the nominal sweep's sensitivity: it takes "
                                 f"param='ratio', scale='log10', no tune_pose, safe, sensitivity or refresh='perturb' "
                                 f"(got {', '.join(f'{n}={getattr(self, n)!r}' for n in refused)}); "
                                 f"law='paper' takes them")

    def alpha_for(self, n_e: int) -> FloatArray:
        """The diagonal of alpha for an error vector of ``n_e`` components (4 weights on a longer e: 1 each after).

        Raises:
            ValueError: If ``alpha`` has more weights than e has components, or 6 on an e of another length.
        """
        a = np.asarray(self.alpha, dtype=np.float64)
        if a.size == n_e:
            return a
        if a.size == 4 and n_e > 4:
            return np.concatenate([a, np.ones(n_e - 4)])
        raise ValueError(f"alpha has {a.size} weights, the env's error vector {n_e} components")


def _is_real(value: object) -> bool:
    """A finite real number (numpy scalars included; bools and strings are not)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


def _check_real(name: str, value: object, lo: float, hi: float, lo_open: bool = False) -> None:
    """Raise a ValueError naming ``name`` unless ``value`` is a finite number in ``[lo, hi]`` (``(lo, hi]``)."""
    if not (_is_real(value) and (lo < value if lo_open else lo <= value) and value <= hi):  # type: ignore[operator]
        bracket = "(" if lo_open else "["
        top = "inf)" if math.isinf(hi) else f"{hi:g}]"
        raise ValueError(f"{name} must be a finite number in {bracket}{lo:g}, {top}, got {value!r}")
