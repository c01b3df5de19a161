"""Closed-form inverse kinematics of the UR10e (wrist-decoupled, after Hawkins 2013).

Kinematic convention (standard Denavit-Hartenberg, SI units, radians)::

    T_{i-1,i}(q_i) = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i),    T = T_01 T_12 ... T_56

The base frame is DH frame 0 and the flange frame is DH frame 6. The numbers live in one frozen
:class:`~winding_env.robot.dh.DHParameters` record (:data:`~winding_env.robot.dh.UR10E_DH` by
default, read from the shipped URDF), so any arm of the Universal Robots
family (``a1 = a4 = a5 = a6 = 0``, ``d2 = d3 = 0``, ``alpha = [pi/2, 0, 0, pi/2, -pi/2, 0]``) can be
solved by passing its own numbers.

Method. Joints 2, 3 and 4 are parallel to each other, which decouples the problem:

1. Flange-to-frame-5 offset: ``p05 = p - d6 * z6``. Because ``d4`` is the only offset along the
   shoulder axis ``z1 = (sin q1, -cos q1, 0)``, ``p05 . z1 = d4`` gives the two shoulder branches
   ``q1 = atan2(p05y, p05x) + atan2(d4, +-sqrt(r^2 - d4^2))`` with ``r = |p05_xy|``.
2. The shoulder axis seen from the flange is ``(cos q6 sin q5, -sin q6 sin q5, cos q5)``, so
   ``cos q5 = z6 . z1``, ``sin q5 = +-hypot(x6 . z1, y6 . z1)`` (two wrist branches) and
   ``q6 = atan2(-(y6 . z1) / sin q5, (x6 . z1) / sin q5)``.
3. With ``q1, q5, q6`` known, the origin of frame 4 and its x-axis, expressed in frame 1, reduce
   joints 2-4 to a planar 3R chain: ``q3 = +-acos(...)`` (two elbow branches), then ``q2`` and
   ``q4 = (q2 + q3 + q4) - q2 - q3``.

This gives up to ``2 x 2 x 2 = 8`` solutions. Everything runs on Python floats (no small-matrix
numpy calls), so one call costs a few tens of microseconds.

Singular cases:

* Wrist singularity (``|sin q5| < WRIST_SINGULAR_TOL``, i.e. ``q5 = 0`` or ``pi``): axes 2, 3, 4
  and 6 are parallel and only ``q2 + q3 + q4 +- q6`` is determined, so ``q6`` is set to
  ``q6_hint`` (default 0; :func:`ik_closest` passes ``q_ref[5]``) and joints 2-4 absorb the
  rest. The two wrist branches coincide, so that shoulder branch yields one wrist branch (at
  most 2 solutions instead of 4). The returned solutions are exact (they reproduce ``T``), but
  the reachability of the planar sub-chain is checked for that ``q6`` only.
* Shoulder singularity (``r = |d4|``: the frame-5 origin lies on the cylinder of radius ``|d4|``
  about the base axis): the two shoulder branches merge and duplicates are removed. Points
  inside the cylinder (``r < |d4|``, including the base axis itself) are unreachable and give
  ``[]``. Only for an arm with ``d4 = 0`` is the base axis reachable; there ``q1`` is
  arbitrary and the solver uses ``q1 in {0, pi}`` (from ``atan2(0, 0) = 0``).
* Elbow singularity (arm fully stretched or folded): the two elbow branches merge; duplicates
  are removed. Slightly out-of-range cosines (``|c| <= 1 + COS_TOL``) are clamped.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from winding_env.robot.dh import UR10E_DH, DHParameters

FloatArray = NDArray[np.float64]

_TWO_PI = 2.0 * math.pi
_HALF_PI = 0.5 * math.pi

#: Tolerance on the orthonormality of the rotation part (and on the last row) of a pose.
ROTATION_TOL = 1e-6
#: ``|sin q5|`` below which the wrist is treated as singular and ``q6 = q6_hint``.
WRIST_SINGULAR_TOL = 1e-12
#: Cosines / sines within this much outside [-1, 1] are clamped instead of rejected.
COS_TOL = 1e-10
#: Round-off slack [rad] when testing a representative against a joint limit in
#: :func:`select_ik_solution` (one outside by at most this is clipped onto the limit).
_LIMIT_SLACK = 1e-12
#: Two solutions whose joint angles all agree within this (modulo 2 pi) are duplicates.
DUPLICATE_TOL = 1e-9


#: Default lower joint limits [rad]: +-2 pi on every joint except the elbow (+-pi).
DEFAULT_Q_MIN: tuple[float, ...] = (-_TWO_PI, -_TWO_PI, -math.pi, -_TWO_PI, -_TWO_PI, -_TWO_PI)
#: Default upper joint limits [rad].
DEFAULT_Q_MAX: tuple[float, ...] = (_TWO_PI, _TWO_PI, math.pi, _TWO_PI, _TWO_PI, _TWO_PI)

#: Default weights of the joint-displacement metric of :func:`select_ik_solution`: heavier on
#: the base joints, which move the most mass (``[6, 5, 4, 3, 2, 1] / 21``, summing to one).
DEFAULT_IK_WEIGHTS: tuple[float, ...] = tuple(w / 21.0 for w in (6.0, 5.0, 4.0, 3.0, 2.0, 1.0))


@lru_cache(maxsize=32)
def _check_ur_structure(dh: DHParameters) -> None:
    """Check that ``dh`` has the UR joint structure the closed-form solver relies on.

    Args:
        dh: Parameters to check.

    Raises:
        ValueError: If a structural zero or a twist differs from the UR pattern.
    """
    tol = 1e-12
    expected_alpha = (_HALF_PI, 0.0, 0.0, _HALF_PI, -_HALF_PI, 0.0)
    if any(abs(x - y) > tol for x, y in zip(dh.alpha, expected_alpha, strict=True)):
        raise ValueError(f"IK needs alpha = [pi/2, 0, 0, pi/2, -pi/2, 0], got {dh.alpha}")
    if any(abs(dh.a[i]) > tol for i in (0, 3, 4, 5)):
        raise ValueError(f"IK needs a1 = a4 = a5 = a6 = 0, got a = {dh.a}")
    if any(abs(dh.d[i]) > tol for i in (1, 2)):
        raise ValueError(f"IK needs d2 = d3 = 0, got d = {dh.d}")
    if abs(dh.a[1]) < tol or abs(dh.a[2]) < tol:
        raise ValueError(f"IK needs non-zero a2 and a3, got a = {dh.a}")



def _limits(
    q_min: ArrayLike | None, q_max: ArrayLike | None
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Resolve optional joint limits to two 6-tuples of floats.

    Args:
        q_min: Lower limits ``(6,)`` or ``None`` for :data:`DEFAULT_Q_MIN`.
        q_max: Upper limits ``(6,)`` or ``None`` for :data:`DEFAULT_Q_MAX`.

    Returns:
        ``(lo, hi)``.

    Raises:
        ValueError: If a limit vector is not six numbers or ``lo > hi`` somewhere.
    """
    lo = DEFAULT_Q_MIN if q_min is None else tuple(np.asarray(q_min, dtype=float).reshape(-1))
    hi = DEFAULT_Q_MAX if q_max is None else tuple(np.asarray(q_max, dtype=float).reshape(-1))
    if len(lo) != 6 or len(hi) != 6:
        raise ValueError("q_min and q_max must have 6 values each")
    if (q_min is not None or q_max is not None) and any(
        not (a <= b) for a, b in zip(lo, hi, strict=True)
    ):
        raise ValueError(f"need q_min <= q_max, got q_min={lo}, q_max={hi}")
    return lo, hi


def _wrap_into(angle: float, lo: float, hi: float) -> float | None:
    """The ``2 pi``-representative of ``angle`` inside ``[lo, hi]`` that is closest to zero.

    Args:
        angle: Any angle [rad].
        lo: Lower limit [rad].
        hi: Upper limit [rad].

    Returns:
        The representative, or ``None`` if no representative lies inside the limits.
    """
    w = math.remainder(angle, _TWO_PI)  # in [-pi, pi]
    if w == -math.pi:
        w = math.pi  # convention (-pi, pi]
    if lo <= w <= hi:
        return w
    if w < lo:  # every admissible representative is > pi: take the smallest
        v = w + _TWO_PI * math.ceil((lo - w) / _TWO_PI)
        return v if v <= hi else None
    v = w - _TWO_PI * math.ceil((w - hi) / _TWO_PI)  # all < -pi: take the largest
    return v if v >= lo else None


def _pose_entries(T: ArrayLike) -> list[list[float]]:
    """Validate a homogeneous flange pose and return it as nested Python floats.

    Args:
        T: Candidate ``(4, 4)`` transform.

    Returns:
        ``T`` as a list of four rows of floats.

    Raises:
        ValueError: On a wrong shape, a non-finite entry, a bad last row, or a rotation part
            that is not orthonormal with determinant +1 (within :data:`ROTATION_TOL`).
    """
    arr = np.asarray(T, dtype=float)
    if arr.shape != (4, 4):
        raise ValueError(f"T must be a (4, 4) homogeneous transform, got shape {arr.shape}")
    rows = arr.tolist()
    if not all(math.isfinite(v) for row in rows for v in row):
        raise ValueError("T contains non-finite entries (NaN or inf)")
    (r00, r01, r02, _), (r10, r11, r12, _), (r20, r21, r22, _), last = rows
    if (
        abs(last[0]) > ROTATION_TOL
        or abs(last[1]) > ROTATION_TOL
        or abs(last[2]) > ROTATION_TOL
        or abs(last[3] - 1.0) > ROTATION_TOL
    ):
        raise ValueError(f"the last row of T must be [0, 0, 0, 1], got {last}")
    gram = (
        r00 * r00 + r10 * r10 + r20 * r20 - 1.0,
        r01 * r01 + r11 * r11 + r21 * r21 - 1.0,
        r02 * r02 + r12 * r12 + r22 * r22 - 1.0,
        r00 * r01 + r10 * r11 + r20 * r21,
        r00 * r02 + r10 * r12 + r20 * r22,
        r01 * r02 + r11 * r12 + r21 * r22,
    )
    err = max(abs(g) for g in gram)
    if err > ROTATION_TOL:
        raise ValueError(
            f"the rotation part of T is not orthonormal (max |R^T R - I| = {err:.3g} "
            f"> {ROTATION_TOL:g})"
        )
    det = (
        r00 * (r11 * r22 - r12 * r21)
        - r01 * (r10 * r22 - r12 * r20)
        + r02 * (r10 * r21 - r11 * r20)
    )
    if det <= 0.0:
        raise ValueError(f"the rotation part of T is a reflection (det = {det:.3g})")
    return rows


def _is_duplicate(sol: list[float], kept: list[list[float]]) -> bool:
    """Whether ``sol`` equals one of ``kept`` within :data:`DUPLICATE_TOL` modulo ``2 pi``.

    Args:
        sol: Candidate solution.
        kept: Solutions accepted so far.

    Returns:
        ``True`` for a duplicate.
    """
    for other in kept:
        for x, y in zip(sol, other, strict=True):
            if abs(math.remainder(x - y, _TWO_PI)) > DUPLICATE_TOL:
                break
        else:
            return True
    return False


def inverse_kinematics(
    T: ArrayLike,
    dh: DHParameters = UR10E_DH,
    q_min: ArrayLike | None = None,
    q_max: ArrayLike | None = None,
    q6_hint: float = 0.0,
) -> list[FloatArray]:
    """All joint solutions (up to 8) that place the flange at pose ``T``.

    Each joint angle is mapped to its ``2 pi``-representative inside ``[q_min, q_max]`` that is
    closest to zero (with the default limits: wrapped to ``(-pi, pi]``); a solution with a joint
    that has no representative inside its limits is dropped. Duplicates (all joints within
    :data:`DUPLICATE_TOL` modulo ``2 pi``) are removed. See the module docstring for the
    wrist, shoulder and elbow singularities.

    Args:
        T: Flange pose, ``(4, 4)`` homogeneous transform of DH frame 6 in DH frame 0.
        dh: DH parameters of a UR-type arm.
        q_min: Lower joint limits ``(6,)`` [rad]; ``None`` for :data:`DEFAULT_Q_MIN`.
        q_max: Upper joint limits ``(6,)`` [rad]; ``None`` for :data:`DEFAULT_Q_MAX`.
        q6_hint: Value of ``q6`` used when the wrist is singular (``|sin q5|`` below
            :data:`WRIST_SINGULAR_TOL`) [rad].

    Returns:
        The solutions as ``(6,)`` arrays, in branch order (shoulder, wrist, elbow); ``[]`` if the
        pose is unreachable or no solution fits the limits.

    Raises:
        ValueError: If ``T`` is not a valid homogeneous transform (see :data:`ROTATION_TOL`),
            the limits are malformed, or ``dh`` does not have the UR joint structure.
    """
    rows = _pose_entries(T)
    _check_ur_structure(dh)
    lo, hi = _limits(q_min, q_max)

    (xx, yx, zx, px), (xy, yy, zy, py), (xz, yz, zz, pz), _ = rows
    d1, d4, d5, d6 = dh.d[0], dh.d[3], dh.d[4], dh.d[5]
    a2, a3 = dh.a[1], dh.a[2]

    # Origin of frame 5.
    p5x = px - d6 * zx
    p5y = py - d6 * zy
    p5z = pz - d6 * zz

    # Shoulder: r sin(q1 - phi) = d4.
    r2 = p5x * p5x + p5y * p5y
    h2 = r2 - d4 * d4
    if h2 < 0.0:
        if h2 < -2.0 * COS_TOL * max(abs(d4), 1.0):
            return []
        h2 = 0.0
    h = math.sqrt(h2)
    phi = math.atan2(p5y, p5x)
    shoulder = (phi + math.atan2(d4, h), phi + math.atan2(d4, -h))

    elbow_den = 2.0 * a2 * a3
    elbow_off = a2 * a2 + a3 * a3

    lo1, lo2, lo3, lo4, lo5, lo6 = lo
    hi1, hi2, hi3, hi4, hi5, hi6 = hi
    kept: list[list[float]] = []
    for q1 in shoulder:
        q1w = _wrap_into(q1, lo1, hi1)
        if q1w is None:
            continue
        c1, s1 = math.cos(q1), math.sin(q1)
        # Flange axes projected on the shoulder axis z1 = (s1, -c1, 0).
        xz1 = xx * s1 - xy * c1
        yz1 = yx * s1 - yy * c1
        zz1 = zx * s1 - zy * c1
        s5_abs = math.hypot(xz1, yz1)
        wrist: tuple[tuple[float, float], ...]
        if s5_abs < WRIST_SINGULAR_TOL:
            # Singular wrist: z6 = +-z1, q6 is free; one wrist branch (q5 = 0 or pi).
            wrist = ((math.atan2(0.0, zz1), q6_hint),)
        else:
            wrist = (
                (math.atan2(s5_abs, zz1), math.atan2(-yz1, xz1)),
                (math.atan2(-s5_abs, zz1), math.atan2(yz1, -xz1)),
            )
        for q5, q6 in wrist:
            q5w = _wrap_into(q5, lo5, hi5)
            q6w = _wrap_into(q6, lo6, hi6)
            if q5w is None or q6w is None:
                continue
            c5, s5 = math.cos(q5), math.sin(q5)
            c6, s6 = math.cos(q6), math.sin(q6)
            # y5 = s6 x6 + c6 y6; origin of frame 4 = p5 + d5 y5.
            p4x = p5x + d5 * (s6 * xx + c6 * yx)
            p4y = p5y + d5 * (s6 * xy + c6 * yy)
            p4z = p5z + d5 * (s6 * xz + c6 * yz)
            # x4 = c5 x5 - s5 z6 with x5 = c6 x6 - s6 y6.
            x4x = c5 * (c6 * xx - s6 * yx) - s5 * zx
            x4y = c5 * (c6 * xy - s6 * yy) - s5 * zy
            x4z = c5 * (c6 * xz - s6 * yz) - s5 * zz
            q234 = math.atan2(x4z, c1 * x4x + s1 * x4y)
            # Planar 2R sub-chain (joints 2, 3) in frame 1, then q4 from q2 + q3 + q4.
            u = c1 * p4x + s1 * p4y
            v = p4z - d1
            c3 = (u * u + v * v - elbow_off) / elbow_den
            if c3 > 1.0 or c3 < -1.0:
                if abs(c3) > 1.0 + COS_TOL:
                    continue
                c3 = 1.0 if c3 > 0.0 else -1.0
            s3_abs = math.sqrt(1.0 - c3 * c3)
            beta = math.atan2(v, u)
            for s3 in (s3_abs, -s3_abs):
                q3 = math.atan2(s3, c3)
                q2 = beta - math.atan2(a3 * s3, a2 + a3 * c3)
                q2w = _wrap_into(q2, lo2, hi2)
                q3w = _wrap_into(q3, lo3, hi3)
                q4w = _wrap_into(q234 - q2 - q3, lo4, hi4)
                if q2w is None or q3w is None or q4w is None:
                    continue
                sol = [q1w, q2w, q3w, q4w, q5w, q6w]
                if not _is_duplicate(sol, kept):
                    kept.append(sol)
    return list(np.array(kept)) if kept else []


def select_ik_solution(
    solutions: Sequence[ArrayLike],
    q_ref: ArrayLike,
    weights: ArrayLike | None = None,
    q_min: ArrayLike | None = None,
    q_max: ArrayLike | None = None,
) -> FloatArray | None:
    """The IK solution closest to a reference configuration.

    For every solution and joint, the ``2 pi``-representative inside ``[q_min, q_max]`` closest
    to ``q_ref`` is taken (one outside a limit by round-off only is clipped onto it; a solution
    with a joint that has none is inadmissible); the solution minimising
    ``sum_i w_i (q_i - q_ref_i)^2`` wins (the first one on ties).

    Args:
        solutions: Candidate joint vectors ``(6,)``, e.g. from :func:`inverse_kinematics`.
        q_ref: Reference joint vector ``(6,)`` [rad], e.g. the previous path sample.
        weights: Non-negative per-joint weights ``(6,)``; ``None`` for
            :data:`DEFAULT_IK_WEIGHTS` (``[6, 5, 4, 3, 2, 1] / 21``, heavier on the base).
        q_min: Lower joint limits ``(6,)`` [rad]; ``None`` for :data:`DEFAULT_Q_MIN`.
        q_max: Upper joint limits ``(6,)`` [rad]; ``None`` for :data:`DEFAULT_Q_MAX`.

    Returns:
        The chosen joint vector (with the chosen representatives), or ``None`` if there is no
        admissible solution.

    Raises:
        ValueError: If ``q_ref``, ``weights`` or the limits are malformed.
    """
    ref_l = np.asarray(q_ref, dtype=float).reshape(-1).tolist()
    if len(ref_l) != 6 or not all(map(math.isfinite, ref_l)):
        raise ValueError(f"q_ref must be 6 finite joint angles, got {q_ref!r}")
    if weights is None:
        w_l = list(DEFAULT_IK_WEIGHTS)
    else:
        w_l = np.asarray(weights, dtype=float).reshape(-1).tolist()
        if len(w_l) != 6 or not all(math.isfinite(x) and x >= 0.0 for x in w_l):
            raise ValueError(f"weights must be 6 finite non-negative numbers, got {weights!r}")
    lo, hi = _limits(q_min, q_max)

    two_pi, slack, isfinite, ceil = _TWO_PI, _LIMIT_SLACK, math.isfinite, math.ceil
    best: list[float] | None = None
    best_cost = math.inf
    for sol in solutions:
        if isinstance(sol, np.ndarray) and sol.ndim == 1 and sol.dtype == np.float64:
            values = sol.tolist()
        else:
            values = np.asarray(sol, dtype=float).reshape(-1).tolist()
        if len(values) != 6:
            raise ValueError(f"solutions must be joint vectors of length 6, got {sol!r}")
        cost = 0.0
        chosen: list[float] = []
        for x, r, wi, low, high in zip(values, ref_l, w_l, lo, hi, strict=True):
            if not isfinite(x):
                break
            # Representative closest to q_ref, pulled inside the limits if it lies outside (one
            # outside by round-off only, e.g. q_ref on a limit, is clipped onto it, not shifted).
            v = x + two_pi * round((r - x) / two_pi)
            if v > high:
                if v <= high + slack:
                    v = high
                else:
                    v -= two_pi * ceil((v - high) / two_pi)
                    if v < low:
                        if v < low - slack:
                            break
                        v = low
            elif v < low:
                if v >= low - slack:
                    v = low
                else:
                    v += two_pi * ceil((low - v) / two_pi)
                    if v > high:
                        if v > high + slack:
                            break
                        v = high
            cost += wi * (v - r) * (v - r)
            if cost >= best_cost:  # cannot win any more (ties keep the earlier solution)
                break
            chosen.append(v)
        else:
            best_cost, best = cost, chosen
    return None if best is None else np.array(best)


def ik_closest(
    T: ArrayLike,
    q_ref: ArrayLike,
    dh: DHParameters = UR10E_DH,
    weights: ArrayLike | None = None,
    q_min: ArrayLike | None = None,
    q_max: ArrayLike | None = None,
    q6_hint: float | None = None,
) -> FloatArray | None:
    """The IK solution of pose ``T`` closest to ``q_ref``.

    Chains :func:`inverse_kinematics` and :func:`select_ik_solution`.

    Args:
        T: Flange pose, ``(4, 4)`` homogeneous transform.
        q_ref: Reference joint vector ``(6,)`` [rad].
        dh: DH parameters of a UR-type arm.
        weights: Per-joint weights; ``None`` for :data:`DEFAULT_IK_WEIGHTS`.
        q_min: Lower joint limits ``(6,)``; ``None`` for :data:`DEFAULT_Q_MIN`.
        q_max: Upper joint limits ``(6,)``; ``None`` for :data:`DEFAULT_Q_MAX`.
        q6_hint: ``q6`` at a wrist singularity; ``None`` uses ``q_ref[5]`` (no wrist flip).

    Returns:
        The closest admissible solution, or ``None`` if there is none.

    Raises:
        ValueError: On a malformed ``T``, ``q_ref``, ``weights`` or limits.
    """
    ref = np.asarray(q_ref, dtype=float).reshape(-1)
    if ref.shape != (6,):
        raise ValueError(f"q_ref must have 6 joint angles, got shape {np.shape(q_ref)}")
    hint = float(ref[5]) if q6_hint is None else float(q6_hint)
    solutions = inverse_kinematics(T, dh=dh, q_min=q_min, q_max=q_max, q6_hint=hint)
    return select_ik_solution(solutions, ref, weights=weights, q_min=q_min, q_max=q_max)
