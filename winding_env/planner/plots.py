"""Plots of the open-loop planner's reference against the geometric path, and its report as text.

:func:`plot_planned_reference` plans (or loads from the cache) the reference of a task and writes two PNGs:

* ``path_3d.png``: the core (solid tetrahedron), the geometric TCP path, the planned TCP path
  ``p*`` and the waypoints, in 3D, with a second panel zoomed on the core;
* ``joints.png``: the planned joint positions and velocities against their limits.

matplotlib is imported when a plot is drawn.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from winding_env import robot
from winding_env.planner import PlannerConfig, PlannerReport, plan_with_report
from winding_env.reference import Reference, TaskConfig, build_reference


@dataclass(frozen=True)
class PlannedPlots:
    """What :func:`plot_planned_reference` made.

    Attributes:
        report: The planner's report of the reference.
        elapsed_s: Wall time of planning it now (or of loading it from the cache), s.
        files: The PNGs written.
    """

    report: PlannerReport
    elapsed_s: float
    files: tuple[Path, ...]


def _draw_core(ax: object, vertices: np.ndarray) -> None:
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    faces = [vertices[[i for i in range(4) if i != f]] for f in range(4)]
    ax.add_collection3d(Poly3DCollection(faces, facecolor="tan", edgecolor="saddlebrown", alpha=0.35))  # type: ignore[attr-defined]


def plot_path(task: TaskConfig, geo: Reference, ref: Reference, out: Path) -> Path:
    """3D view of core, geometric and planned paths, waypoints; full view and zoom on the core."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    verts = task.core.vertices
    fig = plt.figure(figsize=(13, 6))
    for i, (title, zoom) in enumerate((("TCP path and arm at the start", False), ("zoom on the core", True))):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        _draw_core(ax, verts)
        ax.plot(*geo.p.T, color="0.4", lw=1.0, ls="--", label="geometric path $p^{pp}$")
        ax.plot(*ref.p.T, color="tab:blue", lw=1.2, label="planned $p^*$")
        ax.scatter(*ref.waypoints.T, color="tab:red", s=18, label="waypoints", depthshade=False)
        ax.scatter(*verts.T, color="saddlebrown", s=12, marker="^", label="core vertices", depthshade=False)
        if zoom:
            c, h = verts.mean(axis=0), 0.75 * task.core.edge_length
            ax.set_xlim(c[0] - h, c[0] + h)
            ax.set_ylim(c[1] - h, c[1] + h)
            ax.set_zlim(c[2] - h, c[2] + h)
        else:
            skel = robot.link_positions(ref.q[0])
            ax.plot(*skel.T, color="k", lw=2.5, marker="o", ms=3, label="arm skeleton (start)")
            ax.set_box_aspect((1, 1, 1))
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m]")
        ax.set_title(title)
        if i == 0:
            ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    path = out / "path_3d.png"
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def plot_joints(ref: Reference, out: Path) -> Path:
    """Planned joint positions and velocities with their limits."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lim = robot.joint_limits()
    fig, axes = plt.subplots(6, 2, figsize=(12, 11), sharex=True)
    for j in range(robot.NQ):
        ax_q, ax_u = axes[j]
        ax_q.plot(ref.t, ref.q[:, j], color="tab:blue")
        margin = 0.1 * max(float(np.ptp(ref.q[:, j])), 0.05)
        ax_q.set_ylim(ref.q[:, j].min() - margin, ref.q[:, j].max() + margin)
        for bound in (lim.q_min[j], lim.q_max[j]):
            if ref.q[:, j].min() - margin <= bound <= ref.q[:, j].max() + margin:
                ax_q.axhline(bound, color="tab:red", ls="--", lw=1)
        ax_q.set_ylabel(f"q{j + 1} [rad]")
        ax_q.text(0.01, 0.05, f"limits [{lim.q_min[j]:.2f}, {lim.q_max[j]:.2f}]", transform=ax_q.transAxes, fontsize=7)
        ax_u.plot(ref.t, ref.u[:, j], color="tab:green")
        for bound in (-lim.qd_max[j], lim.qd_max[j]):
            ax_u.axhline(bound, color="tab:red", ls="--", lw=1)
        ax_u.set_ylabel(f"u{j + 1} [rad/s]")
    axes[0, 0].set_title("joint positions q* (limits dashed when in range)")
    axes[0, 1].set_title("joint velocities u* (limits dashed)")
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    fig.tight_layout()
    path = out / "joints.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_planned_reference(task: TaskConfig, out: Path, *, config: PlannerConfig | None = None,
                           cache_dir: Path | None = None, use_cache: bool = True) -> PlannedPlots:
    """Plan (or load) the reference of ``task``, draw :func:`plot_path` and :func:`plot_joints` into ``out``."""
    start = time.perf_counter()
    ref, report = plan_with_report(task, config or PlannerConfig(), cache_dir=cache_dir, use_cache=use_cache)
    elapsed = time.perf_counter() - start
    geo = build_reference(task)
    out.mkdir(parents=True, exist_ok=True)
    return PlannedPlots(report=report, elapsed_s=elapsed, files=(plot_path(task, geo, ref, out), plot_joints(ref, out)))


def report_text(plots: PlannedPlots) -> str:
    """The planner's report in lines (deviations, clearances, velocities, alignment, solves) and the files."""
    report = plots.report
    lines = [
        f"planned reference: {report.n_samples} samples ({'cache' if report.from_cache else 'planned'}, "
        f"{plots.elapsed_s:.2f} s now, {report.wall_time:.1f} s to plan)",
        f"  deviation from the geometric path: max {1e3 * report.max_deviation:.3f} mm, "
        f"RMS {1e3 * report.rms_deviation:.3f} mm (time-synchronous); "
        f"max distance to the polyline {1e3 * report.max_path_distance:.3f} mm",
        f"  max vertex deviation {1e3 * report.max_vertex_deviation:.4f} mm",
        f"  min clearance from the core {1e3 * report.min_clearance:.2f} mm (nozzle "
        f"{1e3 * report.min_nozzle_clearance:.2f} mm), min self-collision clearance "
        f"{1e3 * report.min_self_distance:.1f} mm",
        f"  max |u|/qd_max {report.max_velocity_ratio:.3f}, max nozzle tilt {report.max_tilt_deg:.2f} deg",
        f"  thread alignment {report.alignment:.5f} (geometric path {report.geometric_alignment:.5f}), "
        f"RMS misalignment {report.alignment_rms_deg:.2f} deg",
        f"  failed solves {report.failed_solves} / {report.n_solves}; feasible: {report.feasible}"
        + ("" if report.feasible else f" ({'; '.join(report.violations)})"),
    ]
    return "\n".join(lines + [f"wrote {f}" for f in plots.files])
