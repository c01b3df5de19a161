"""The collision cylinders of the UR10e and its nozzle, their poses along a joint path, and cheap bounds.

Every collision shape of the shipped URDF is a cylinder (one per link, base to wrist 3); the
nozzle adds two, the body and the thread-contact tip (:class:`winding_env.geometry.Nozzle`), as
links fixed to the flange ``tool0``. :func:`robot_cylinders` lists them as data,
:func:`segments` places their axes along a whole joint path at once (a vectorised forward
kinematics of the URDF chain), :func:`tool_urdf` writes the robot with its nozzle as URDF text
(``tests/test_clearance.py`` holds the placements to PyBullet's of that URDF), and lower
bounds of the distances PyBullet computes let the search of :mod:`.search` skip the queries
that cannot matter. Beyond bounding spheres and capsules, the bounds are *separating gaps*:
for a unit direction ``w``, the lowest value of ``w . x`` over one body minus the highest over
the other is at most their distance, and at most minus their penetration depth when they
overlap. Over a cylinder of axis ``u`` and radius ``r`` that lowest value is its lower axis
end's less ``r sqrt(1 - (w . u)^2)``, exactly. Three tiers, each tighter and dearer, are
applied in turn to fewer entries (:meth:`.scene.ClearanceScene.check`):

* link to core: bounding spheres (:func:`sphere_core_bounds`); the best gap over the core's 14
  directions, face normals and vertex and edge-midpoint directions (:func:`fixed_core_bounds`);
  the gap along the line joining the closest points of the axis and the core, then climbed by
  support-point steps (:func:`refined_core_bounds`);
* link to link: bounding spheres (:func:`sphere_pair_bounds`); capsules, the axis distance
  minus both radii (:func:`capsule_pair_bounds`); the gap along the line joining the axes'
  closest points, climbed the same way (:func:`refined_pair_bounds`).

``tests/test_clearance.py`` holds every tier below the engine's distances.
"""

from __future__ import annotations

import functools
import math
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from winding_env import robot
from winding_env.geometry import Nozzle, tetrahedron_directions

FloatArray = NDArray[np.float64]
IndexArray = NDArray[np.intp]

#: Names of the two nozzle links of :func:`tool_urdf`.
NOZZLE_LINK, TIP_LINK = "nozzle", "nozzle_tip"


@dataclass(frozen=True)
class Cylinder:
    """A collision cylinder, its axis given by its two end centres in its link's frame.

    Attributes:
        link: URDF link name.
        start: (3,) centre of one end face in the link frame, m.
        end: (3,) centre of the other, m.
        radius: Radius, m.
    """

    link: str
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    radius: float


def _rpy_matrix(rpy: FloatArray) -> FloatArray:
    """URDF roll-pitch-yaw: ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    (cr, sr), (cp, sp), (cy, sy) = ((math.cos(a), math.sin(a)) for a in rpy)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _nozzle_axis(tcp_offset: FloatArray) -> tuple[FloatArray, float]:
    offset = np.asarray(tcp_offset, dtype=float).reshape(3)
    reach = float(np.linalg.norm(offset))
    return offset / reach, reach


def _urdf_cylinders() -> list[Cylinder]:
    root = ET.parse(robot.URDF_PATH).getroot()
    out = []
    for link in root.findall("link"):
        for col in link.findall("collision"):
            geom = col.find("geometry/cylinder")
            if geom is None:
                raise ValueError(f"{robot.URDF_PATH}: link {link.get('name')} has a non-cylinder collision shape")
            origin = col.find("origin")
            xyz = np.array([float(v) for v in (origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split()])
            rpy = np.array([float(v) for v in (origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split()])
            half = 0.5 * float(geom.get("length", "nan")) * _rpy_matrix(rpy)[:, 2]
            out.append(Cylinder(str(link.get("name")), tuple((xyz - half).tolist()), tuple((xyz + half).tolist()),
                                float(geom.get("radius", "nan"))))
    return out


@functools.lru_cache(maxsize=8)
def robot_cylinders(nozzle: Nozzle, tcp_offset: tuple[float, float, float]) -> tuple[Cylinder, ...]:
    """The URDF's cylinders (base to wrist 3, in file order), then the nozzle body and tip."""
    axis, reach = _nozzle_axis(np.array(tcp_offset))
    body = nozzle.body_length(tcp_offset)
    tool = (Cylinder(NOZZLE_LINK, (0.0, 0.0, 0.0), tuple((body * axis).tolist()), nozzle.radius),
            Cylinder(TIP_LINK, tuple((body * axis).tolist()), tuple((reach * axis).tolist()), nozzle.tip_radius))
    return (*_urdf_cylinders(), *tool)


def tool_urdf(nozzle: Nozzle, tcp_offset: tuple[float, float, float]) -> str:
    """The shipped URDF with the nozzle body and tip as massless links fixed to ``tool0``."""
    axis, _ = _nozzle_axis(np.array(tcp_offset))
    # rpy turning a cylinder's z axis onto the nozzle axis: Rz(yaw) Ry(pitch).
    rpy = f"0 {math.atan2(math.hypot(axis[0], axis[1]), axis[2])!r} {math.atan2(axis[1], axis[0])!r}"
    massless = ('<inertial><origin xyz="0 0 0"/><mass value="0"/>'
                '<inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>')
    links = []
    for parent, cyl in (("tool0", robot_cylinders(nozzle, tcp_offset)[-2]),
                        (NOZZLE_LINK, robot_cylinders(nozzle, tcp_offset)[-1])):
        start, end = np.array(cyl.start), np.array(cyl.end)
        centre = " ".join(repr(float(c)) for c in 0.5 * (start + end))
        length = float(np.linalg.norm(end - start))
        links.append(
            f'<joint name="{cyl.link}_joint" type="fixed"><parent link="{parent}"/><child link="{cyl.link}"/>'
            f'<origin xyz="0 0 0" rpy="0 0 0"/></joint>\n'
            f'<link name="{cyl.link}">{massless}<collision><origin xyz="{centre}" rpy="{rpy}"/>'
            f'<geometry><cylinder radius="{cyl.radius!r}" length="{length!r}"/></geometry></collision></link>\n')
    text = Path(robot.URDF_PATH).read_text()
    head, sep, _ = text.rpartition("</robot>")
    if not sep:
        raise ValueError(f"{robot.URDF_PATH} has no closing </robot> tag")
    return head + "".join(links) + sep + "\n"


def link_frames(q: FloatArray) -> dict[str, FloatArray]:
    """Poses (K, 4, 4) of every link of the URDF chain (base to ``tool0``) for joint rows ``q`` (K, 6).

    Raises:
        ValueError: If a joint of the chain does not turn about its z axis (the URDF is in DH form).
    """
    q = np.atleast_2d(np.asarray(q, dtype=float))
    n = q.shape[0]
    pose = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
    chain = robot.urdf_chain(robot.URDF_PATH, robot.FLANGE_FRAME)
    frames = {chain[0].parent: pose.copy()}
    col = 0
    for joint in chain:
        origin = np.eye(4)
        origin[:3, :3], origin[:3, 3] = _rpy_matrix(joint.rpy), joint.xyz
        pose = (pose.reshape(4 * n, 4) @ origin).reshape(n, 4, 4)  # one matrix product for all samples
        if joint.is_actuated:
            if not np.allclose(joint.axis, (0.0, 0.0, 1.0)):
                raise ValueError(f"joint {joint.name} does not turn about its z axis")
            c, s = np.cos(q[:, col])[:, None], np.sin(q[:, col])[:, None]
            x, y = pose[:, :, 0].copy(), pose[:, :, 1].copy()
            pose[:, :, 0], pose[:, :, 1] = c * x + s * y, c * y - s * x
            col += 1
        frames[joint.child] = pose
    frames[NOZZLE_LINK] = frames[TIP_LINK] = frames[robot.FLANGE_FRAME]
    return frames


def segments(q: FloatArray, cylinders: tuple[Cylinder, ...]) -> FloatArray:
    """World axis end points (K, len(cylinders), 2, 3) of the cylinders at every joint row of ``q``."""
    frames = link_frames(q)
    out = np.empty((np.atleast_2d(q).shape[0], len(cylinders), 2, 3))
    for i, cyl in enumerate(cylinders):
        pose = frames[cyl.link]
        ends = np.array([[*cyl.start, 1.0], [*cyl.end, 1.0]]).T  # (4, 2)
        out[:, i] = np.swapaxes((pose[:, :3].reshape(-1, 4) @ ends).reshape(-1, 3, 2), 1, 2)
    return out


def core_directions(vertices: FloatArray) -> FloatArray:
    """The 14 fixed unit directions of the core bounds (:func:`winding_env.geometry.tetrahedron_directions`)."""
    return tetrahedron_directions(vertices)[0]


def closest_on_triangle(p: FloatArray, a: FloatArray, b: FloatArray, c: FloatArray) -> FloatArray:
    """Closest points of the triangle ``abc`` (each (3,)) to the points ``p`` (..., 3).

    Ericson, *Real-Time Collision Detection*, 5.1.5, vectorised: the Voronoi region tests are
    applied from the last to the first, so that the first one that holds decides.
    """
    ab, ac = b - a, c - a
    ap, bp, cp = p - a, p - b, p - c
    d1, d2, d3, d4, d5, d6 = (np.sum(x * y, axis=-1) for x in (ap, bp, cp) for y in (ab, ac))
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        total = va + vb + vc
        out = a + ab * (vb / total)[..., None] + ac * (vc / total)[..., None]
        regions = (
            (va <= 0.0) & (d4 - d3 >= 0.0) & (d5 - d6 >= 0.0),
            (vb <= 0.0) & (d2 >= 0.0) & (d6 <= 0.0),
            (d6 >= 0.0) & (d5 <= d6),
            (vc <= 0.0) & (d1 >= 0.0) & (d3 <= 0.0),
            (d3 >= 0.0) & (d4 <= d3),
            (d1 <= 0.0) & (d2 <= 0.0),
        )
        points = (
            b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)))[..., None],
            a + ac * (d2 / (d2 - d6))[..., None],
            np.broadcast_to(c, out.shape),
            a + ab * (d1 / (d1 - d3))[..., None],
            np.broadcast_to(b, out.shape),
            np.broadcast_to(a, out.shape),
        )
        for region, point in zip(regions, points, strict=True):
            out = np.where(region[..., None], point, out)
    return out


def closest_on_tetrahedron(p: FloatArray, vertices: FloatArray) -> FloatArray:
    """Closest points of the tetrahedron's surface to the points ``p`` (..., 3)."""
    v = np.asarray(vertices, dtype=float)
    cands = np.stack([closest_on_triangle(p, *v[[i for i in range(4) if i != f]]) for f in range(4)])
    best = np.argmin(np.linalg.norm(cands - p, axis=-1), axis=0)
    return np.take_along_axis(cands, best[None, ..., None], axis=0)[0]


def _extent(seg: FloatArray, radii: FloatArray, w: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Lowest and highest ``w . x`` over cylinders: ``seg`` (m, 2, 3), ``radii`` (m,), directions ``w`` (m, d, 3)."""
    ends = np.sum(w[:, :, None, :] * seg[:, None, :, :], axis=-1)  # (m, d, 2)
    axis = seg[:, 1] - seg[:, 0]
    u = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    cos = np.sum(w * u[:, None, :], axis=-1)
    spread = radii[:, None] * np.sqrt(np.clip(1.0 - cos**2, 0.0, 1.0))
    return ends.min(axis=-1) - spread, ends.max(axis=-1) + spread


def _unit(x: FloatArray, fallback: FloatArray) -> FloatArray:
    length = np.linalg.norm(x, axis=-1, keepdims=True)
    return np.where(length > 1e-12, x / np.maximum(length, 1e-300), fallback)


def _cylinder_support(seg: FloatArray, radii: FloatArray, w: FloatArray) -> FloatArray:
    """The points (m, 3) of cylinders ``seg`` (m, 2, 3), ``radii`` (m,) furthest along unit ``w`` (m, 3)."""
    ends = np.where((np.sum(w * (seg[:, 1] - seg[:, 0]), -1) > 0.0)[:, None], seg[:, 1], seg[:, 0])
    u = _unit(seg[:, 1] - seg[:, 0], w)
    rim = _unit(w - np.sum(w * u, -1, keepdims=True) * u, np.zeros_like(w))
    return ends + radii[:, None] * rim


def _ascend(gap: Callable[[FloatArray, IndexArray], tuple[FloatArray, FloatArray]], w: FloatArray, steps: int,
            level: float) -> FloatArray:
    """Largest separating gaps found from directions ``w`` (m, 3) by support-point steps.

    ``gap(w, index)`` returns, for the entries ``index``, the gap along each direction and the
    vector from the second body's furthest point along ``w`` to the first body's lowest: at the
    best direction the two are parallel, so each step turns ``w`` toward that vector, by less at
    every step (a polytope's furthest point jumps between vertices). Every direction's gap is a
    valid bound; the steps only look for larger ones, and stop for an entry once its gap
    exceeds ``level`` (the caller needs no more).
    """
    index = np.arange(len(w))
    best, join = gap(w, index)
    for step in range(steps):
        index = np.flatnonzero(best <= level)
        if not index.size:
            break
        w[index] = _unit(w[index] + 0.7**step * _unit(join[index], w[index]), w[index])
        value, join[index] = gap(w[index], index)
        best[index] = np.maximum(best[index], value)
    return best


#: Support-point steps of the refined bounds.
ASCENT_STEPS = 12


def _core_starts(seg: FloatArray, radii: FloatArray, v: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Gaps (m,) of cylinders ``seg`` (m, 2, 3) against the core along their best starting direction, and it (m, 3).

    The candidates: the 14 fixed directions and the line joining the closest points of the axis
    and the core's surface (an axis end against a face, or the axis against an edge).
    """
    shape = seg[:, 0].shape
    fixed = core_directions(v)
    joins = [seg[:, e] - closest_on_tetrahedron(seg[:, e], v) for e in (0, 1)]
    for i in range(4):
        for j in range(i + 1, 4):
            on_axis, on_edge = segment_closest(seg[:, 0], seg[:, 1], np.broadcast_to(v[i], shape),
                                               np.broadcast_to(v[j], shape))
            joins.append(on_axis - on_edge)
    join = np.stack(joins, axis=1)  # (m, 8, 3)
    nearest = join[np.arange(len(seg)), np.argmin(np.linalg.norm(join, axis=-1), axis=1)]
    w = np.concatenate([_unit(nearest, fixed[0])[:, None], np.broadcast_to(fixed, (len(seg), 14, 3))], axis=1)
    low, _ = _extent(seg, radii, w)
    gaps = low - np.max(w @ v.T, axis=-1)
    best = np.argmax(gaps, axis=1)
    return gaps[np.arange(len(seg)), best], w[np.arange(len(seg)), best]


def _spheres(seg: FloatArray, radii: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Centres (..., 3) and radii (...) of the cylinders' bounding spheres."""
    half = 0.5 * np.linalg.norm(seg[..., 1, :] - seg[..., 0, :], axis=-1)
    return 0.5 * (seg[..., 0, :] + seg[..., 1, :]), np.sqrt(half**2 + np.asarray(radii, dtype=float) ** 2)


def sphere_core_bounds(seg: FloatArray, radii: FloatArray, vertices: FloatArray) -> FloatArray:
    """Lower bounds (K, n) of the cylinders' signed distances to the core from bounding spheres: the cheapest.

    ``seg`` (K, n, 2, 3) are the cylinders' axes (:func:`segments`), ``radii`` (n,). The bounds
    of :func:`fixed_core_bounds` and :func:`refined_core_bounds` are tighter and dearer, in that
    order.
    """
    v = np.asarray(vertices, dtype=float)
    centre = v.mean(axis=0)
    c, r = _spheres(seg, radii)
    return np.linalg.norm(c - centre, axis=-1) - r - float(np.max(np.linalg.norm(v - centre, axis=1)))


def fixed_core_bounds(seg: FloatArray, radii: FloatArray, vertices: FloatArray) -> FloatArray:
    """Lower bounds (m,) for cylinders ``seg`` (m, 2, 3), ``radii`` (m,): the best gap along the 14 fixed directions."""
    v = np.asarray(vertices, dtype=float)
    w = core_directions(v)
    low, _ = _extent(seg, np.asarray(radii, dtype=float), np.broadcast_to(w, (len(seg), 14, 3)))
    return np.max(low - np.max(w @ v.T, axis=1), axis=-1)


def refined_core_bounds(seg: FloatArray, radii: FloatArray, vertices: FloatArray,
                        level: float = math.inf) -> FloatArray:
    """Tighter lower bounds (m,) for cylinders ``seg`` (m, 2, 3), ``radii`` (m,) against the core.

    From the best starting direction of :func:`_core_starts`, support-point steps (:func:`_ascend`,
    stopping for an entry above ``level``): the tightest and dearest bound.
    """
    v = np.asarray(vertices, dtype=float)
    r = np.asarray(radii, dtype=float)
    _, start = _core_starts(seg, r, v)

    def gap(d: FloatArray, index: IndexArray) -> tuple[FloatArray, FloatArray]:
        lowest = _cylinder_support(seg[index], r[index], -d)
        top = v[np.argmax(d @ v.T, axis=1)]
        return np.sum(d * (lowest - top), -1), lowest - top

    return _ascend(gap, start, ASCENT_STEPS, level)


def segment_closest(p1: FloatArray, q1: FloatArray, p2: FloatArray, q2: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Closest points of segments ``p1q1`` and ``p2q2`` (arrays of (..., 3), segments of positive length).

    The clamped solution of Ericson, *Real-Time Collision Detection*, 5.1.9, vectorised.
    """
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e = np.sum(d1 * d1, -1), np.sum(d2 * d2, -1)
    b, c, f = np.sum(d1 * d2, -1), np.sum(d1 * r, -1), np.sum(d2 * r, -1)
    denom = a * e - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(denom > 1e-18 * a * e, np.clip((b * f - c * e) / denom, 0.0, 1.0), 0.0)
        t = (b * s + f) / e
        s = np.where(t < 0.0, np.clip(-c / a, 0.0, 1.0), np.where(t > 1.0, np.clip((b - c) / a, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    return p1 + s[..., None] * d1, p2 + t[..., None] * d2


def _pair_start(sa: FloatArray, ra: FloatArray, sb: FloatArray, rb: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Gap (m,) of cylinder pairs along the line joining their axes' closest points, and that line (m, 3).

    That gap is at least the capsule bound (axis distance minus both radii): the capsule of a
    cylinder (its axis swept by its radius) contains it.
    """
    pa, pb = segment_closest(sa[:, 0], sa[:, 1], sb[:, 0], sb[:, 1])
    w = _unit(pa - pb, _unit(sa[:, 1] - sa[:, 0], pa))
    low, _ = _extent(sa, ra, w[:, None])
    _, high = _extent(sb, rb, w[:, None])
    return (low - high)[:, 0], w


def sphere_pair_bounds(seg: FloatArray, radii: FloatArray, pairs: tuple[tuple[int, int], ...]) -> FloatArray:
    """Lower bounds (K, len(pairs)) of the cylinder pairs' signed distances from bounding spheres: the cheapest.

    The bounds of :func:`capsule_pair_bounds` and :func:`refined_pair_bounds` are tighter and
    dearer, in that order.
    """
    ia, ib = np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])
    c, r = _spheres(seg, np.broadcast_to(np.asarray(radii, dtype=float), seg.shape[:2]))
    return np.linalg.norm(c[:, ia] - c[:, ib], axis=-1) - r[:, ia] - r[:, ib]


def capsule_pair_bounds(sa: FloatArray, ra: FloatArray, sb: FloatArray, rb: FloatArray) -> FloatArray:
    """Lower bounds (m,) for cylinder pairs ``sa``, ``sb`` (m, 2, 3): axis distance minus both radii.

    The capsule of a cylinder (its axis swept by its radius) contains it, and pushing one
    capsule along the line joining the axes' closest points by that much separates them.
    """
    pa, pb = segment_closest(sa[:, 0], sa[:, 1], sb[:, 0], sb[:, 1])
    dist = np.linalg.norm(pa - pb, axis=-1)
    # Crossing axes leave no separating line to push along: no bound (-inf) there.
    return np.where(dist > 1e-12, dist - np.asarray(ra, dtype=float) - np.asarray(rb, dtype=float), -math.inf)


def refined_pair_bounds(sa: FloatArray, ra: FloatArray, sb: FloatArray, rb: FloatArray,
                        level: float = math.inf) -> FloatArray:
    """Tighter lower bounds (m,) for cylinder pairs ``sa``, ``sb`` (m, 2, 3) of radii ``ra``, ``rb`` (m,).

    From the line of :func:`_pair_start`, support-point steps (:func:`_ascend`, stopping for an
    entry above ``level``): the tightest and dearest bound.
    """
    ra, rb = np.asarray(ra, dtype=float), np.asarray(rb, dtype=float)
    _, start = _pair_start(sa, ra, sb, rb)

    def gap(d: FloatArray, index: IndexArray) -> tuple[FloatArray, FloatArray]:
        lowest, top = _cylinder_support(sa[index], ra[index], -d), _cylinder_support(sb[index], rb[index], d)
        return np.sum(d * (lowest - top), -1), lowest - top

    return _ascend(gap, start, ASCENT_STEPS, level)
