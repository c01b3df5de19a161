"""The closed-loop reference: the geometric winding path, time-stamped and solved into joints.

This is the interpolated reference of the paper's path-planner section *before* the open-loop
NMPC refinement: TCP waypoints at the thread-contact offset of each vertex, joined by straight
lines, sampled every ``Ts`` with a corner-aware speed profile (:mod:`winding_env.geometry`), and
mapped to joint positions by the analytic inverse kinematics at a constant tool orientation,
each sample taking the solution closest to the previous one.

The reference respects the joint-velocity limits with a margin: when a finite-difference joint
velocity exceeds ``velocity_margin`` times its limit, the whole path is slowed down and rebuilt.
"""

from __future__ import annotations

import functools
import logging
import math
import numbers
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from winding_env import geometry, robot
from winding_env.robot.ik import ik_closest

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)

#: Constant flange orientation along the path: tool axis (flange z) pointing straight down.
TOOL_DOWN: tuple[tuple[float, ...], ...] = ((0.0, 1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, -1.0))

#: Configuration the first IK solution is chosen closest to (elbow up, wrist down).
Q_HOME: tuple[float, ...] = (0.0, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0)


def _real(value: object) -> bool:
    """A finite real number (numpy scalars included; bools, strings and arrays are not)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True)
class TaskConfig:
    """Everything that defines the reference of a winding task.

    Attributes:
        core: The winding core.
        layers: Number of winding layers (each an 8-edge walk, see :mod:`winding_env.geometry`).
        edges: Keep only the first ``edges`` edges of the pattern (None: all); for short tasks.
        contact_offset: Radial offset of the TCP path from each vertex, m.
        tcp_offset: TCP (thread-contact point of the nozzle) in the flange frame, m.
        tcp_speed: Cruise TCP speed, m/s.
        tcp_accel: TCP acceleration of the speed ramps, m/s^2.
        dt: Sampling time of the reference (the NMPC's Ts), s.
        velocity_margin: Largest admitted fraction of a joint-velocity limit.
    """

    core: geometry.TetrahedralCore = field(default_factory=geometry.TetrahedralCore)
    layers: int = 4
    edges: int | None = None
    contact_offset: float = 0.015
    tcp_offset: tuple[float, float, float] = (0.0, 0.0, 0.10)
    tcp_speed: float = 0.20
    tcp_accel: float = 1.0
    dt: float = 0.008
    velocity_margin: float = 0.8

    def __post_init__(self) -> None:
        """Validate the fields (before anything is built from them).

        Raises:
            ValueError: Naming the field and its accepted range: ``core`` not a
                :class:`~winding_env.geometry.TetrahedralCore`, ``layers`` not a positive integer,
                ``edges`` not None or an integer in [1, 8 layers], ``contact_offset`` outside
                [0, 0.1] m, ``tcp_offset`` not three finite coordinates within 0.5 m of the flange,
                ``tcp_speed`` outside (0, 10] m/s, ``tcp_accel`` outside (0, 100] m/s^2, ``dt``
                outside (0, 0.1] s, ``velocity_margin`` outside (0, 1].
        """
        if not isinstance(self.core, geometry.TetrahedralCore):
            raise ValueError(f"core must be a winding_env.geometry.TetrahedralCore, got {self.core!r}")
        n_edges = len(geometry.winding_pattern(self.layers)) - 1  # also validates layers
        if self.edges is not None and not (_real(self.edges) and int(self.edges) == self.edges
                                           and 1 <= self.edges <= n_edges):
            raise ValueError(f"edges must be None or an integer in [1, {n_edges}] for {self.layers} layer(s), "
                             f"got {self.edges!r}")
        offset = self.tcp_offset
        if isinstance(offset, str | bytes) or not hasattr(offset, "__len__") or len(offset) != 3 \
                or not all(_real(c) for c in offset) or math.hypot(*offset) > 0.5:
            raise ValueError(f"tcp_offset must be three finite coordinates in m within 0.5 m of the flange, "
                             f"got {offset!r}")
        # name, range (as written in the message), lower bound included, upper bound
        ranges = (("contact_offset", "[0, 0.1] m", True, 0.0, 0.1), ("tcp_speed", "(0, 10] m/s", False, 0.0, 10.0),
                  ("tcp_accel", "(0, 100] m/s^2", False, 0.0, 100.0), ("dt", "(0, 0.1] s", False, 0.0, 0.1),
                  ("velocity_margin", "(0, 1]", False, 0.0, 1.0))
        for name, text, closed, lo, hi in ranges:
            value = getattr(self, name)
            if not (_real(value) and (lo <= value if closed else lo < value) and value <= hi):
                raise ValueError(f"{name} must be a number in {text}, got {value!r}")


@dataclass(frozen=True)
class Reference:
    """A time-stamped reference for the tracking NMPC.

    Attributes:
        t: (K,) sample times, s.
        p: (K, 3) TCP positions, m.
        q: (K, 6) joint positions, rad.
        u: (K, 6) joint velocities ``(q[k+1] - q[k]) / dt`` (zero at the last sample), rad/s.
        waypoints: (M, 3) TCP waypoints (offset vertices in pattern order), m.
        waypoint_samples: (M,) sample index of each waypoint.
        tcp_speed: The cruise speed actually used (lower than requested if slowed), m/s.
    """

    t: FloatArray
    p: FloatArray
    q: FloatArray
    u: FloatArray
    waypoints: FloatArray
    waypoint_samples: NDArray[np.int64]
    tcp_speed: float

    @property
    def n_samples(self) -> int:
        """Number of samples K."""
        return int(self.t.shape[0])


def tcp_to_flange(p_tcp: FloatArray, tcp_offset: FloatArray, rotation: FloatArray) -> FloatArray:
    """Flange poses (n, 4, 4) that put the TCP at each row of ``p_tcp`` with a fixed orientation."""
    p_tcp = np.atleast_2d(p_tcp)
    poses = np.tile(np.eye(4), (p_tcp.shape[0], 1, 1))
    poses[:, :3, :3] = rotation
    poses[:, :3, 3] = p_tcp - rotation @ tcp_offset
    return poses


def _solve_joints(p_tcp: FloatArray, task: TaskConfig) -> FloatArray:
    rotation = np.array(TOOL_DOWN)
    lim = robot.joint_limits()
    poses = tcp_to_flange(p_tcp, np.array(task.tcp_offset), rotation)
    q = np.empty((p_tcp.shape[0], robot.NQ))
    q_prev = np.array(Q_HOME)
    for k, pose in enumerate(poses):
        sol = ik_closest(pose, q_prev, q_min=lim.q_min, q_max=lim.q_max)
        if sol is None:
            raise ValueError(
                f"reference sample {k} at {np.round(p_tcp[k], 4).tolist()} m is out of reach of the UR10e; "
                "move the core (core_center, TetrahedralCore.center) or change the tool offset"
            )
        q[k] = sol
        q_prev = sol
    return q


@functools.lru_cache(maxsize=16)
def build_reference(task: TaskConfig) -> Reference:
    """Build (and cache per process) the reference of ``task``.

    Raises:
        ValueError: If part of the path is unreachable.
    """
    pattern = geometry.winding_pattern(task.layers)
    if task.edges is not None:
        pattern = pattern[: task.edges + 1]
    waypoints = geometry.contact_waypoints(task.core, pattern, task.contact_offset)
    lim = robot.joint_limits()
    speed = task.tcp_speed
    for _ in range(20):
        path = geometry.time_parameterise(waypoints, task.dt, speed, task.tcp_accel)
        q = _solve_joints(path.p, task)
        u = np.vstack([np.diff(q, axis=0) / task.dt, np.zeros((1, robot.NQ))])
        ratio = float(np.max(np.abs(u) / lim.qd_max))
        if ratio <= task.velocity_margin:
            break
        new_speed = speed * 0.95 * task.velocity_margin / ratio
        logger.info("reference needs %.0f %% of a joint-velocity limit: slowing TCP %.3f -> %.3f m/s",
                    100 * ratio, speed, new_speed)
        speed = new_speed
    else:  # pragma: no cover - needs a pathological task
        raise ValueError("could not slow the reference down within the joint-velocity limits")
    for arr in (path.t, path.p, q, u):
        arr.setflags(write=False)
    return Reference(
        t=path.t, p=path.p, q=q, u=u, waypoints=waypoints, waypoint_samples=path.waypoint_samples,
        tcp_speed=speed,
    )
