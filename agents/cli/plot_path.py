"""Plot the open-loop planner's reference against the geometric path, and print its report.

Writes two PNGs to ``--out``:

* ``path_3d.png``: the core (solid tetrahedron), the geometric TCP path, the planned TCP path
  ``p*`` and the waypoints, in 3D, with a second panel zoomed on the core;
* ``joints.png``: the planned joint positions and velocities against their limits.

The planned reference comes from the disk cache when available (``--no-cache`` to re-plan).
The exit status is 1 when the planned reference is not feasible.

With ``--env TetraWinding-v1`` the reference is v1's: planned with the nozzle-body constraint
(the default task: 3 to 14 min once, by the load, then cached).

Examples:
    python scripts/plot_path.py --layers 1 --edges 3 --out runs/plot_path
    python scripts/plot_path.py                       # the default 4-layer task
    python scripts/plot_path.py --env TetraWinding-v1 --layers 1 --edges 3 --out runs/plot_path_v1
"""

from __future__ import annotations

import argparse
from pathlib import Path

from agents.cli import args as _cli


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    _cli.add_env_argument(p)
    p.add_argument("--layers", type=_cli.layers, default=4, help="winding layers (default 4, the paper's task)")
    p.add_argument("--edges", type=_cli.edges, default=None, help="keep only the first n edges (quick runs)")
    p.add_argument("--out", type=_cli.output_dir, default=Path("runs") / "plot_path", help="output directory")
    p.add_argument("--cache-dir", type=_cli.output_dir, default=None,
                   help="planner cache (default $TETRAWINDING_CACHE/planner)")
    p.add_argument("--no-cache", action="store_true", help="plan from scratch, do not touch the cache")
    return p


def main(argv: list[str] | None = None) -> int:
    """Plan (or load), plot and print the report; returns the exit status."""
    from winding_env import version_kwargs
    from winding_env.envs.config import config_from_kwargs
    from winding_env.planner.plots import plot_planned_reference, report_text

    parser = build_parser()
    args = parser.parse_args(argv)
    _cli.check_env(parser, {"--layers": ("layers", args.layers), "--edges": ("edges", args.edges)}, args.env_id)
    # the task and the planner gym.make(env_id, layers=..., edges=...) plans with
    config = config_from_kwargs(**version_kwargs(args.env_id), layers=args.layers, edges=args.edges)
    plots = plot_planned_reference(config.task, args.out, config=config.planner, cache_dir=args.cache_dir,
                                   use_cache=not args.no_cache)
    print(report_text(plots))
    return 0 if plots.report.feasible else 1


if __name__ == "__main__":
    raise SystemExit(main())
