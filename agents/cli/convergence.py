"""The convergence map: repetitions to the spec from many start weights, per tuner, drawn as a heat map.

Examples:
    python scripts/convergence.py                                   # the 16-start grid, ilc and ilc-robust, v0
    python scripts/convergence.py --env TetraWinding-v1 --out runs/convergence_v1
    python scripts/convergence.py --sobol 32 --sobol-seed 3 --seeds 0 1 --tuners ilc-robust
    python scripts/convergence.py --layers 1 --edges 2 --log-q 0 3 --log-r -3 0 --budget 6 --out runs/conv_small
    python scripts/convergence.py --env TetraWinding-v1 --axis 0.1 1 --posture 1   # the pose gridded too
    python scripts/convergence.py --agent mypkg.tuners:MyTuner --tuners ilc-robust

Starts: ``--log-q`` x ``--log-r`` (log10 of the tied diagonals ``Q = 10^a I3``, ``R = 10^b I6``; default
``0 1.5 3 4.5`` x ``-4.5 -3 -1.5 0``), or ``--sobol N`` points of a scrambled Sobol set over ``--q-range`` x
``--r-range`` (default the action's bounds), seeded by ``--sobol-seed``. On ``TetraWinding-v1`` the pose
weights stay at the env's initial ones unless ``--axis`` and ``--posture`` grid them (every combination, a
panel each). Each start is the tuner's first repetition, and every repetition after it counts, probes
included (``--budget`` of them at most; 14 by default). Every (tuner, start, seed) is an independent job on
the executor (``--executor``, ``--workers``); each logs its repetitions, so ``--resume OUT`` continues a killed
run, and a run holds its directory.

Results in OUT (default ``runs/convergence``): ``convergence.json`` and ``convergence.csv`` (a row per job:
repetitions to the spec, met, the start's, the best and the held weights' worst error, the contraction, why
it stopped, probes, offline repetitions), ``summary.md`` (the table printed), ``map_<tuner>.png``.
"""

from __future__ import annotations

import argparse
import itertools
import logging
import sys
from collections.abc import Callable
from pathlib import Path

from tqdm import tqdm

from agents.benchmark.protocol import BUILTIN, TUNERS, load_plugin
from agents.cli import args as _cli
from agents.readings.convergence import (
    DEFAULT_LOG_Q,
    DEFAULT_LOG_R,
    Q_RANGE,
    R_RANGE,
    grid_starts,
    plan_convergence,
    robust_sweep_preparer,
    run_convergence,
    sobol_starts,
)
from agents.runs.lock import hold_run_dir
from agents.runs.log import RunLogDamaged, RunLogMismatch
from winding_env import DEFAULT_ENV_ID
from winding_env.envs.weights import AXIS_BOUNDS, POSTURE_BOUNDS
from winding_env.parallel.cli import add_executor_arguments, check_executor_arguments, executor_from_arguments

#: Tuners mapped when --tuners is not given: the paper's law beside the robust one.
DEFAULT_TUNERS: tuple[str, ...] = ("ilc", "ilc-robust")


def _span(box: tuple[float, float]) -> Callable[[str], tuple[float, float]]:
    """``"LO,HI"``: a range of log10 weights inside ``box``, LO < HI."""

    def parse(text: str) -> tuple[float, float]:
        try:
            lo, hi = (float(v) for v in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"a range is 'LO,HI', e.g. 0,6; got {text!r}") from None
        if not (box[0] <= lo < hi <= box[1]):
            raise argparse.ArgumentTypeError(f"a range needs {box[0]:g} <= LO < HI <= {box[1]:g}, got {text!r}")
        return lo, hi

    parse.__name__ = "range"
    return parse


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    _cli.add_env_argument(p)
    p.add_argument("--layers", type=_cli.layers, default=4, help="winding layers (4: the default task; 1: short)")
    p.add_argument("--edges", type=_cli.edges, default=None, help="keep only the first n edges (quick runs)")
    p.add_argument("--tuners", nargs="+", type=_cli.name_items(BUILTIN, "tuner"), default=[list(DEFAULT_TUNERS)],
                   metavar="NAME", help=f"built-in tuners of the benchmark (default {' '.join(DEFAULT_TUNERS)})")
    p.add_argument("--agent", action="append", default=[], metavar="PACKAGE.MODULE:CLASS",
                   help="a third-party tuner (a subclass of agents.base.Tuner built with no arguments); repeatable")
    starts = p.add_argument_group("start weights")
    starts.add_argument("--log-q", type=_cli.float_in(*Q_RANGE), nargs="+", default=list(DEFAULT_LOG_Q),
                        metavar="A", help="grid: log10 of the start's diag Q (default 0 1.5 3 4.5)")
    starts.add_argument("--log-r", type=_cli.float_in(*R_RANGE), nargs="+", default=list(DEFAULT_LOG_R),
                        metavar="B", help="grid: log10 of the start's diag R (default -4.5 -3 -1.5 0)")
    starts.add_argument("--sobol", type=_cli.int_in(1, 4096), default=None, metavar="N",
                        help="N starts of a scrambled Sobol set instead of the grid")
    starts.add_argument("--sobol-seed", type=_cli.seed, default=0, help="seed of the Sobol set (default 0)")
    starts.add_argument("--q-range", type=_span(Q_RANGE), default=Q_RANGE, metavar="LO,HI",
                        help="Sobol: the range of log10 Q (default 0,6)")
    starts.add_argument("--r-range", type=_span(R_RANGE), default=R_RANGE, metavar="LO,HI",
                        help="Sobol: the range of log10 R (default -6,0)")
    starts.add_argument("--axis", type=_cli.float_in(*AXIS_BOUNDS), nargs="+", default=None, metavar="W",
                        help=f"v1: grid the start's w_axis too, in {list(AXIS_BOUNDS)} (with --posture)")
    starts.add_argument("--posture", type=_cli.float_in(*POSTURE_BOUNDS), nargs="+", default=None, metavar="W",
                        help=f"v1: grid the start's w_posture too, in {list(POSTURE_BOUNDS)} (with --axis)")
    p.add_argument("--seeds", nargs="+", type=_cli.seed_items(), default=[[0]], help="seeds (default 0)")
    p.add_argument("--budget", type=_cli.int_in(1, 1000), default=14, help="most repetitions per start (default 14)")
    p.add_argument("--out", type=_cli.output_dir, default=Path("runs/convergence"))
    p.add_argument("--resume", action="store_true", help="continue the run in --out (the same flags)")
    p.add_argument("--force", action="store_true", help="start over where --out holds a run (it is kept beside)")
    p.add_argument("--verbose", "-v", action="store_true", help="log the tuners' INFO messages")
    add_executor_arguments(p, default="serial", workers=1)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run the map; returns the exit status (0)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    if args.executor == "serial" and args.workers > 1:  # --workers N alone: a local process pool
        args.executor = "process"
    check_executor_arguments(parser, args)
    _cli.check_env(parser, {"--layers": ("layers", args.layers), "--edges": ("edges", args.edges)}, args.env_id)
    if (args.axis is None) != (args.posture is None):
        parser.error("--axis and --posture grid the pose together: give both")
    poses = None if args.axis is None else list(itertools.product(args.axis, args.posture))
    if poses is not None and args.env_id == DEFAULT_ENV_ID:
        parser.error(f"argument --axis/--posture: the pose weights are a start of TetraWinding-v1 only, not of "
                     f"{args.env_id}")
    tuners = _cli.flatten(args.tuners)
    offline = [t for t in tuners
               if (TUNERS[t].offline is not None and TUNERS[t].from_start is None) or TUNERS[t].computed]
    if offline:
        parser.error(f"argument --tuners: {', '.join(offline)} start(s) from the benchmark's offline work, not from "
                     "a start of the map: choose tuners that start from the env's weights")
    for spec in args.agent:
        try:
            load_plugin(spec)
        except ValueError as exc:
            parser.error(f"argument --agent: {exc}")
    try:
        if args.sobol is not None:
            starts = sobol_starts(args.sobol, args.sobol_seed, args.q_range, args.r_range, poses)
        else:
            starts = grid_starts(list(dict.fromkeys(args.log_q)), list(dict.fromkeys(args.log_r)), poses)
        plan = plan_convergence(tuners=[*tuners, *args.agent], starts=starts,
                                seeds=_cli.flatten(args.seeds), env_id=args.env_id, layers=args.layers,
                                edges=args.edges, budget=args.budget,
                                sampling="grid" if args.sobol is None else "sobol")
    except ValueError as exc:
        parser.error(str(exc))
    command = "python scripts/convergence.py " + " ".join(sys.argv[1:] if argv is None else argv)
    with hold_run_dir(args.out, "convergence", on_busy=parser.error), \
            executor_from_arguments(args, parser) as executor:  # one writer per run directory
        try:
            run_convergence(plan, executor, args.out, command, resume=args.resume, force=args.force, echo=print,
                            bar=tqdm, prepare=robust_sweep_preparer(plan))
        except (RunLogMismatch, RunLogDamaged) as exc:
            parser.exit(2, f"{parser.prog}: error: {exc}\n")
        except ValueError as exc:
            parser.error(str(exc))
    return 0
