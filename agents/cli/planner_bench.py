"""Planner readings: the IPOPT planner (the registered tasks') against the Gauss-Newton one, or the shipped references.

Bench (default): plans each case from scratch with both planners, alternating them ``--repeats`` times in one
process, and prints a Markdown table: median wall times and their ratio, the largest deviation of the
Gauss-Newton plan from the IPOPT one (TCP path, joints), both planner costs and both exact post-checks
(:func:`agents.readings.planner_bench.bench`). ``--ship DIR`` instead plans (or loads from the cache) every
configuration the registered envs and the preset scenarios load and copies the entries into DIR
(:func:`agents.readings.planner_bench.ship`; the package's are in ``winding_env/planner/shipped/``).

Examples:
    python scripts/planner_bench.py --cases v0-1 v1-1 --repeats 3
    python scripts/planner_bench.py --ship winding_env/planner/shipped
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from agents.cli import args as _cli


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    from agents.readings.planner_bench import BENCH_CASES

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cases", nargs="+", choices=sorted(BENCH_CASES), default=["v0-1", "v0-4", "v1-1"],
                   help="cases (env and layers of the default product; default v0-1 v0-4 v1-1)")
    p.add_argument("--repeats", type=_cli.int_in(1, 100), default=3, help="plans per planner and case (default 3)")
    p.add_argument("--ship", type=Path, default=None, metavar="DIR",
                   help="write the shipped references into DIR instead of benching")
    p.add_argument("--json", action="store_true", help="print the rows as JSON instead")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run the bench (or ship); returns the exit status (0)."""
    from agents.readings.planner_bench import bench, bench_markdown, ship

    args = build_parser().parse_args(argv)
    if args.ship is not None:
        for entry, wall in ship(args.ship):
            print(f"{entry.label:<40} {entry.key[:12]}  planned in {wall:.1f} s", flush=True)
        return 0
    rows = bench(args.cases, args.repeats, progress=lambda line: print(line, flush=True))
    print(json.dumps([r.to_dict() for r in rows]) if args.json else bench_markdown(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
