"""Collision geometry of the planner: exact NumPy distances and their smooth CasADi bounds.

Two obstacles are handled, each in two forms: an *exact* NumPy distance used to verify a planned
reference, and a *smooth conservative* CasADi expression (a lower bound of the exact distance)
used as an NLP constraint, so that satisfying the smooth constraint implies the exact one.

**Core (workspace clearance).** The core is a convex solid with outward face planes
``n_f . p <= b_f``. Outside a convex solid, every face plane with ``n_f . p - b_f > 0`` separates
the point from the solid, so ``max_f (n_f . p - b_f)`` is a lower bound of the Euclidean distance
(and the exact negative depth inside). The NLP uses the log-sum-exp lower bound of that maximum::

    d_obs(p) = (1 / beta) log sum_f exp(beta (n_f . p - b_f)) - log(4) / beta
             <= max_f (n_f . p - b_f) <= dist(p, core)          (outside the core)

with ``beta = CORE_SOFTNESS`` (log(4) / beta = 0.69 mm of extra conservatism). The exact check
(:func:`point_tetrahedron_distance`) is the minimum of four exact point-triangle distances
outside, and minus the distance to the nearest face plane inside.

**Self-collision (swept spheres).** Each link is a capsule (segment between two skeleton points
of the forward kinematics, plus a radius), see :data:`CAPSULES` and :data:`CAPSULE_PAIRS`. The
exact check is the segment-segment distance minus both radii. In the NLP, each capsule of radius
``r`` and length ``L`` is covered by ``n = ceil(L / r) + 1`` spheres spaced ``s = L / (n - 1) <= r``
along its segment, each of radius ``sqrt(r^2 + s^2 / 4)``; that union of spheres *contains* the
capsule, so sphere-sphere clearances bound the capsule clearances from below. All sphere pairs of
all checked capsule pairs are merged by a soft minimum, itself a lower bound of the minimum::

    d_self(q) = -(1 / beta_s) log sum_ij exp(-beta_s d_ij) <= min_ij d_ij

with ``beta_s = SELF_SOFTNESS``. One scalar constraint per stage keeps the NLP small.

**Nozzle body (optional, ``PlannerConfig.nozzle``).** The body of the
:class:`~winding_env.geometry.Nozzle` (radius ``r``, from the flange to ``tip_length`` short of
the TCP) is covered by spheres on its axis, spaced ``s <= NOZZLE_SPACING`` and of radius
``sqrt(r^2 + s^2 / 4)`` (their union contains the cylinder). A sphere's clearance is bounded
from below by the log-sum-exp of its centre's separating gaps along the core's 14 directions
(:func:`winding_env.geometry.tetrahedron_directions`), less ``log(14) / beta`` and the radius;
the spheres are merged by a soft minimum of sharpness ``NOZZLE_SOFTNESS``, a lower bound of the
smallest::

    d_nozzle(q) = softmin_i [ (1 / beta) log sum_w exp(beta (w . c_i - h_w)) - log(14) / beta - R ]
                <= dist(body, core)        (and < 0 whenever the body enters the core)

The thread-contact tip, the last ``tip_length``, works next to the core by design and is not
constrained (the TCP clearance ``d_min`` holds its end).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from winding_env import robot
from winding_env.geometry import Nozzle, tetrahedron_face_planes

FloatArray = NDArray[np.float64]

#: Sharpness of the log-sum-exp over the core's face planes, 1/m.
CORE_SOFTNESS = 2000.0
#: Sharpness of the soft minimum over sphere-pair clearances, 1/m (log(n_pairs) / beta_s <= 3 cm).
SELF_SOFTNESS = 200.0
#: Largest spacing of the spheres that cover the nozzle body, m.
NOZZLE_SPACING = 0.005
#: Sharpness of the soft minimum over the nozzle spheres, 1/m (log(18) / beta = 1.4 mm for the default body).
NOZZLE_SOFTNESS = 2000.0


@dataclass(frozen=True)
class Capsule:
    """A link capsule between two skeleton points.

    Attributes:
        name: Link name.
        start: Index of the first end point in :func:`skeleton_points` rows.
        end: Index of the second end point.
        radius: Capsule radius, m.
    """

    name: str
    start: int
    end: int
    radius: float


#: Link capsules of the UR10e and its tool. Skeleton rows (see :func:`skeleton_points`): 0 base,
#: 1 shoulder, 2 elbow, 3 wrist 1, 4 wrist 2, 5 flange, 6 TCP. Radii are the URDF collision
#: cylinders (base 95 mm, upper arm 75 mm, forearm and wrists 60 mm); the winding nozzle from
#: the flange to the TCP is a 20 mm capsule.
CAPSULES: tuple[Capsule, ...] = (
    Capsule("base", 0, 1, 0.095),
    Capsule("upper_arm", 1, 2, 0.075),
    Capsule("forearm", 2, 3, 0.060),
    Capsule("wrist_1", 3, 4, 0.060),
    Capsule("wrist_2", 4, 5, 0.060),
    Capsule("tool", 5, 6, 0.020),
)

#: Checked (non-adjacent) capsule pairs, by index into :data:`CAPSULES`. Left out besides the
#: adjacent pairs: forearm-wrist_2 and wrist_1-tool, which are only separated by a rigid 0.12 m
#: wrist link whose capsules touch by construction at the shared joint (their clearance is fixed
#: by the kinematics, not by the motion).
CAPSULE_PAIRS: tuple[tuple[int, int], ...] = (
    (0, 2), (0, 3), (0, 4), (0, 5),
    (1, 3), (1, 4), (1, 5),
    (2, 5),
)


# ----------------------------------------------------------------------------- exact (NumPy)


def point_triangle_distance(p: FloatArray, a: FloatArray, b: FloatArray, c: FloatArray) -> float:
    """Euclidean distance from point ``p`` to the (filled) triangle ``abc``.

    Closest-point classification by Voronoi regions of the vertices, edges and face
    (Ericson, *Real-Time Collision Detection*, 5.1.5).
    """
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = ab @ ap, ac @ ap
    if d1 <= 0.0 and d2 <= 0.0:
        return float(np.linalg.norm(ap))
    bp = p - b
    d3, d4 = ab @ bp, ac @ bp
    if d3 >= 0.0 and d4 <= d3:
        return float(np.linalg.norm(bp))
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        return float(np.linalg.norm(p - (a + d1 / (d1 - d3) * ab)))
    cp = p - c
    d5, d6 = ab @ cp, ac @ cp
    if d6 >= 0.0 and d5 <= d6:
        return float(np.linalg.norm(cp))
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        return float(np.linalg.norm(p - (a + d2 / (d2 - d6) * ac)))
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return float(np.linalg.norm(p - (b + w * (c - b))))
    denom = 1.0 / (va + vb + vc)
    closest = a + ab * (vb * denom) + ac * (vc * denom)
    return float(np.linalg.norm(p - closest))


def point_tetrahedron_distance(p: FloatArray, vertices: FloatArray,
                               planes: tuple[FloatArray, FloatArray] | None = None) -> float:
    """Signed distance from ``p`` to the solid tetrahedron ``vertices`` (4, 3): negative inside.

    Outside: the minimum of the exact distances to the four faces. Inside: minus the distance to
    the nearest face plane (exact for a convex solid). ``planes``: the face planes of ``vertices``
    (:func:`~winding_env.geometry.tetrahedron_face_planes`), when the caller has them already.
    """
    p = np.asarray(p, dtype=float)
    v = np.asarray(vertices, dtype=float)
    normals, offsets = tetrahedron_face_planes(v) if planes is None else planes
    plane_gap = normals @ p - offsets
    if np.max(plane_gap) <= 0.0:
        return float(np.max(plane_gap))
    return min(point_triangle_distance(p, *v[[i for i in range(4) if i != f]]) for f in range(4))


def min_point_tetrahedron_distance(points: FloatArray, vertices: FloatArray) -> tuple[float, int]:
    """``(min, argmin)`` of :func:`point_tetrahedron_distance` over the rows of ``points`` (n, 3).

    The same numbers as evaluating every point (the minimum is one of those evaluations; ties go to
    the first row), found by evaluating few: the largest face-plane gap of a point is a lower
    bound of its distance (its exact value inside), so the points are visited by increasing
    bound and the visit stops once a bound exceeds the minimum so far (with a 1e-9 m margin for
    the rounding of the batched bounds).
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    v = np.asarray(vertices, dtype=float)
    normals, offsets = tetrahedron_face_planes(v)
    bound = np.max(pts @ normals.T - offsets, axis=1)
    best, best_i = np.inf, -1
    for i in np.argsort(bound, kind="stable"):
        if bound[i] > best + 1e-9:
            break
        d = point_tetrahedron_distance(pts[i], v, (normals, offsets))
        if d < best or (d == best and i < best_i):
            best, best_i = d, int(i)
    return float(best), best_i


def max_polyline_distance(points: FloatArray, polyline: FloatArray) -> float:
    """Largest distance of the rows of ``points`` (n, 3) from the polyline ``polyline`` (m, 3).

    The same number as the minimum of :func:`segment_segment_distance` (each point as a degenerate segment) over
    the polyline's segments, maximised over the points, from the points that can hold the maximum only: a batched
    point-segment distance ranks the points, and the exact one is evaluated for those within 1e-9 m of the
    largest (the batched rounding is far below that).
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    w = np.asarray(polyline, dtype=float)
    a, b = w[:-1], w[1:]
    ab = b - a
    t = np.einsum("kmi,mi->km", pts[:, None, :] - a[None], ab) / np.maximum(np.einsum("mi,mi->m", ab, ab), 1e-300)
    closest = a[None] + np.clip(t, 0.0, 1.0)[:, :, None] * ab[None]
    approx = np.min(np.linalg.norm(pts[:, None, :] - closest, axis=2), axis=1)
    candidates = np.flatnonzero(approx >= np.max(approx) - 1e-9)
    return max(min(segment_segment_distance(pts[k], pts[k], a[i], b[i]) for i in range(len(a))) for k in candidates)


def segment_segment_distance(p1: FloatArray, q1: FloatArray, p2: FloatArray, q2: FloatArray) -> float:
    """Distance between segments ``p1q1`` and ``p2q2`` (Ericson, 5.1.9), degenerate segments allowed."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = d1 @ d1, d2 @ d2, d2 @ r
    eps = 1e-18
    if a <= eps and e <= eps:
        return float(np.linalg.norm(r))
    if a <= eps:
        s, t = 0.0, float(np.clip(f / e, 0.0, 1.0))
    else:
        c = d1 @ r
        if e <= eps:
            s, t = float(np.clip(-c / a, 0.0, 1.0)), 0.0
        else:
            b = d1 @ d2
            denom = a * e - b * b
            s = float(np.clip((b * f - c * e) / denom, 0.0, 1.0)) if denom > eps else 0.0
            t = float((b * s + f) / e)
            if t < 0.0:
                s, t = float(np.clip(-c / a, 0.0, 1.0)), 0.0
            elif t > 1.0:
                s, t = float(np.clip((b - c) / a, 0.0, 1.0)), 1.0
    return float(np.linalg.norm((p1 + s * d1) - (p2 + t * d2)))


def skeleton_points(q: FloatArray, tcp_offset: FloatArray) -> FloatArray:
    """(7, 3) skeleton of the arm and tool: base, shoulder, elbow, wrist 1, wrist 2, flange, TCP.

    The first six rows are :func:`winding_env.robot.link_positions` without its duplicate
    shoulder-lift row; the TCP is the flange pose applied to ``tcp_offset``.
    """
    links = robot.link_positions(q)
    pose = robot.flange_pose(q)
    tcp = pose[:3, 3] + pose[:3, :3] @ np.asarray(tcp_offset, dtype=float)
    return np.vstack([links[[0, 1, 3, 4, 5, 6]], tcp])


def capsule_distances(q: FloatArray, tcp_offset: FloatArray) -> FloatArray:
    """Exact surface clearances (len(CAPSULE_PAIRS),) of the checked capsule pairs at ``q``, m."""
    pts = skeleton_points(q, tcp_offset)
    out = np.empty(len(CAPSULE_PAIRS))
    for i, (ia, ib) in enumerate(CAPSULE_PAIRS):
        ca_, cb = CAPSULES[ia], CAPSULES[ib]
        seg = segment_segment_distance(pts[ca_.start], pts[ca_.end], pts[cb.start], pts[cb.end])
        out[i] = seg - ca_.radius - cb.radius
    return out


def min_capsule_distance(q: FloatArray, tcp_offset: FloatArray) -> tuple[float, int]:
    """``(min, sample)``: the smallest of :func:`capsule_distances` over the rows of ``q`` (K, 6) and the first
    sample that has it, the same numbers as evaluating every sample, from the pairs that can hold it only.

    A segment lies within half its length of its midpoint, so the midpoints' distance minus both half
    lengths and both radii bounds a pair's clearance from below; the (sample, pair) combinations are visited
    by increasing bound and the visit stops once a bound exceeds the minimum so far (1e-9 m margin).
    """
    pts = np.array([skeleton_points(qk, tcp_offset) for qk in np.atleast_2d(q)])  # (K, 7, 3)
    bounds = np.empty((len(pts), len(CAPSULE_PAIRS)))
    for i, (ia, ib) in enumerate(CAPSULE_PAIRS):
        ca_, cb = CAPSULES[ia], CAPSULES[ib]
        a0, a1, b0, b1 = pts[:, ca_.start], pts[:, ca_.end], pts[:, cb.start], pts[:, cb.end]
        mid = np.linalg.norm(0.5 * (a0 + a1) - 0.5 * (b0 + b1), axis=1)
        half = 0.5 * (np.linalg.norm(a1 - a0, axis=1) + np.linalg.norm(b1 - b0, axis=1))
        bounds[:, i] = mid - half - ca_.radius - cb.radius
    flat = bounds.reshape(-1)
    best, best_k = np.inf, -1
    for index in np.argsort(flat, kind="stable"):
        if flat[index] > best + 1e-9:
            break
        k, i = divmod(int(index), len(CAPSULE_PAIRS))
        ca_, cb = CAPSULES[CAPSULE_PAIRS[i][0]], CAPSULES[CAPSULE_PAIRS[i][1]]
        seg = segment_segment_distance(pts[k, ca_.start], pts[k, ca_.end], pts[k, cb.start], pts[k, cb.end])
        d = seg - ca_.radius - cb.radius
        if d < best or (d == best and k < best_k):
            best, best_k = d, k
    return float(best), best_k


# ----------------------------------------------------------------------------- smooth (CasADi)


def smooth_core_clearance(p: Any, normals: Any, offsets: Any, beta: float = CORE_SOFTNESS) -> Any:
    """Smooth lower bound ``d_obs(p)`` of the distance from ``p`` (CasADi 3-vector) to the core.

    ``normals`` (4, 3) and ``offsets`` (4,) may be NumPy arrays or CasADi expressions (parameters).
    """
    if isinstance(normals, np.ndarray):
        normals, offsets = ca.DM(normals), ca.DM(offsets)
    gaps = ca.mtimes(normals, p) - offsets
    return ca.logsumexp(beta * gaps) / beta - math.log(int(normals.shape[0])) / beta


def numpy_core_clearance(p: FloatArray, normals: FloatArray, offsets: FloatArray, beta: float = CORE_SOFTNESS) -> float:
    """NumPy twin of :func:`smooth_core_clearance`, for tests and reports."""
    z = beta * (normals @ np.asarray(p, dtype=float) - offsets)
    m = float(np.max(z))
    return (m + math.log(float(np.sum(np.exp(z - m))))) / beta - math.log(len(offsets)) / beta


def _sphere_chain(a: Any, b: Any, capsule: Capsule, length: float) -> tuple[list[Any], float]:
    n = math.ceil(length / capsule.radius) + 1
    spacing = length / (n - 1)
    radius = math.sqrt(capsule.radius**2 + 0.25 * spacing**2)
    return [a + (b - a) * (i / (n - 1)) for i in range(n)], radius


def capsule_lengths(tcp_offset: FloatArray) -> FloatArray:
    """Capsule lengths (len(CAPSULES),): constant, the links are rigid; evaluated at the home pose."""
    from winding_env.reference import Q_HOME

    pts = skeleton_points(np.array(Q_HOME), tcp_offset)
    return np.array([float(np.linalg.norm(pts[c.end] - pts[c.start])) for c in CAPSULES])


def smooth_self_clearance(points: list[Any], lengths: FloatArray, beta: float = SELF_SOFTNESS) -> Any:
    """Smooth lower bound ``d_self`` of the minimum clearance over :data:`CAPSULE_PAIRS`.

    Args:
        points: The seven skeleton points as CasADi 3-vectors (see :func:`skeleton_points`).
        lengths: Capsule lengths from :func:`capsule_lengths`, m.
        beta: Soft-minimum sharpness, 1/m.

    Returns:
        A CasADi scalar <= the exact minimum capsule clearance.
    """
    chains = [
        _sphere_chain(points[c.start], points[c.end], c, float(lengths[i])) for i, c in enumerate(CAPSULES)
    ]
    dists = []
    for ia, ib in CAPSULE_PAIRS:
        (sa, ra), (sb, rb) = chains[ia], chains[ib]
        for ca_ in sa:
            for cb in sb:
                diff = ca_ - cb
                dists.append(ca.sqrt(ca.dot(diff, diff) + 1e-12) - ra - rb)
    return -ca.logsumexp(-beta * ca.vertcat(*dists)) / beta


# ----------------------------------------------------------------------------- nozzle body


def nozzle_spheres(nozzle: Nozzle, tcp_offset: FloatArray | tuple[float, float, float],
                   spacing: float = NOZZLE_SPACING) -> tuple[tuple[float, ...], float]:
    """Sphere centres along the nozzle body, as fractions of the flange-to-TCP segment, and their radius, m."""
    reach = float(np.linalg.norm(np.asarray(tcp_offset, dtype=float)))
    body = nozzle.body_length(tcp_offset)
    n = math.ceil(body / spacing) + 1
    step = body / (n - 1)
    return tuple(i * step / reach for i in range(n)), math.sqrt(nozzle.radius**2 + 0.25 * step**2)


def smooth_nozzle_clearance(flange: Any, tcp: Any, fractions: tuple[float, ...], radius: float, directions: Any,
                            supports: Any, beta: float = CORE_SOFTNESS, beta_s: float = NOZZLE_SOFTNESS) -> Any:
    """Smooth lower bound ``d_nozzle`` of the nozzle body's clearance from the core (module docstring).

    Args:
        flange: Flange position, CasADi 3-vector.
        tcp: TCP position, CasADi 3-vector.
        fractions: Sphere centres as fractions of ``flange -> tcp`` (:func:`nozzle_spheres`).
        radius: Sphere radius, m.
        directions: (14, 3) unit directions of the core (NumPy or CasADi).
        supports: (14,) the core's support along each.
        beta: Sharpness of the log-sum-exp over the directions, 1/m.
        beta_s: Sharpness of the soft minimum over the spheres, 1/m.
    """
    if isinstance(directions, np.ndarray):
        directions, supports = ca.DM(directions), ca.DM(supports)
    n_dir = int(directions.shape[0])
    gaps = [ca.logsumexp(beta * (ca.mtimes(directions, flange + f * (tcp - flange)) - supports)) / beta
            - math.log(n_dir) / beta - radius for f in fractions]
    return -ca.logsumexp(-beta_s * ca.vertcat(*gaps)) / beta_s


def nozzle_body_clearance(flange: FloatArray, tcp: FloatArray, nozzle: Nozzle, vertices: FloatArray,
                          spacing: float = 0.001) -> FloatArray:
    """Clearance (K,) of the nozzle body from the core at each sample, from exact point distances, m.

    The smallest exact distance (:func:`point_tetrahedron_distance`) of axis points ``spacing``
    apart, minus the radius: exact where the closest point is on the body's side, and at most
    ``spacing / 2`` high there; low (on the safe side) where it is on the end face or its rim.
    """
    flange, tcp = np.atleast_2d(flange), np.atleast_2d(tcp)
    frac = _body_fractions(flange, tcp, nozzle, spacing)
    normals, offsets = tetrahedron_face_planes(np.asarray(vertices, dtype=float))
    return np.array([_sample_body_clearance(flange[k], tcp[k], frac, normals, offsets, nozzle, vertices)
                     for k in range(len(flange))])


def min_nozzle_body_clearance(flange: FloatArray, tcp: FloatArray, nozzle: Nozzle, vertices: FloatArray,
                              spacing: float = 0.001) -> tuple[float, int]:
    """``(min, argmin)`` of :func:`nozzle_body_clearance`, the same numbers, from the samples that can hold it.

    Every sample's face-plane gaps bound its clearance from below; the samples are visited by
    increasing bound and the visit stops once a bound exceeds the minimum so far (with a 1e-9 m
    margin for the rounding of the batched bounds); ties go to the first sample.
    """
    flange, tcp = np.atleast_2d(flange), np.atleast_2d(tcp)
    frac = _body_fractions(flange, tcp, nozzle, spacing)
    normals, offsets = tetrahedron_face_planes(np.asarray(vertices, dtype=float))
    pts = flange[:, None, :] + frac[None, :, None] * (tcp - flange)[:, None, :]
    bound = np.min(np.max(pts @ normals.T - offsets, axis=2), axis=1) - nozzle.radius
    best, best_k = np.inf, -1
    for k in np.argsort(bound, kind="stable"):
        if bound[k] > best + 1e-9:
            break
        d = _sample_body_clearance(flange[k], tcp[k], frac, normals, offsets, nozzle, vertices)
        if d < best or (d == best and k < best_k):
            best, best_k = d, int(k)
    return float(best), best_k


def _body_fractions(flange: FloatArray, tcp: FloatArray, nozzle: Nozzle, spacing: float) -> FloatArray:
    """Axis points of the body as fractions of flange -> TCP (from the first sample's reach; the tool is rigid)."""
    reach = float(np.linalg.norm(tcp - flange, axis=1)[0])
    body = nozzle.body_length((0.0, 0.0, reach))
    return np.linspace(0.0, body, math.ceil(body / spacing) + 1) / reach


def _sample_body_clearance(flange: FloatArray, tcp: FloatArray, frac: FloatArray, normals: FloatArray,
                           offsets: FloatArray, nozzle: Nozzle, vertices: FloatArray) -> float:
    pts = flange + frac[:, None] * (tcp - flange)
    lower = np.max(pts @ normals.T - offsets, axis=1)  # <= distance: skip the points that cannot be nearest
    best = math.inf
    for i in np.argsort(lower, kind="stable"):
        if lower[i] >= best:
            break
        best = min(best, point_tetrahedron_distance(pts[i], vertices, (normals, offsets)))
    return best - nozzle.radius

