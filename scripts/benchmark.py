#!/usr/bin/env python
"""Benchmark tuners under changing conditions: tuners x scenarios x held-out seeds, equal repetition budgets.

Every episode is one env episode of TetraWinding-v0 under a scenario (``--episode-length`` steps
after its reset, 20 by default: 21 repetitions, the budget), reset with a held-out seed
(``--seeds``, default 0-4). Every repetition counts, whatever the tuner ran it for (a
sensitivity probe winds a part too). Offline work (the nominal-best sweep, offline BO, RL
training) runs first, on the nominal plant or on training seeds from 1000 on, never on the
held-out seeds, and its repetitions are reported beside the tuners that use it.

Writes to ``--out`` (default ``runs/benchmark``): ``benchmark.json`` (every episode, every
evaluation, the aggregates), ``episodes.csv``, ``repetitions.csv``, ``table.md`` (printed
too; it ends with the yield matrix, tuner x scenario) and ``benchmark_<scenario>.png`` (KPIs per
repetition for each tuner, the changing conditions on a second axis, the targets as lines).
Every evaluation is appended to a JSON-lines log as it completes (``offline/``, ``episodes/``):
``--resume DIR`` continues a killed run without rerunning what finished.

Examples:
    python scripts/benchmark.py                                           # every tuner and preset, 5 seeds
    python scripts/benchmark.py --tuners ilc ilc-monitor fixed-nominal-best --scenarios wear spool
    python scripts/benchmark.py --agent mypkg.tuners:MyTuner --scenarios shift --seeds 0 1 2
    python scripts/benchmark.py --model runs/tune_rl/model.zip            # also a saved SB3 policy
    python scripts/benchmark.py --layers 1 --edges 3 --seeds 0 --episode-length 4 --out runs/bench_small
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tqdm import tqdm  # noqa: E402

import winding_env  # noqa: E402,F401  (registers the id)
from agents.base import jsonable  # noqa: E402
from agents.benchmark import offline, report  # noqa: E402
from agents.benchmark.protocol import (  # noqa: E402
    BUILTIN,
    DEFAULT_SEEDS,
    NEEDS_OFFLINE,
    NOMINAL_BEST_GRID,
    OFFLINE_SEED,
    EpisodeTask,
    episode_log_path,
    load_plugin,
    run_episode,
)
from agents.runlock import hold_run_dir, move_aside  # noqa: E402
from agents.runlog import RunLogDamaged, RunLogMismatch  # noqa: E402
from winding_env.parallel import run_tasks  # noqa: E402
from winding_env.parallel.cli import (  # noqa: E402
    add_executor_arguments,
    check_executor_arguments,
    executor_from_arguments,
)
from winding_env.scenarios import PRESETS  # noqa: E402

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
    p.add_argument("--tuners", nargs="+", default=None, metavar="NAME",
                   help=f"built-in tuners (default all: {' '.join(BUILTIN)})")
    p.add_argument("--agent", action="append", default=[], metavar="PACKAGE.MODULE:CLASS",
                   help="a third-party tuner (a subclass of agents.base.Tuner built with no arguments); repeatable")
    p.add_argument("--model", type=Path, default=None, help="a saved SB3 policy (scripts/tune.py --agent rl) to add")
    p.add_argument("--scenarios", nargs="+", default=list(PRESETS), metavar="NAME",
                   help=f"scenario presets (default all: {' '.join(PRESETS)})")
    p.add_argument("--seeds", nargs="+", type=_positive("--seeds", 0, OFFLINE_SEED - 1), default=list(DEFAULT_SEEDS),
                   help=f"held-out seeds of the episodes (default {' '.join(map(str, DEFAULT_SEEDS))}; below "
                        f"{OFFLINE_SEED}, where the offline seeds start)")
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
    p.add_argument("--out", type=Path, default=Path("runs") / "benchmark",
                   help="run directory (default runs/benchmark)")
    p.add_argument("--resume", type=Path, default=None, metavar="DIR", help="continue the killed run in DIR")
    p.add_argument("--force", action="store_true",
                   help="start over in a directory that holds a run (it is moved aside)")
    add_executor_arguments(p)
    return p


def _config(args: argparse.Namespace, tuners: list[str]) -> dict[str, Any]:
    env_kwargs = {k: v for k, v in (("layers", args.layers), ("edges", args.edges)) if v is not None}
    return {"kind": "benchmark", "tuners": tuners, "scenarios": args.scenarios, "seeds": args.seeds,
            "episode_length": args.episode_length, "env": env_kwargs, "bo_offline_budget": args.bo_offline_budget,
            "rl_budget": args.rl_budget, "model": None if args.model is None else str(args.model)}


def _prepare_dir(parser: argparse.ArgumentParser, args: argparse.Namespace, config: dict[str, Any]) -> Path:
    out: Path = args.resume if args.resume is not None else args.out
    marker = out / "run.json"
    if args.resume is not None:
        if not marker.is_file():
            parser.error(f"--resume {out}: no benchmark run there (no run.json)")
        held = json.loads(marker.read_text())
        if held != jsonable(config):
            diff = sorted(k for k in set(held) | set(config) if held.get(k) != jsonable(config).get(k))
            parser.error(f"--resume {out}: the run there has another configuration (differs in {', '.join(diff)}); "
                         "give the same flags, or write elsewhere with --out")
        return out
    if marker.exists():
        if not args.force:
            parser.error(f"{out} holds a benchmark run: continue it with --resume {out}, write elsewhere with --out, "
                         "or start over with --force (the old run is kept beside it)")
        aside = move_aside(out, out.with_name(f"{out.name}.{time.strftime('%Y%m%d-%H%M%S')}"))  # not the lock
        print(f"moved the earlier run to {aside}")
    out.mkdir(parents=True, exist_ok=True)
    marker.write_text(json.dumps(jsonable(config), indent=1))
    return out


def _offline(args: argparse.Namespace, tuners: list[str], out: Path, executor: Any) -> dict[str, dict[str, Any]]:
    """The offline results the tuners need, keyed by job name."""
    env_kwargs = {k: v for k, v in (("layers", args.layers), ("edges", args.edges)) if v is not None}
    jobs = {NEEDS_OFFLINE[t] for t in tuners if t in NEEDS_OFFLINE}
    results: dict[str, dict[str, Any]] = {}
    if "nominal-best" in jobs:
        bar = tqdm(total=len(NOMINAL_BEST_GRID), desc="offline: nominal-best sweep", unit="rep", dynamic_ncols=True)
        results["nominal-best"] = offline.nominal_best(env_kwargs, out / "offline" / "nominal_best.jsonl", executor,
                                                       progress=lambda: bar.update(1))
        bar.close()
    for job, param in (("bo-offline", "diag"), ("bo-offline-tied", "tied")):
        if job in jobs:
            bar = tqdm(total=args.bo_offline_budget, desc=f"offline: {job}", unit="rep", dynamic_ncols=True)
            results[job] = offline.bo_offline(env_kwargs, out / "offline" / f"{job}.jsonl", param,
                                              args.bo_offline_budget, callback=lambda ev, info, b=bar: b.update(1))
            bar.close()
    if "rl" in jobs:
        bar = tqdm(total=args.rl_budget, desc="offline: RL training (domain-randomised)", unit="rep",
                   dynamic_ncols=True)
        results["rl"] = offline.rl_offline(env_kwargs, out / "offline", args.rl_budget,
                                           callback=lambda ev, info: bar.update(1))
        bar.close()
    return results


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; returns the exit status (0)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    check_executor_arguments(parser, args)
    tuners = list(args.tuners) if args.tuners is not None else list(DEFAULT_TUNERS)
    unknown = [t for t in tuners if t not in BUILTIN]
    if unknown:
        parser.error(f"unknown tuner(s) {unknown}; built-in: {' '.join(BUILTIN)} (plug-ins: --agent)")
    for spec in args.agent:
        try:
            load_plugin(spec)
        except ValueError as exc:
            parser.error(f"--agent {spec}: {exc}")
    tuners += list(args.agent)
    if args.model is not None:
        if not args.model.is_file():
            parser.error(f"--model {args.model}: no such file")
        tuners.append("rl-model")
    bad = [s for s in args.scenarios if s not in PRESETS]
    if bad:
        parser.error(f"unknown scenario(s) {bad}; presets: {' '.join(PRESETS)}")
    if len(set(args.seeds)) != len(args.seeds):
        parser.error("--seeds must not repeat")
    config = _config(args, tuners)
    env_kwargs = config["env"]
    out: Path = args.resume if args.resume is not None else args.out
    try:  # an unreachable scheduler: before any file; then one writer per run directory
        with executor_from_arguments(args, parser) as executor, hold_run_dir(out, "benchmark", on_busy=parser.error):
            out = _prepare_dir(parser, args, config)
            print("building TetraWinding-v0 (a new configuration plans its reference and compiles the NMPC once, "
                  "about 30 s for the default task; every product a scenario uses is planned once; cached on disk)",
                  flush=True)
            off = _offline(args, [t for t in tuners if t != "rl-model"], out, executor)
            if args.model is not None:
                off["rl-model"] = {"model": str(args.model), "repetitions": 0}
            tasks = []
            for scenario in args.scenarios:
                for tuner in tuners:
                    job = "rl-model" if tuner == "rl-model" else NEEDS_OFFLINE.get(tuner)
                    name = "rl" if tuner == "rl-model" else tuner
                    for seed in args.seeds:
                        tasks.append(EpisodeTask(
                            tuner=name, scenario=scenario, seed=seed, env_kwargs=env_kwargs,
                            budget=args.episode_length + 1, log_path=str(episode_log_path(out, tuner, scenario, seed)),
                            offline=None if job is None else jsonable(off[job]), label=tuner,
                        ))
            bar = tqdm(total=len(tasks), desc="episodes", unit="episode", dynamic_ncols=True)
            results = run_tasks(executor, run_episode, tasks, progress=lambda: bar.update(1))
            bar.close()
    except (RunLogMismatch, RunLogDamaged) as exc:
        parser.error(str(exc))
    episodes = []
    for task, res in zip(tasks, results, strict=True):
        episodes.append({"tuner": task.name, "scenario": task.scenario, "seed": task.seed, "metrics": res.metrics,
                         "evaluations": res.evaluations, "summary": res.summary, "wall_time_s": res.wall_time_s,
                         "replayed": res.replayed})
    offline_cost = {t: int(off[NEEDS_OFFLINE[t]]["repetitions"]) for t in tuners if t in NEEDS_OFFLINE}
    rows = report.summarise(episodes, offline_cost)
    table = report.markdown_table(rows) + "\nyield (fraction of the repetitions meeting every target):\n\n" + \
        report.yield_matrix(rows)
    (out / "table.md").write_text(table)
    report.write_csvs(out, episodes)
    figures = [report.plot_scenario(out / f"benchmark_{s}.png", s, [ep for ep in episodes if ep["scenario"] == s])
               for s in args.scenarios]
    (out / "benchmark.json").write_text(json.dumps(jsonable({
        "config": config, "offline": off, "summary": rows, "episodes": episodes}), allow_nan=True))
    print()
    print(table)
    print("offline work: " + ", ".join(f"{job} {res['repetitions']} repetitions" for job, res in off.items())
          if off else "no offline work")
    print(f"written: {out / 'benchmark.json'}, {out / 'episodes.csv'}, {out / 'repetitions.csv'}, "
          f"{out / 'table.md'}, " + ", ".join(str(f) for f in figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
