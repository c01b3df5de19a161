#!/usr/bin/env python
"""Plot the open-loop planner's reference against the geometric path, and print its report.

Writes two PNGs to ``--out``:

* ``path_3d.png``: the core (solid tetrahedron), the geometric TCP path, the planned TCP path
  ``p*`` and the waypoints, in 3D, with a second panel zoomed on the core;
* ``joints.png``: the planned joint positions and velocities against their limits.

The planned reference comes from the disk cache when available (``--no-cache`` to re-plan).

Examples:
    python scripts/plot_path.py --layers 1 --edges 3 --out runs/plot_path
    python scripts/plot_path.py                       # the default 4-layer task
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from agents.cli import args as _cli  # noqa: E402
from winding_env import robot  # noqa: E402
from winding_env.planner import PlannerConfig, plan_with_report  # noqa: E402
from winding_env.reference import Reference, TaskConfig, build_reference  # noqa: E402


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--layers", type=_cli.layers, default=4, help="winding layers (default 4, the paper's task)")
    p.add_argument("--edges", type=_cli.edges, default=None, help="keep only the first n edges (quick runs)")
    p.add_argument("--out", type=_cli.output_dir, default=Path("runs") / "plot_path", help="output directory")
    p.add_argument("--cache-dir", type=_cli.output_dir, default=None,
                   help="planner cache (default $TETRAWINDING_CACHE/planner)")
    p.add_argument("--no-cache", action="store_true", help="plan from scratch, do not touch the cache")
    return p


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


def main(argv: list[str] | None = None) -> int:
    """Plan (or load), plot and print the report; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    _cli.check_env(parser, {"--layers": ("layers", args.layers), "--edges": ("edges", args.edges)})
    task = TaskConfig(layers=args.layers, edges=args.edges)
    start = time.perf_counter()
    ref, report = plan_with_report(task, PlannerConfig(), cache_dir=args.cache_dir, use_cache=not args.no_cache)
    elapsed = time.perf_counter() - start
    geo = build_reference(task)
    args.out.mkdir(parents=True, exist_ok=True)
    files = [plot_path(task, geo, ref, args.out), plot_joints(ref, args.out)]
    print(f"planned reference: {report.n_samples} samples ({'cache' if report.from_cache else 'planned'}, "
          f"{elapsed:.2f} s now, {report.wall_time:.1f} s to plan)")
    print(f"  deviation from the geometric path: max {1e3 * report.max_deviation:.3f} mm, "
          f"RMS {1e3 * report.rms_deviation:.3f} mm (time-synchronous); "
          f"max distance to the polyline {1e3 * report.max_path_distance:.3f} mm")
    print(f"  max vertex deviation {1e3 * report.max_vertex_deviation:.4f} mm")
    print(f"  min clearance from the core {1e3 * report.min_clearance:.2f} mm (nozzle "
          f"{1e3 * report.min_nozzle_clearance:.2f} mm), min self-collision clearance "
          f"{1e3 * report.min_self_distance:.1f} mm")
    print(f"  max |u|/qd_max {report.max_velocity_ratio:.3f}, max nozzle tilt {report.max_tilt_deg:.2f} deg")
    print(f"  thread alignment {report.alignment:.5f} (geometric path {report.geometric_alignment:.5f}), "
          f"RMS misalignment {report.alignment_rms_deg:.2f} deg")
    print(f"  failed solves {report.failed_solves} / {report.n_solves}; feasible: {report.feasible}"
          + ("" if report.feasible else f" ({'; '.join(report.violations)})"))
    for f in files:
        print(f"wrote {f}")
    return 0 if report.feasible else 1


if __name__ == "__main__":
    raise SystemExit(main())
