"""Benchmark tuners under changing conditions: tuners x scenarios x held-out seeds, equal repetition budgets.

Every episode is one env episode of TetraWinding-v0 (``--env TetraWinding-v1``: v1, whose targets
add the nozzle's tilt and the core clearance) under a scenario (``--episode-length`` steps
after its reset, 20 by default: 21 repetitions, the budget), reset with a held-out seed
(``--seeds``, default 0-4; ``--training-seeds`` instead: seeds from 1000 on, to develop or set a tuner without
touching a held-out seed). Every repetition counts, whatever the tuner ran it for (a
sensitivity probe winds a part too). Offline work (the nominal-best sweep, offline BO, the
fixed-robust grid, RL training) runs first, on the nominal plant or on training seeds from 1000 on,
never on the held-out seeds, and its repetitions are reported beside the tuners that use it. The
``oracle`` row is a bound, not a tuner: every repetition of every episode at each x of ``--grid``,
the best kept (its repetitions are hypothetical and reported apart; docs/benchmark.md).

Writes to ``--out`` (default ``runs/benchmark``): ``benchmark.json`` (every episode, every
evaluation, the aggregates), ``episodes.csv``, ``repetitions.csv``, ``table.md`` (printed
too; it ends with the yield matrix, tuner x scenario) and ``benchmark_<scenario>.png`` (KPIs per
repetition for each tuner, the changing conditions on a second axis, the targets as lines; ``--no-figures``: none,
``agents.benchmark.report.figures_from`` draws them from ``benchmark.json`` later).
Every evaluation is appended to a JSON-lines log as it completes (``offline/``, ``episodes/``):
``--resume DIR`` continues a killed run without rerunning what finished (a run of another ``--env`` is
refused). ``benchmark.json`` and ``run.json`` record the env id.

Your own scenarios: ``--scenario-file FILE.json ...`` (repeatable) runs scenarios defined in JSON (the format
of ``winding_env.scenarios.Scenario.from_dict``, docs/conditions.md) beside the presets of ``--scenarios``;
``--scenarios`` with no name runs the files' alone. Every file is read and validated before anything
runs; its ``"name"`` names the scenario in the tables, the CSV files and ``benchmark_<name>.png`` (a
preset's name is refused), ``run.json`` and ``benchmark.json`` record its definition, and ``--resume``
refuses a run whose file has changed since. Its episodes are ``--episode-length`` long, whatever the
file's ``episode_length``.

Examples:
    python scripts/benchmark.py                                           # every tuner and preset, 5 seeds
    python scripts/benchmark.py --tuners ilc ilc-monitor fixed-nominal-best --scenarios wear spool
    python scripts/benchmark.py --agent mypkg.tuners:MyTuner --scenarios shift --seeds 0 1 2
    python scripts/benchmark.py --model runs/tune_rl/model.zip            # also a saved SB3 policy (rl-model)
    python scripts/benchmark.py --env TetraWinding-v1 --layers 1 --tuners fixed-nominal-best rl --rl-budget 2000
    python scripts/benchmark.py --env TetraWinding-v1 --layers 1 --tuners fixed-nominal-best rl \
        --model runs/benchmark/offline/rl/model.zip                       # the rl row with that policy, untrained
    python scripts/benchmark.py --layers 1 --edges 3 --seeds 0 --episode-length 4 --out runs/bench_small
    python scripts/benchmark.py --env TetraWinding-v1 --out runs/benchmark_v1   # the yield matrix on v1
    python scripts/benchmark.py --scenarios --scenario-file my_cell.json --tuners ilc-monitor fixed-nominal-best
    python scripts/benchmark.py --env TetraWinding-v1 --layers 1 --scenarios wear --training-seeds 1000-1009 \
        --tuners fixed-nominal-best ilc-robust --workers 1 --out runs/dev_wear   # a tuner's development run
"""

from __future__ import annotations

import argparse
import importlib.util
from functools import partial
from pathlib import Path
from typing import Any

from tqdm import tqdm

from agents.benchmark.protocol import BUILTIN, DEFAULT_SEEDS, NEEDS_BOTORCH, OFFLINE_SEED, load_plugin
from agents.benchmark.runner import RunDirError, benchmark_config, run_benchmark
from agents.cli import args as _cli
from agents.runs.lock import hold_run_dir
from agents.runs.log import RunLogDamaged, RunLogMismatch
from winding_env.parallel.cli import add_executor_arguments, check_executor_arguments, executor_from_arguments
from winding_env.scenarios import PRESET_TABLES, PRESETS

#: Tuners run when --tuners is not given.
DEFAULT_TUNERS = BUILTIN


def _positive(name: str, lo: int = 1, hi: int = 100_000) -> Any:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}") from exc
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{name} must be an integer in [{lo}, {hi}], got {value}")
        return value

    return parse


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    _cli.add_env_argument(p)
    p.add_argument("--tuners", nargs="+", type=_cli.name_items(what="tuner"), default=None, metavar="NAME",
                   help=f"built-in tuners (default all: {' '.join(BUILTIN)})")
    p.add_argument("--agent", action="append", default=[], metavar="PACKAGE.MODULE:CLASS",
                   help="a third-party tuner (a subclass of agents.base.Tuner built with no arguments); repeatable")
    p.add_argument("--model", type=Path, default=None,
                   help="a saved SB3 policy: with rl in --tuners, the rl row applies it instead of training one (it "
                        "must be one the benchmark trained for this --env, --layers, --edges: offline/rl/model.zip "
                        "of a run); else it is one more row, rl-model (any policy of scripts/tune.py --agent rl "
                        "trained for this env and task)")
    p.add_argument("--scenarios", nargs="*", type=_cli.name_items(PRESETS, "scenario preset"), default=[list(PRESETS)],
                   metavar="NAME",
                   help=f"scenario presets (default all: {' '.join(PRESETS)}); '--scenarios' with no name: none, "
                        "to run the --scenario-file ones only")
    _cli.add_scenario_file_argument(p, help="your own scenarios, JSON files in the format of Scenario.from_dict, "
                                            "run beside the presets and named by their \"name\"; repeatable")
    seeds = p.add_mutually_exclusive_group()
    seeds.add_argument("--seeds", nargs="+", type=_cli.seed_items(0, OFFLINE_SEED - 1), default=None,
                       help=f"held-out seeds of the episodes, e.g. 0-4 7 or 0,2,5 (default "
                            f"{' '.join(map(str, DEFAULT_SEEDS))}; below {OFFLINE_SEED}, where the offline seeds "
                            "start)")
    seeds.add_argument("--training-seeds", nargs="+", type=_cli.seed_items(OFFLINE_SEED), default=None,
                       metavar="SEEDS",
                       help=f"run the episodes on training seeds instead (each {OFFLINE_SEED} or more), to develop or "
                            "set a tuner (e.g. what the RL policy learned): its table is no held-out result, and "
                            "run.json says so; a seed the run's offline work draws its plants from is refused")
    p.add_argument("--episode-length", type=_positive("--episode-length", 1, 1000), default=20,
                   help="steps after each episode's reset (default 20: a budget of 21 repetitions)")
    p.add_argument("--layers", type=_positive("--layers", 1, 20), default=None,
                   help="winding layers (default: the products')")
    p.add_argument("--edges", type=_positive("--edges", 1, 160), default=None,
                   help="keep only the first n edges (quick runs)")
    p.add_argument("--bo-offline-budget", type=_positive("--bo-offline-budget", 2, 10_000), default=100,
                   help="evaluations of offline BO on the nominal plant (default 100, the paper's)")
    p.add_argument("--rl-budget", type=_positive("--rl-budget", 2, 1_000_000), default=400,
                   help="training repetitions of the RL policy, domain-randomised (default 400)")
    p.add_argument("--rl-scenario", choices=list(PRESETS), default="random", metavar="NAME",
                   help="the preset the RL policy trains on (default random: domain randomisation); one of "
                        f"{' '.join(PRESETS)}")
    p.add_argument("--grid", type=float, nargs="+", default=None, metavar="X",
                   help="x = log10(Q/R) of the tied weights the oracle chooses from and fixed-robust sweeps (default "
                        "the nominal-best sweep's, 1.5 to 4.5 by 0.25)")
    p.add_argument("--presets", choices=list(PRESET_TABLES), default=None,
                   help="the preset table the scenario names are read from (default: the env's own; TetraWinding-v1 "
                        "reads 'v1', the others 'v0')")
    p.add_argument("--oracle-levels", type=float, nargs="+", default=[0.0], metavar="M",
                   help="levels log10 sqrt(Q R) of the tied weights the oracle crosses --grid with (default 0 alone; "
                        "on TetraWinding-v1 the tied tuners also move this scale against the pose weights)")
    p.add_argument("--robust-seeds", type=_positive("--robust-seeds", 1, 1000), default=3,
                   help=f"training seeds of fixed-robust's sample of the drift, from {OFFLINE_SEED} on (default 3)")
    p.add_argument("--out", type=Path, default=Path("runs") / "benchmark",
                   help="run directory (default runs/benchmark)")
    p.add_argument("--resume", type=Path, default=None, metavar="DIR", help="continue the killed run in DIR")
    p.add_argument("--force", action="store_true",
                   help="start over in a directory that holds a run (it is moved aside)")
    p.add_argument("--no-figures", action="store_true",
                   help="write the tables and files but draw no figure (agents.benchmark.report.figures_from draws "
                        "them from benchmark.json later)")
    add_executor_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; returns the exit status (0)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    check_executor_arguments(parser, args)
    tuners = _cli.flatten(args.tuners) if args.tuners is not None else list(DEFAULT_TUNERS)
    unknown = [t for t in tuners if t not in BUILTIN]
    if unknown:
        parser.error(f"unknown tuner(s) {unknown}; built-in: {' '.join(BUILTIN)} (plug-ins: --agent)")
    missing = [t for t in tuners if t in NEEDS_BOTORCH]
    if missing and importlib.util.find_spec("botorch") is None:  # before any offline work, not in a worker an hour on
        parser.error(f"{' '.join(missing)} need BoTorch: pip install -e '.[safebo]' (or leave them out with --tuners)")
    for spec in args.agent:
        try:
            load_plugin(spec)
        except ValueError as exc:
            parser.error(f"--agent {spec}: {exc}")
    tuners += list(args.agent)
    if args.model is not None:
        if not args.model.is_file():
            parser.error(f"--model {args.model}: no such file")
        if "rl" not in tuners:
            tuners.append("rl-model")
    training = args.training_seeds is not None
    flag = "--training-seeds" if training else "--seeds"
    given = args.training_seeds if training else args.seeds
    seeds = [s for item in (given if given is not None else [list(DEFAULT_SEEDS)]) for s in item]
    if len(set(seeds)) != len(seeds):
        parser.error(f"{flag} must not repeat")
    files = _cli.file_scenarios(parser, args.scenario_files, seeds, args.episode_length)
    scenarios = [*_cli.flatten(args.scenarios), *(scenario.to_dict() for scenario in files)]
    if not scenarios:
        parser.error("no scenario to run: name presets with --scenarios, or give --scenario-file")
    try:
        config = benchmark_config(tuners=tuners, scenarios=scenarios, seeds=seeds, episode_length=args.episode_length,
                                  layers=args.layers, edges=args.edges, bo_offline_budget=args.bo_offline_budget,
                                  rl_budget=args.rl_budget, model=args.model, env_id=args.env_id, grid=args.grid,
                                  oracle_levels=args.oracle_levels, presets=args.presets,
                                  robust_seeds=args.robust_seeds, training=training, rl_scenario=args.rl_scenario)
    except ValueError as exc:  # a preset named twice, a grid with an x twice, a level twice, a seed trained on
        flag = ("--grid" if "grid" in str(exc) else "--oracle-levels" if "levels" in str(exc)
                else flag if "training seeds" in str(exc) else "--scenarios")
        parser.error(f"argument {flag}: {exc}")
    if args.model is not None:  # before any offline work: a policy for another env, task or action space
        from agents.benchmark.offline import rl_model

        try:
            rl_model(args.model, args.env_id, config["env"], row="rl" in tuners)
        except ValueError as exc:
            parser.error(f"--model {args.model}: {exc}")
    try:
        out: Path = args.resume if args.resume is not None else args.out
        # an unreachable scheduler: before any file; then one writer per run directory for the run's whole life
        with executor_from_arguments(args, parser) as executor, hold_run_dir(out, "benchmark", on_busy=parser.error):
            run_benchmark(config, executor, out, resume=args.resume is not None, force=args.force,
                          echo=partial(print, flush=True), bar=partial(tqdm, dynamic_ncols=True),
                          figures=not args.no_figures)
    except (RunLogMismatch, RunLogDamaged, RunDirError) as exc:
        parser.error(str(exc))
    return 0
