"""The action space: NMPC weights as normalised log-weights.

:class:`ActionMap` is the map of either registered version (v0: the 9 weights below; v1: those and
the pose-aware NMPC's two weights); the module functions are v0's 9-weight map.

Element ``i`` of an action ``a`` in ``[-1, 1]^9`` maps to a weight on a log10 scale between the
paper's bounds: ``diag(Q)`` (3 elements) in ``[1, 1e6]`` then ``diag(R)`` (6 elements) in
``[1e-6, 1]``; ``a_i = -1`` is the lower bound, ``+1`` the upper, ``0`` the geometric middle
(``Q = 1e3``, ``R = 1e-3``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

N_Q = 3
N_R = 6
N_WEIGHTS = N_Q + N_R

#: Bounds of diag(Q) and diag(R) (the paper's).
Q_BOUNDS: tuple[float, float] = (1.0, 1e6)
R_BOUNDS: tuple[float, float] = (1e-6, 1.0)

_LOG_LO = np.log10(np.array([Q_BOUNDS[0]] * N_Q + [R_BOUNDS[0]] * N_R))
_LOG_HI = np.log10(np.array([Q_BOUNDS[1]] * N_Q + [R_BOUNDS[1]] * N_R))


def weight_bounds() -> tuple[FloatArray, FloatArray]:
    """Lower and upper bounds of the 9 weights ``[diag Q, diag R]``."""
    return 10.0**_LOG_LO, 10.0**_LOG_HI


def action_to_weights(action: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Map an action in ``[-1, 1]^9`` to ``(diag Q, diag R)``.

    Raises:
        ValueError: If the action is not 9 finite numbers inside the box.
    """
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    if a.shape != (N_WEIGHTS,):
        raise ValueError(f"an action has {N_WEIGHTS} elements, got shape {np.shape(action)}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action has non-finite elements at indices {np.flatnonzero(~np.isfinite(a)).tolist()}")
    if np.any(np.abs(a) > 1.0):
        raise ValueError(f"action elements must lie in [-1, 1], got {a.tolist()}")
    logw = _LOG_LO + 0.5 * (a + 1.0) * (_LOG_HI - _LOG_LO)
    w = 10.0**logw
    return w[:N_Q], w[N_Q:]


def weights_to_action(q_diag: ArrayLike, r_diag: ArrayLike) -> FloatArray:
    """Inverse of :func:`action_to_weights` (float64, so that the round trip is exact).

    Raises:
        ValueError: If a weight is not finite and positive or lies outside its bounds.
    """
    q = np.asarray(q_diag, dtype=np.float64).reshape(-1)
    r = np.asarray(r_diag, dtype=np.float64).reshape(-1)
    if q.shape != (N_Q,) or r.shape != (N_R,):
        raise ValueError(f"expected diag(Q) of {N_Q} and diag(R) of {N_R} values, got {q.shape} and {r.shape}")
    w = np.concatenate([q, r])
    if not np.all(np.isfinite(w)) or np.any(w <= 0.0):
        raise ValueError(f"weights must be finite and positive, got {w.tolist()}")
    lo, hi = weight_bounds()
    tol = 1e-12
    if np.any(w < lo * (1 - tol)) or np.any(w > hi * (1 + tol)):
        raise ValueError(f"weights outside the bounds Q in {Q_BOUNDS}, R in {R_BOUNDS}: {w.tolist()}")
    a = 2.0 * (np.log10(w) - _LOG_LO) / (_LOG_HI - _LOG_LO) - 1.0
    return np.clip(a, -1.0, 1.0)


# ---------------------------------------------------------------------- the action map of either version
#: Bounds of the pose-aware NMPC's weights in ``TetraWinding-v1``'s action: ``w_axis`` (nozzle-axis
#: term, dimensionless like ``|z x z*|^2``) and ``w_posture`` (posture term, rad^-2, every joint).
#: Absolute weights, not relative to Q: on the default task at the nominal-best tied weights
#: ``w_axis = 100`` destabilises the loop and ``w_posture = 1e3`` misses the control-rate target, so
#: the upper bounds sit at those values; below the lower bounds a term has no measurable effect.
AXIS_BOUNDS: tuple[float, float] = (1e-4, 1e2)
POSTURE_BOUNDS: tuple[float, float] = (1e-3, 1e3)

#: Length of the pose part of an action: ``[w_axis, w_posture]``.
N_POSE = 2

#: Keys of a weights dict (``info["weights"]``, ``reset`` options), in action order.
WEIGHT_KEYS: tuple[str, str, str] = ("Q", "R", "pose")


@dataclass(frozen=True)
class ActionMap:
    """The env's action box ``[-1, 1]^n`` and the NMPC weights it selects.

    ``TetraWinding-v0`` (``pose=False``): ``n = 9``, ``[diag Q, diag R]`` as in :func:`action_to_weights`.
    ``TetraWinding-v1`` (``pose=True``): ``n = 11``, two more elements for ``[w_axis, w_posture]``
    on a log10 scale between :data:`AXIS_BOUNDS` and :data:`POSTURE_BOUNDS` (``0`` is the geometric
    middle, ``w_axis = 0.1``, ``w_posture = 1``).

    A weights dict has ``"Q"`` (3 values), ``"R"`` (6) and, with ``pose``, ``"pose"`` (2).
    """

    pose: bool = False

    @property
    def n(self) -> int:
        """Length of an action."""
        return N_WEIGHTS + (N_POSE if self.pose else 0)

    @property
    def names(self) -> tuple[str, ...]:
        """Names of the action's elements, for tables."""
        base = tuple(f"Q{i + 1}" for i in range(N_Q)) + tuple(f"R{i + 1}" for i in range(N_R))
        return base + (("w_axis", "w_posture") if self.pose else ())

    @property
    def keys(self) -> tuple[str, ...]:
        """Keys of this map's weights dicts."""
        return WEIGHT_KEYS if self.pose else WEIGHT_KEYS[:2]

    def log_bounds(self) -> tuple[FloatArray, FloatArray]:
        """log10 of the lower and upper bound of every weight, in action order."""
        if not self.pose:
            return _LOG_LO.copy(), _LOG_HI.copy()
        lo = np.log10([AXIS_BOUNDS[0], POSTURE_BOUNDS[0]])
        hi = np.log10([AXIS_BOUNDS[1], POSTURE_BOUNDS[1]])
        return np.concatenate([_LOG_LO, lo]), np.concatenate([_LOG_HI, hi])

    def bounds(self) -> tuple[FloatArray, FloatArray]:
        """Lower and upper bound of every weight, in action order."""
        lo, hi = self.log_bounds()
        return 10.0**lo, 10.0**hi

    def check_action(self, action: ArrayLike) -> FloatArray:
        """``action`` as float64 of shape ``(n,)``, finite and inside the box.

        Raises:
            ValueError: If it is not ``n`` finite numbers in ``[-1, 1]``.
        """
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (self.n,):
            raise ValueError(f"an action has {self.n} elements, got shape {np.shape(action)}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action has non-finite elements at indices {np.flatnonzero(~np.isfinite(a)).tolist()}")
        if np.any(np.abs(a) > 1.0):
            raise ValueError(f"action elements must lie in [-1, 1], got {a.tolist()}")
        return a

    def to_flat(self, action: ArrayLike) -> FloatArray:
        """The ``n`` weights selected by an action inside the box, in action order."""
        lo, hi = self.log_bounds()
        a = self.check_action(action)
        return 10.0 ** (lo + 0.5 * (a + 1.0) * (hi - lo))

    def to_weights(self, action: ArrayLike) -> dict[str, FloatArray]:
        """The weights dict (``"Q"``, ``"R"``, and ``"pose"`` with ``pose``) of an action inside the box."""
        return self.split(self.to_flat(action))

    def split(self, flat: ArrayLike) -> dict[str, FloatArray]:
        """A flat weight vector in action order as a weights dict."""
        w = np.asarray(flat, dtype=np.float64).reshape(-1)
        if w.shape != (self.n,):
            raise ValueError(f"expected {self.n} weights, got shape {np.shape(flat)}")
        out = {"Q": w[:N_Q].copy(), "R": w[N_Q:N_WEIGHTS].copy()}
        if self.pose:
            out["pose"] = w[N_WEIGHTS:].copy()
        return out

    def flat(self, weights: Mapping[str, ArrayLike]) -> FloatArray:
        """A weights dict as one flat vector in action order, validated against the bounds.

        Raises:
            ValueError: If a key is missing or unknown, a part has the wrong length, or a weight is
                not finite and positive or lies outside its bounds.
        """
        if not isinstance(weights, Mapping):
            raise ValueError(f"weights must be a dict with keys {list(self.keys)}, got {weights!r}")
        if set(weights) != set(self.keys):
            raise ValueError(f"weights must have the keys {list(self.keys)}, got {sorted(weights)}")
        sizes = {"Q": N_Q, "R": N_R, "pose": N_POSE}
        parts = []
        for key in self.keys:
            try:
                v = np.asarray(weights[key], dtype=np.float64).reshape(-1)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"weights[{key!r}] must be {sizes[key]} numbers, got {weights[key]!r}") from exc
            if v.shape != (sizes[key],):
                raise ValueError(f"weights[{key!r}] must be {sizes[key]} numbers, got {weights[key]!r}")
            parts.append(v)
        w = np.concatenate(parts)
        if not np.all(np.isfinite(w)) or np.any(w <= 0.0):
            raise ValueError(f"weights must be finite and positive, got {w.tolist()}")
        lo, hi = self.bounds()
        tol = 1e-12
        bad = np.flatnonzero((w < lo * (1 - tol)) | (w > hi * (1 + tol)))
        if bad.size:
            names = [self.names[i] for i in bad]
            raise ValueError(f"weights {names} = {w[bad].tolist()} outside their bounds "
                             f"{[(float(lo[i]), float(hi[i])) for i in bad]}")
        return w

    def to_action(self, weights: Mapping[str, ArrayLike]) -> FloatArray:
        """Inverse of :meth:`to_weights` (float64, so that the round trip is exact)."""
        w = self.flat(weights)
        lo, hi = self.log_bounds()
        return np.clip(2.0 * (np.log10(w) - lo) / (hi - lo) - 1.0, -1.0, 1.0)

    def as_lists(self, weights: Mapping[str, ArrayLike]) -> dict[str, list[float]]:
        """A weights dict JSON-ready (lists of floats), validated."""
        return {k: v.tolist() for k, v in self.split(self.flat(weights)).items()}


#: The action maps of the two registered versions.
V0_MAP = ActionMap(pose=False)
V1_MAP = ActionMap(pose=True)
