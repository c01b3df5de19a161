"""Compare the tuners as in the paper's results section: Tables 1-3, Figures 1-3 and a convergence plot.

Runs the iterative law twice, with the paper's stop rule (``ILC``: hold the first weights that
meet the targets) and refining (``ILC refined``: keep applying the law for all of its 10
repetitions, ``stop_on_targets=False``), sensitivity runs counted on top, and Bayesian
optimisation (100 evaluations by default) on the default task, plus a trained RL policy if
``--rl-model`` is given, and writes to ``--out``:

* ``table1_performance.md/.csv``: convergence, RMSE, max and mean error, control effort, RMS
  control (``rms_du``, the quantity of the paper's 0.025 rad/s target), NMPC computation time
  (mean per control step) and the change ``100 (ILC - BO) / BO`` in % for each ILC run;
* ``table2_q.md/.csv`` and ``table3_r.md/.csv``: diag Q and diag R of BO's fixed weights and of
  every repetition of the refined ILC run with the law's weights (the stop-rule run is its prefix
  up to the repetition marked "met"), with control effort;
* ``fig1_ee_tracking.png`` (TCP x/y/z of each controller against the reference),
  ``fig2_joint_positions.png``, ``fig3_joint_velocities.png``;
* ``convergence.png``: the cost ``-reward`` of every evaluation of every tuner (all purposes,
  sensitivity runs included) and the best-so-far;
* ``compare.json`` (every evaluation of every tuner) and ``evaluations.csv``.

Every evaluation of every tuner is appended to ``logs/<tuner>.jsonl`` (flushed) as it completes,
and the trajectories the figures need to ``trajectories/``: ``--resume <out>`` continues a killed
run, replaying what is logged instead of simulating it again.

The paper's tables are TetraWinding-v0's (the default); ``--env TetraWinding-v1`` runs the same
comparison on v1 (its targets add the nozzle's tilt and the core clearance). A run directory written
with another ``--env`` is not resumed.

Examples:
    python scripts/compare.py                                   # the paper's setting (slow)
    python scripts/compare.py --layers 1 --edges 2 --bo-budget 15 --out runs/compare_small
    python scripts/compare.py --env TetraWinding-v1 --out runs/compare_v1
"""

from __future__ import annotations

import argparse
from functools import partial
from pathlib import Path

from tqdm import tqdm

from agents.cli import args as _cli
from agents.readings.paper import ComparisonConfig, prepare_comparison, run_comparison
from agents.runs.lock import hold_run_dir
from winding_env.parallel.cli import add_executor_arguments, check_executor_arguments, executor_from_arguments


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    _cli.add_env_argument(p)
    p.add_argument("--layers", type=_cli.layers, default=4, help="winding layers (default 4, the paper's task)")
    p.add_argument("--edges", type=_cli.edges, default=None, help="keep only the first n edges (quick runs)")
    p.add_argument("--seed", type=_cli.seed, default=0, help="seed (default 0)")
    p.add_argument("--out", type=_cli.output_dir, default=Path("runs") / "compare",
                   help="output directory (default runs/compare)")
    p.add_argument("--bo-budget", type=_cli.int_in(1, 100_000), default=100, help="BO evaluations (default 100)")
    p.add_argument("--bo-param", choices=["diag", "tied"], default="diag", help="BO search space (default diag)")
    p.add_argument("--ilc-reps", type=_cli.int_in(1, 1000), default=10, help="ILC l_max (default 10)")
    p.add_argument("--rl-model", type=_cli.existing_file(), default=None,
                   help="a saved SB3 model (scripts/tune.py --agent rl)")
    p.add_argument("--resume", type=_cli.run_dir, default=None, metavar="DIR",
                   help="continue the killed run whose files are in DIR (same flags as that run)")
    p.add_argument("--force", action="store_true",
                   help="start over in a directory holding an earlier run's logs (the old logs are kept beside them)")
    p.add_argument("--bo-seeds", type=_cli.seed_items(), nargs="*", default=[],
                   help="more BO runs with these seeds, e.g. 1-4 or 1,3 (independent runs, reported beside Table 1)")
    p.add_argument("--rl-algo", choices=["sac", "td3", "ppo"], default="sac", help="algorithm of --rl-model")
    p.add_argument("--rl-param", choices=["diag", "tied"], default="tied", help="action space of --rl-model")
    add_executor_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run the comparison; returns the exit status (0)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    check_executor_arguments(parser, args)
    _cli.check_env(parser, {"--layers": ("layers", args.layers), "--edges": ("edges", args.edges)}, args.env_id)
    if args.resume is not None and args.out != args.resume and args.out != parser.get_default("out"):
        parser.error("--resume DIR continues the run in DIR: do not give another --out")
    out: Path = args.resume or args.out
    config = ComparisonConfig(
        layers=args.layers, edges=args.edges, seed=args.seed, bo_budget=args.bo_budget, bo_param=args.bo_param,
        ilc_reps=args.ilc_reps, bo_seeds=tuple(_cli.flatten(args.bo_seeds)), rl_model=args.rl_model,
        rl_algo=args.rl_algo, rl_param=args.rl_param, env_id=args.env_id)
    with hold_run_dir(out, "compare", on_busy=parser.error):  # one writer per run directory, for its whole life
        try:
            tasks = prepare_comparison(config, out, resume=args.resume is not None, force=args.force)
        except ValueError as exc:
            parser.error(str(exc))
        with executor_from_arguments(args, parser) as executor:
            run_comparison(config, tasks, executor, out, echo=partial(print, flush=True),
                           bar=partial(tqdm, dynamic_ncols=True))
    return 0
