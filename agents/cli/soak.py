"""Soak test: environments come and go and long runs go on without leaking.

Two checks, on a tiny task (``layers=1, edges=1`` by default, about 90 control steps a repetition):

* **lifecycle**: ``--cycles`` times ``gym.make`` / ``reset`` (one repetition) / ``close``; before and after, the
  open file descriptors (``/proc/self/fd``), the Python threads (``threading.active_count()``) and the live
  PyBullet clients (``pybullet.isConnected`` over every client id, and over the ids the envs used). Passes when
  none of the three grew and no env's client is still connected.
* **long run**: ``--repetitions`` consecutive repetitions (``step``, with a ``reset`` whenever an episode ends)
  with seeded random actions, after ``--warmup`` repetitions; the resident set size (``VmRSS`` of
  ``/proc/self/status``) is sampled along. Passes when it grew by less than ``--rss-limit-mb``.

Prints a summary, writes every figure to ``--json`` and exits with status 0 when both checks pass, 1 otherwise.
Linux only (it reads ``/proc``).

Examples:
    python scripts/soak.py                                  # 50 cycles, 500 repetitions
    python scripts/soak.py --env TetraWinding-v1            # the same on v1 (random 11-element actions)
    python scripts/soak.py --cycles 5 --repetitions 50 --json runs/soak/quick.json
"""

from __future__ import annotations

import argparse
import sys
from functools import partial
from pathlib import Path

from tqdm import tqdm

from agents.cli import args as _cli
from agents.readings.soak import run_soak


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    _cli.add_env_argument(p)
    p.add_argument("--cycles", type=_cli.int_in(0, 10_000), default=50, help="make/close cycles (default 50; 0 skips)")
    p.add_argument("--repetitions", type=_cli.int_in(0, 1_000_000), default=500,
                   help="consecutive repetitions (default 500; 0 skips)")
    p.add_argument("--warmup", type=_cli.int_in(0, 10_000), default=5, help="repetitions before the RSS baseline")
    p.add_argument("--rss-limit-mb", type=_cli.positive, default=20.0, help="largest RSS growth that passes, MB")
    p.add_argument("--layers", type=_cli.layers, default=1, help="winding layers of the task (default 1)")
    p.add_argument("--edges", type=_cli.edges, default=1, help="edges of the task (default 1)")
    p.add_argument("--seed", type=_cli.seed, default=0, help="seed of the env and the actions (default 0)")
    p.add_argument("--json", type=_cli.output_file((".json",), parent_exists=False), default=None,
                   help="where to write the figures (default runs/soak/soak.json)")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run both checks; returns the exit status (0: both pass)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    _cli.check_env(parser, {"--layers": ("layers", args.layers), "--edges": ("edges", args.edges)}, args.env_id)
    if not sys.platform.startswith("linux"):
        parser.error("soak.py reads /proc: Linux only")
    ok = run_soak({"layers": args.layers, "edges": args.edges}, args.json or Path("runs") / "soak" / "soak.json",
                  cycles=args.cycles, repetitions=args.repetitions, warmup=args.warmup, rss_limit_mb=args.rss_limit_mb,
                  seed=args.seed, echo=partial(print, flush=True), bar=partial(tqdm, dynamic_ncols=True),
                  env_id=args.env_id)
    return 0 if ok else 1
