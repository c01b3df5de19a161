"""Core geometry, winding pattern and the time-parameterised geometric path.

This layer knows nothing of robots or solvers: it turns a core and a winding pattern into a
dense, time-stamped Cartesian path for the tool centre point (TCP). The planner layer refines
it into a joint-space reference.

Conventions (all SI, robot base frame):

* The core is a regular tetrahedron of edge ``edge_length`` (80 mm by default) resting on one
  face: the base triangle is horizontal, the apex points up (+z). ``center`` is its centroid and
  ``yaw`` its rotation about the vertical axis. Vertex 0 is the apex; vertices 1-3 form the base.
* The TCP passes each vertex at the *thread-contact offset* ``contact_offset``: the waypoint is the
  vertex pushed outward, away from the centroid, so that the thread laid by the TCP wraps the
  vertex instead of cutting through the core.
* One layer is the closed 8-edge walk ``0-1-2-3-0-2-1-3-0``; it covers all six edges (edges 1-2
  and 3-0 twice) and starts and ends at the apex, so layers chain. Odd layers (0-based index 1, 3,
  ...) run the walk backwards so successive layers cross. The default is four layers.
* The path is traversed at ``tcp_speed`` with constant-acceleration ramps (``tcp_accel``): the
  speed drops to zero at the start and end and to a turn-angle dependent corner speed at every
  waypoint. Sampling at a fixed period therefore gives denser samples around sharp direction
  changes (corner refinement).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: One layer of the default pattern: a closed walk over the tetrahedron's vertices.
LAYER_WALK: tuple[int, ...] = (0, 1, 2, 3, 0, 2, 1, 3, 0)


def _is_finite_real(value: object) -> bool:
    """A finite real number (numpy scalars included; bools, strings and arrays are not)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


def tetrahedron_face_planes(vertices: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Outward unit normals (4, 3) and offsets (4,) of a tetrahedron; face ``f`` is opposite vertex ``f``.

    A point ``p`` is inside the solid when ``n_f . p <= b_f`` for every face.
    """
    v = np.asarray(vertices, dtype=float)
    centroid = v.mean(axis=0)
    normals = np.empty((4, 3))
    offsets = np.empty(4)
    for f in range(4):
        tri = v[[i for i in range(4) if i != f]]
        n = np.cross(tri[1] - tri[0], tri[2] - tri[0])
        n /= np.linalg.norm(n)
        if n @ (centroid - tri[0]) > 0.0:
            n = -n
        normals[f] = n
        offsets[f] = n @ tri[0]
    return normals, offsets


def tetrahedron_directions(vertices: FloatArray) -> tuple[FloatArray, FloatArray]:
    """14 outward unit directions of a tetrahedron (14, 3) and its support ``max_v w . v`` along each (14,).

    The 4 outward face normals, then the directions from the centroid to the 4 vertices and to
    the 6 edge midpoints. For any unit ``w``, ``w . p - support(w)`` is a separating gap: a lower
    bound of the distance from ``p`` to the solid (minus an upper bound of the depth inside);
    along these directions it is exact where the closest feature lies along one of them.
    """
    v = np.asarray(vertices, dtype=float)
    normals, _ = tetrahedron_face_planes(v)
    centroid = v.mean(axis=0)
    spokes = np.vstack([v - centroid, [0.5 * (v[i] + v[j]) - centroid for i in range(4) for j in range(i + 1, 4)]])
    w = np.vstack([normals, spokes / np.linalg.norm(spokes, axis=1, keepdims=True)])
    return w, np.max(w @ v.T, axis=1)


@dataclass(frozen=True)
class TetrahedralCore:
    """A regular tetrahedral winding core.

    Attributes:
        edge_length: Edge length in m.
        center: Centroid in the robot base frame, m.
        yaw: Rotation about the base-frame z axis, rad.
    """

    edge_length: float = 0.08
    center: tuple[float, float, float] = (-0.70, -0.17, 0.30)
    yaw: float = 0.0

    def __post_init__(self) -> None:
        """Validate the fields.

        Raises:
            ValueError: If ``edge_length`` is not a finite length in (0, 1] m, ``center`` not three
                finite coordinates in m, or ``yaw`` not a finite angle in rad.
        """
        if not (_is_finite_real(self.edge_length) and 0.0 < self.edge_length <= 1.0):
            raise ValueError(f"edge_length must be a finite length in (0, 1] m, got {self.edge_length!r}")
        if isinstance(self.center, str | bytes) or not hasattr(self.center, "__len__") or len(self.center) != 3 \
                or not all(_is_finite_real(c) for c in self.center):
            raise ValueError(f"center must be three finite coordinates in m, got {self.center!r}")
        if not _is_finite_real(self.yaw):
            raise ValueError(f"yaw must be a finite angle in rad, got {self.yaw!r}")

    @property
    def vertices(self) -> FloatArray:
        """(4, 3) vertex positions in the robot base frame; vertex 0 is the apex."""
        a = self.edge_length
        height = a * np.sqrt(2.0 / 3.0)
        r_base = a / np.sqrt(3.0)
        local = np.empty((4, 3))
        local[0] = (0.0, 0.0, 0.75 * height)
        for i in range(3):
            ang = 2.0 * np.pi * i / 3.0
            local[i + 1] = (r_base * np.cos(ang), r_base * np.sin(ang), -0.25 * height)
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return local @ rot.T + np.asarray(self.center, dtype=float)

    @property
    def face_planes(self) -> tuple[FloatArray, FloatArray]:
        """Outward unit normals (4, 3) and offsets (4,) with ``n_f . p <= b_f`` inside the solid."""
        return tetrahedron_face_planes(self.vertices)

    def contains(self, points: FloatArray) -> NDArray[np.bool_]:
        """True for each point (rows of an (n, 3) array) strictly inside the solid core."""
        normals, offsets = self.face_planes
        return np.all(np.atleast_2d(points) @ normals.T < offsets, axis=1)


def winding_pattern(layers: int) -> list[int]:
    """Vertex sequence of ``layers`` layers (see the module docstring).

    Args:
        layers: Number of layers, >= 1.

    Returns:
        The vertex indices visited in order, starting and ending at the apex.
    """
    if not (_is_finite_real(layers) and int(layers) == layers and layers >= 1):
        raise ValueError(f"layers must be a positive integer, got {layers!r}")
    seq = [LAYER_WALK[0]]
    for layer in range(int(layers)):
        walk = LAYER_WALK if layer % 2 == 0 else LAYER_WALK[::-1]
        seq.extend(walk[1:])
    return seq


def contact_waypoints(core: TetrahedralCore, pattern: list[int], contact_offset: float) -> FloatArray:
    """TCP waypoints: each visited vertex pushed outward from the centroid by ``contact_offset``."""
    if not np.isfinite(contact_offset) or contact_offset < 0.0:
        raise ValueError(f"contact_offset must be a non-negative length in m, got {contact_offset}")
    v = core.vertices
    centroid = v.mean(axis=0)
    out = v - centroid
    out /= np.linalg.norm(out, axis=1, keepdims=True)
    offset_vertices = v + contact_offset * out
    return offset_vertices[np.asarray(pattern, dtype=int)]


@dataclass(frozen=True)
class TimedPath:
    """A time-stamped TCP path sampled at a fixed period.

    Attributes:
        t: (K,) sample times, s (``t[k] = k * dt``).
        p: (K, 3) TCP positions, m.
        waypoints: (M, 3) the waypoints the path joins.
        waypoint_samples: (M,) index of the sample nearest to each waypoint.
        dt: Sampling period, s.
    """

    t: FloatArray
    p: FloatArray
    waypoints: FloatArray
    waypoint_samples: NDArray[np.int64]
    dt: float


def corner_speed(turn_angle: float, tcp_speed: float, min_fraction: float = 0.2) -> float:
    """Speed allowed at a waypoint whose path direction turns by ``turn_angle`` rad.

    ``tcp_speed * max(min_fraction, cos(turn_angle / 2))``: full speed on a straight line, down to
    ``min_fraction`` of it at a reversal.
    """
    return tcp_speed * max(min_fraction, float(np.cos(0.5 * turn_angle)))


def time_parameterise(
    waypoints: FloatArray,
    dt: float,
    tcp_speed: float,
    tcp_accel: float,
    ds: float = 1e-4,
) -> TimedPath:
    """Sample the polyline through ``waypoints`` at period ``dt`` with a corner-aware speed profile.

    The speed along the arc length ``s`` is ``min(tcp_speed, sqrt(v_c^2 + 2 a |s - s_c|))`` over
    all corners ``c`` (including the two ends, where ``v_c = 0``): the TCP brakes with constant
    deceleration ``tcp_accel`` into each corner and accelerates out of it.

    Args:
        waypoints: (M, 3) points, M >= 2, consecutive points distinct.
        dt: Sampling period, s.
        tcp_speed: Cruise speed, m/s.
        tcp_accel: Tangential acceleration of the ramps, m/s^2.
        ds: Arc-length resolution of the integration, m.

    Returns:
        The sampled path; its last sample is the last waypoint.
    """
    w = np.asarray(waypoints, dtype=float)
    if w.ndim != 2 or w.shape[1] != 3 or w.shape[0] < 2:
        raise ValueError(f"waypoints must be an (M, 3) array with M >= 2, got shape {w.shape}")
    for name, val in (("dt", dt), ("tcp_speed", tcp_speed), ("tcp_accel", tcp_accel)):
        if not np.isfinite(val) or val <= 0.0:
            raise ValueError(f"{name} must be positive and finite, got {val}")
    seg = np.diff(w, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    if np.any(seg_len < 1e-9):
        raise ValueError("consecutive waypoints must be distinct")
    s_way = np.concatenate([[0.0], np.cumsum(seg_len)])
    total = s_way[-1]

    v_corner = np.zeros(len(w))
    for i in range(1, len(w) - 1):
        d0, d1 = seg[i - 1] / seg_len[i - 1], seg[i] / seg_len[i]
        angle = float(np.arccos(np.clip(d0 @ d1, -1.0, 1.0)))
        v_corner[i] = corner_speed(angle, tcp_speed)

    n_grid = max(int(np.ceil(total / ds)), 2)
    s_grid = np.linspace(0.0, total, n_grid + 1)
    s_mid = 0.5 * (s_grid[1:] + s_grid[:-1])
    speed = np.full_like(s_mid, tcp_speed)
    for s_c, v_c in zip(s_way, v_corner, strict=True):
        speed = np.minimum(speed, np.sqrt(v_c**2 + 2.0 * tcp_accel * np.abs(s_mid - s_c)))
    t_grid = np.concatenate([[0.0], np.cumsum(np.diff(s_grid) / speed)])

    n_samples = int(np.ceil(t_grid[-1] / dt)) + 1
    t = np.arange(n_samples, dtype=np.float64) * dt
    s = np.interp(t, t_grid, s_grid)
    s[-1] = total
    seg_idx = np.clip(np.searchsorted(s_way, s, side="right") - 1, 0, len(seg) - 1)
    frac = (s - s_way[seg_idx]) / seg_len[seg_idx]
    p = w[seg_idx] + frac[:, None] * seg[seg_idx]
    t_way = np.interp(s_way, s_grid, t_grid)
    way_samples = np.clip(np.rint(t_way / dt).astype(np.int64), 0, n_samples - 1)
    return TimedPath(t=t, p=p, waypoints=w, waypoint_samples=way_samples, dt=float(dt))


@dataclass(frozen=True)
class Nozzle:
    """The winding tool between the flange and the TCP, as collision geometry.

    Two coaxial cylinders on the segment from the flange to the TCP (the direction of the TCP
    offset; 100 mm along the flange z axis by default):

    * the **body**, from the flange to ``tip_length`` short of the TCP, of radius ``radius``:
      the thread-guide tube. 10 mm (a 20 mm outer diameter) is a steel tube that carries a
      carbon roving in a ceramic liner with room for its wall and the fitting;
    * the **thread-contact tip**, the last ``tip_length`` before the TCP, of radius
      ``tip_radius``: the eyelet the roving leaves through (6 mm outer diameter). The TCP
      passes each vertex 15 mm outward (``TaskConfig.contact_offset``) and the thread wraps
      the core from there, so the tool's last 15 mm work next to the core by design: their
      clearance is reported, not counted as a collision.

    With the default 100 mm TCP offset the body is 85 mm long.

    Attributes:
        radius: Body radius, m.
        tip_length: Length of the thread-contact tip, m.
        tip_radius: Tip radius, m (at most ``radius``).

    Raises:
        ValueError: If a dimension is not a positive finite length of at most 0.1 m, or the tip
            is wider than the body.
    """

    radius: float = 0.010
    tip_length: float = 0.015
    tip_radius: float = 0.003

    def __post_init__(self) -> None:
        for name in ("radius", "tip_length", "tip_radius"):
            value = getattr(self, name)
            if not (_is_finite_real(value) and 0.0 < value <= 0.1):
                raise ValueError(f"Nozzle.{name} must be a length in (0, 0.1] m, got {value!r}")
            object.__setattr__(self, name, float(value))
        if self.tip_radius > self.radius:
            raise ValueError(f"Nozzle.tip_radius ({self.tip_radius} m) must not exceed radius ({self.radius} m)")

    def body_length(self, tcp_offset: FloatArray | tuple[float, float, float]) -> float:
        """Length of the body for a TCP at ``tcp_offset`` (flange frame), m.

        Raises:
            ValueError: If the TCP is not farther from the flange than the tip is long.
        """
        reach = float(np.linalg.norm(np.asarray(tcp_offset, dtype=float)))
        if not reach > self.tip_length:
            raise ValueError(f"the TCP offset ({reach} m) must be longer than the nozzle tip ({self.tip_length} m)")
        return reach - self.tip_length
