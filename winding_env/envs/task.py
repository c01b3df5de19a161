"""What the environment needs of one task: its reference and the per-sample winding geometry.

One :class:`TaskData` per product (task) the env may wind: the reference the NMPC tracks (planned
once and cached on disk, or interpolated), the anchor the thread runs to at each sample (for the
thread tension and the alignment KPI), the groove tangent and the vertex taper (alignment KPI) and
the reference nozzle axis (tilt KPI). Built once per process and task (:func:`task_data`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from winding_env.cache_paths import cache_root
from winding_env.planner import PlannerConfig, plan_reference
from winding_env.planner.openloop import task_pattern, tcp_positions
from winding_env.planner.thread import build_schedule
from winding_env.reference import Reference, TaskConfig, build_reference

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class TaskData:
    """A task's reference and winding geometry, per reference sample (K samples).

    Attributes:
        task: The task.
        reference: What the NMPC tracks.
        anchor: (K, 3) core vertex the thread is wrapped around, m.
        tangent: (K, 3) unit groove tangent of the current edge.
        alignment_weight: (K,) 1 away from the vertices, falling to 0 at each vertex (where the
            thread switches anchor and the misalignment angle is meaningless).
        tool_axis: (K, 3) unit nozzle axis of the reference joint positions.
    """

    task: TaskConfig
    reference: Reference
    anchor: FloatArray
    tangent: FloatArray
    alignment_weight: FloatArray
    tool_axis: FloatArray

    @property
    def planned_rms_du(self) -> float:
        """RMS over steps and joints of the planned increments ``u*_k - u*_{k-1}`` (``u*_{-1} = 0``, from rest), rad/s:
        the control rate the reference itself asks for (the same definition as the KPI ``rms_du``)."""
        u = np.asarray(self.reference.u, dtype=float)
        du = np.diff(np.vstack([np.zeros((1, u.shape[1])), u]), axis=0)
        return float(np.sqrt(np.mean(du**2)))


def task_data(task: TaskConfig, reference: str = "planned", planner: PlannerConfig | None = None) -> TaskData:
    """Build (or plan, or load from the disk cache) the data of ``task``.

    Memoised per process and cache root: environments of one configuration in one process share
    it, and a process that switches ``$TETRAWINDING_CACHE`` reads the new cache.

    Args:
        task: The task.
        reference: ``"planned"`` (the open-loop NMPC planner) or ``"interpolated"`` (IK of the path).
        planner: Planner settings (default :class:`PlannerConfig`).

    Raises:
        ValueError: On an unknown ``reference`` or an unreachable task.
    """
    return _task_data(task, reference, planner if planner is not None else PlannerConfig(), cache_root())


@functools.lru_cache(maxsize=32)
def _task_data(task: TaskConfig, reference: str, config: PlannerConfig, root: Path) -> TaskData:
    if reference == "planned":
        ref = plan_reference(task, config)
    elif reference == "interpolated":
        ref = build_reference(task)
    else:
        raise ValueError(f"reference must be 'planned' or 'interpolated', got {reference!r}")
    schedule = build_schedule(ref.n_samples, ref.waypoints, ref.waypoint_samples, task.core.vertices,
                              task_pattern(task), config.n_taper)
    _, axis, _ = tcp_positions(ref.q, np.array(task.tcp_offset))
    arrays = (schedule.anchor, schedule.tangent, 1.0 - schedule.taper, np.asarray(axis, dtype=float))
    for a in arrays:
        a.setflags(write=False)
    return TaskData(task=task, reference=ref, anchor=arrays[0], tangent=arrays[1], alignment_weight=arrays[2],
                    tool_axis=arrays[3])
