"""Repair run logs that two processes wrote at once: ``python -m agents.cli.repair RUN_DIR_OR_LOG ...``.

A damaged log (evaluations twice or out of order, a second header, a torn line) is refused by
``--resume`` with :class:`agents.runs.log.RunLogDamaged`, naming the file and the lines. This command
rewrites it with the first complete copy of each evaluation, in order, and keeps the damaged file
beside it (``<name>.damaged-<UTC time>``); an intact log is left as it is. Then ``--resume`` continues
the run. A directory is repaired whole (every run log under it); a live run's directory is refused.

Example:
    python -m agents.cli.repair runs/benchmark
    python scripts/benchmark.py --resume runs/benchmark
"""

from __future__ import annotations

import argparse
from pathlib import Path

from agents.runs.lock import RunDirBusy
from agents.runs.log import repair_run


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(prog="python -m agents.cli.repair", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("paths", nargs="+", type=Path, metavar="RUN_DIR_OR_LOG",
                   help="a run directory (every run log under it) or one run log")
    return p


def main(argv: list[str] | None = None) -> int:
    """Repair; prints what was done to each log and returns the exit status (0)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        reports = [r for path in args.paths for r in repair_run(path)]
    except (RunDirBusy, ValueError) as exc:
        parser.error(str(exc))
    for r in reports:
        if r.aside is None:
            print(f"{r.path}: intact ({r.kept} records)")
            continue
        what = "; ".join(f"line {n}: {why}" for n, why in r.dropped[:4]) + ("; ..." if len(r.dropped) > 4 else "")
        print(f"{r.path}: repaired, {r.kept} records kept, {len(r.dropped)} lines dropped ({what}); "
              f"the damaged file is kept as {r.aside}")
    if not reports:
        print("no run log found")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
