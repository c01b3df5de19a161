"""The adaptive BO tuners' own compute per repetition at ``--points`` observations, on synthetic data.

Times ``ask`` + ``tell`` of ``bo-tv``, ``bo-et`` and ``bo-safe`` in the tied space and the full diag space (v1's
action by default: 11-D, an error vector of 6), the hyper-parameter refits that fall in the timed rounds
included (:func:`agents.readings.bo_overhead.overhead`), and prints a markdown table. With
``--repetition-s S`` each median is also given as a share of a simulated repetition of S seconds (the
bound: 20 % of a default-task repetition; take S from ``scripts/solver_bench.py --profile`` on the same machine).

Example:
    python scripts/bo_overhead.py --points 100 --repeats 40 --repetition-s 1.77
"""

from __future__ import annotations

import argparse
import importlib.util
import json

from agents.cli import args as _cli


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--points", type=_cli.int_in(1, 100_000), default=100,
                   help="observations the GP holds before the timing (default 100)")
    p.add_argument("--repeats", type=_cli.int_in(1, 100_000), default=40, help="timed ask + tell rounds (default 40)")
    p.add_argument("--v0", action="store_true", help="v0's action (9-D diag, e of 4) instead of v1's")
    p.add_argument("--repetition-s", type=float, default=None, metavar="S",
                   help="seconds of a simulated repetition, to print each median as a share of it")
    p.add_argument("--json", action="store_true", help="print the rows as JSON instead")
    return p


def main(argv: list[str] | None = None) -> int:
    """Time the tuners and print the table; returns the exit status (0)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.repetition_s is not None and not args.repetition_s > 0:
        parser.error(f"argument --repetition-s: a repetition lasts a positive number of seconds, "
                     f"got {args.repetition_s}")
    if importlib.util.find_spec("botorch") is None:
        parser.error("the adaptive BO tuners need BoTorch: pip install -e '.[safebo]' (on the pinned CPU torch)")
    from agents.readings.bo_overhead import overhead_table, overhead_text

    rows = overhead_table(n_points=args.points, repeats=args.repeats, pose=not args.v0)
    print(json.dumps(rows, indent=2) if args.json else overhead_text(rows, args.repetition_s))
    return 0
