"""A whole benchmark run: its run directory, the offline work, every episode on an executor, the report.

:func:`benchmark_config` is a run's configuration (what ``run.json`` holds and a resume must match);
:func:`run_benchmark` prepares the run directory (:func:`prepare_dir`), runs the offline work the
tuners need (:func:`run_offline`, :mod:`.offline`), then every (scenario, tuner, seed) episode
(:func:`~agents.benchmark.protocol.run_episode`) on the executor, and writes ``benchmark.json``,
``episodes.csv``, ``repetitions.csv``, ``table.md``, one figure per scenario and ``yield_intervals.png`` and
``scrap_intervals.png`` across them (:mod:`.report`).
Every evaluation is logged as it completes, so a killed run resumes. ``python scripts/benchmark.py``
(:mod:`agents.cli.benchmark`) is the command line.
"""

from __future__ import annotations

import json
import math
import time
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from agents.base import jsonable
from agents.benchmark import offline, report
from agents.benchmark.calibration import check_schedule, preset_definition, resolve_scenarios
from agents.benchmark.oracle import ORACLE, oracle_episodes, oracle_settings
from agents.benchmark.protocol import (
    COMPUTED,
    NEEDS_OFFLINE,
    NOMINAL_BEST_GRID,
    OFFLINE_SEED,
    EpisodeJob,
    episode_log_path,
    run_episode,
)
from agents.runs.lock import move_aside
from agents.runs.progress import Bar, BarFactory, Echo, log_line, no_bar
from agents.runs.tuning import building_message
from winding_env.parallel import run_jobs
from winding_env.parallel.jobs import DEFAULT_ENV_ID, check_env_id


class RunDirError(ValueError):
    """The run directory cannot be used as asked (nothing to resume there, another run's, or a run to keep)."""


def benchmark_config(*, tuners: Sequence[str], scenarios: Sequence[str | Mapping[str, Any]], seeds: Sequence[int],
                     episode_length: int, layers: int | None = None, edges: int | None = None,
                     bo_offline_budget: int = 100, rl_budget: int = 400, model: Path | None = None,
                     env_id: str = DEFAULT_ENV_ID, grid: Sequence[float] | None = None,
                     robust_seeds: int = 3, oracle_levels: Sequence[float] = (0.0,),
                     presets: str | None = None, training: bool = False,
                     rl_scenario: str = offline.RL_SCENARIO) -> dict[str, Any]:
    """A run's configuration.

    Args:
        tuners: Built-in tuner names, plug-ins (``"package.module:Class"``) and ``"rl-model"`` (the policy
            ``model``), in table order.
        scenarios: Scenario presets (by name) and user-defined scenarios (the dict form of
            ``winding_env.scenarios.Scenario.from_dict``, e.g. a JSON file's), in table order; a user-defined one
            goes by its ``"name"`` in the results, and its definition is recorded under ``"scenario_definitions"``
            (so a resume must give the same definition).
        seeds: Held-out seeds of the episodes.
        episode_length: Steps after each episode's reset (the budget is one more).
        layers: Winding layers (None: the products').
        edges: Keep only the first ``edges`` edges (None: all).
        bo_offline_budget: Evaluations of offline BO.
        rl_budget: Training repetitions of the RL policy.
        model: A saved SB3 policy, or None: with ``"rl"`` among the tuners, the ``rl`` row applies it instead of
            training one (:func:`.offline.rl_model`: it must have been trained for this env id, task and the
            row's action space); else it is the row ``"rl-model"``.
        env_id: The registered env of every episode and of the offline work.
        grid: The tied x = log10(Q/R) the ``oracle`` chooses from and ``fixed-robust`` sweeps (None: the
            nominal-best sweep's, :data:`~agents.benchmark.protocol.NOMINAL_BEST_GRID`); recorded only when one
            of them runs.
        robust_seeds: Training seeds of ``fixed-robust`` 's sample of the drift (from 1000 on); recorded only when
            it runs.
        presets: The preset table the scenario names are read from (``winding_env.scenarios.PRESET_TABLES``; an
            env keyword of every episode); None: the env's own (``"v1"`` on ``TetraWinding-v1``), not recorded.
        oracle_levels: The overall scales ``log10 sqrt(Q R)`` the ``oracle`` crosses its grid with
            (:func:`agents.benchmark.oracle.oracle_episodes`); recorded only when the oracle runs with another
            than the one level 0.
        training: The episodes run on training seeds (each :data:`~agents.benchmark.protocol.OFFLINE_SEED` or more),
            to develop or set a tuner: recorded as ``"training_seeds": true`` (only then), its table no held-out
            result. Either way a seed that the run's offline work draws its plants from is refused
            (:func:`offline_seeds`).
        rl_scenario: The preset the ``rl`` row's policy trains on (default ``random``, domain randomisation);
            recorded only when it is another.

    Raises:
        ValueError: If ``env_id`` is not registered, a scenario name is unknown or taken twice (a user-defined
            scenario may not take a preset's name), a scenario's schedule fails on one of the ``seeds``, the grid
            is empty or repeats an x, the levels are empty or repeat one, ``robust_seeds < 1``, ``training``
            with a seed below :data:`~agents.benchmark.protocol.OFFLINE_SEED`, ``rl_scenario`` is no preset, or a
            seed is one the offline work draws its plants from (:func:`offline_seeds`).
    """
    if training and any(int(s) < OFFLINE_SEED for s in seeds):
        raise ValueError(f"training seeds are {OFFLINE_SEED} or more (below are the held-out ones), got "
                         f"{min(int(s) for s in seeds)}")
    env_kwargs: dict[str, Any] = {k: v for k, v in (("layers", layers), ("edges", edges)) if v is not None}
    if presets is not None:
        env_kwargs["presets"] = presets
    resolved, definitions = resolve_scenarios(scenarios, check_env_id(env_id), env_kwargs)
    for scenario in resolved:
        check_schedule(scenario, seeds, episode_length)
    config = {"kind": "benchmark", "env_id": check_env_id(env_id), "tuners": list(tuners),
              "scenarios": [sc.name for sc in resolved], "seeds": list(seeds), "episode_length": episode_length,
              "env": env_kwargs, "bo_offline_budget": bo_offline_budget, "rl_budget": rl_budget,
              "model": None if model is None else str(model)}
    if training:  # only then: the run.json of a held-out run stays as it was
        config["training_seeds"] = True
    if definitions:  # only then: the run.json of a preset-only run stays as it was (its resumes too)
        config["scenario_definitions"] = definitions
    if {"oracle", "fixed-robust"} & set(tuners):  # likewise: the run.json of runs without them stays as it was
        xs = [float(x) for x in (NOMINAL_BEST_GRID if grid is None else grid)]
        if not xs or len(set(xs)) != len(xs):
            raise ValueError(f"the grid needs at least one x and no x twice, got {xs}")
        config["grid"] = xs
    levels = [float(m) for m in oracle_levels]
    if not levels or len(set(levels)) != len(levels) or not all(math.isfinite(m) for m in levels):
        raise ValueError(f"the oracle's levels need at least one finite level and none twice, got {levels}")
    if "oracle" in tuners and levels != [0.0]:  # only then: other runs' run.json stays as it was
        config["oracle_levels"] = levels
    if "oracle" in tuners:
        oracle_settings(xs, levels)  # refuses a first level with no setting within the weight bounds
    if "fixed-robust" in tuners:
        if robust_seeds < 1:
            raise ValueError(f"fixed-robust needs at least one training seed, got {robust_seeds}")
        config["robust_seeds"] = int(robust_seeds)
    try:
        preset_definition(rl_scenario)
    except ValueError as exc:
        raise ValueError(f"the RL training scenario: {exc}") from exc
    if rl_scenario != offline.RL_SCENARIO:
        config["rl_scenario"] = rl_scenario
    used = sorted(set(seeds) & offline_seeds(config))
    if used:
        raise ValueError(f"seed(s) {used} are training seeds of this run's offline work: check on others "
                         "(fixed-robust's sample and the RL policy's training draw their plants from seeds from 1000 "
                         "on: offline_seeds)")
    return config


def offline_seeds(config: Mapping[str, Any]) -> set[int]:
    """The env seeds the offline work of ``config`` draws its plants from: ``fixed-robust`` 's sample of the drift
    and the RL policy's training seeds (those of the saved ``model`` when one is given). (The nominal sweeps and
    offline BO run on seed :data:`~agents.benchmark.protocol.OFFLINE_SEED` too, but at the nominal plant, where a
    seed draws nothing: an episode on that seed meets none of their plants.)"""
    seeds: set[int] = set()
    tuners = config["tuners"]
    if "fixed-robust" in tuners:
        seeds |= set(range(OFFLINE_SEED, OFFLINE_SEED + int(config["robust_seeds"])))
    if "rl" in tuners and config.get("model") is None:
        seeds |= set(range(OFFLINE_SEED, OFFLINE_SEED + int(config["rl_budget"])))
    if config.get("model") is not None:
        from agents.rl import read_model_metadata

        try:
            meta = read_model_metadata(config["model"])
        except (OSError, KeyError, ValueError, zipfile.BadZipFile):
            meta = None  # not a policy: refused with its reason when the offline work reads it
        seeds |= {int(s) for s in (meta or {}).get("train_seeds", [])}
    return seeds


def _episode_scenario(config: dict[str, Any], name: str) -> str | dict[str, Any]:
    """What an episode of ``config`` runs under the scenario ``name``: the preset's name, or the definition."""
    return config.get("scenario_definitions", {}).get(name, name)


def prepare_dir(out: Path, config: dict[str, Any], resume: bool = False, force: bool = False,
                echo: Echo = log_line) -> Path:
    """The run directory ``out``: checked against ``config`` (``resume``), or made (``run.json`` written).

    Raises:
        RunDirError: On a resume with nothing there or with another configuration, or when ``out`` holds a
            run and neither ``resume`` nor ``force`` is given (``force`` moves that run aside).
    """
    marker = out / "run.json"
    if resume:
        if not marker.is_file():
            raise RunDirError(f"--resume {out}: no benchmark run there (no run.json)")
        held = json.loads(marker.read_text())
        held.setdefault("env_id", DEFAULT_ENV_ID)  # written before the id was recorded: a v0 run
        if held["env_id"] != config.get("env_id", DEFAULT_ENV_ID):
            raise RunDirError(f"--resume {out}: the run there is on {held['env_id']}, not "
                              f"{config.get('env_id', DEFAULT_ENV_ID)}; resume it with --env {held['env_id']}, "
                              "or write this run elsewhere with --out")
        if held != jsonable(config):
            diff = sorted(k for k in set(held) | set(config) if held.get(k) != jsonable(config).get(k))
            given = jsonable(config).get("scenario_definitions", {})
            changed = [n for n, d in held.get("scenario_definitions", {}).items() if n in given and given[n] != d]
            fix = "give the same flags" if not changed else (
                f"scenario {', '.join(changed)} is not defined as when the run began (run.json holds the definition): "
                "restore its --scenario-file")
            raise RunDirError(f"--resume {out}: the run there has another configuration (differs in "
                              f"{', '.join(diff)}); {fix}, or write elsewhere with --out")
        return out
    if marker.exists():
        if not force:
            raise RunDirError(f"{out} holds a benchmark run: continue it with --resume {out}, write elsewhere with "
                              "--out, or start over with --force (the old run is kept beside it)")
        aside = move_aside(out, out.with_name(f"{out.name}.{time.strftime('%Y%m%d-%H%M%S')}"))  # not the lock
        echo(f"moved the earlier run to {aside}")
    out.mkdir(parents=True, exist_ok=True)
    marker.write_text(json.dumps(jsonable(config), indent=1))
    return out


def _counter(bar: Bar) -> Any:
    def count(*_: Any) -> None:  # a tuner's callback: None (not False) goes on
        bar.update(1)

    return count


def run_offline(config: dict[str, Any], tuners: Sequence[str], out: Path, executor: Any,
                bar: BarFactory = no_bar) -> dict[str, dict[str, Any]]:
    """The offline results ``tuners`` need (:data:`~agents.benchmark.protocol.NEEDS_OFFLINE`), keyed by job name.

    Each job logs into ``out/offline`` and resumes from its log.
    """
    env_kwargs, env_id = config["env"], config.get("env_id", DEFAULT_ENV_ID)
    jobs = {NEEDS_OFFLINE[t] for t in tuners if t in NEEDS_OFFLINE}
    results: dict[str, dict[str, Any]] = {}
    warm = "bo-warm" in jobs  # the adaptive BO tuners: the sweep's and tied BO's evaluations
    reuse = "rl" in jobs and config.get("model") is not None  # --tuners rl --model: the saved policy, no training
    rl_start = "rl" in jobs and not reuse and env_id != DEFAULT_ENV_ID  # its sessions start at the nominal best
    sweep_rows: list[dict[str, Any]] = []
    tied_evaluations: list[dict[str, Any]] = []
    if "nominal-best" in jobs or warm or rl_start:
        with bar(total=len(NOMINAL_BEST_GRID), desc="offline: nominal-best sweep", unit="rep") as b:
            sweep = offline.nominal_best(env_kwargs, out / "offline" / "nominal_best.jsonl", executor,
                                         progress=_counter(b), env_id=env_id, rows_out=sweep_rows)
        if "nominal-best" in jobs:
            results["nominal-best"] = sweep
    for job, param in (("bo-offline", "diag"), ("bo-offline-tied", "tied")):
        if job in jobs or (warm and job == "bo-offline-tied"):
            with bar(total=config["bo_offline_budget"], desc=f"offline: {job}", unit="rep") as b:
                res = offline.bo_offline(env_kwargs, out / "offline" / f"{job}.jsonl", param,
                                         config["bo_offline_budget"], callback=_counter(b), env_id=env_id,
                                         evaluations_out=tied_evaluations if param == "tied" else None)
            if job in jobs:
                results[job] = res
            if param == "tied":
                tied = res
    if warm:
        results["bo-warm"] = offline.warm_start(sweep, sweep_rows, tied, tied_evaluations,
                                                env_kwargs.get("reward_weights"))
    if "ilc-sweep" in jobs:
        with bar(total=1, desc="offline: the robust ILC law's nominal sweep (cached per task)", unit="sweep") as b:
            results["ilc-sweep"] = offline.ilc_sweep(env_kwargs, env_id)
            b.update(1)
    if "fixed-robust" in jobs:
        scenarios, _ = resolve_scenarios([_episode_scenario(config, name) for name in config["scenarios"]], env_id,
                                         config["env"])
        results["fixed-robust"] = offline.fixed_robust(
            env_kwargs, scenarios, config["episode_length"], out / "offline" / "fixed_robust.jsonl", executor,
            grid=config["grid"], n_seeds=config["robust_seeds"], bar=bar, env_id=env_id)
    if reuse:
        results["rl"] = offline.rl_model(config["model"], env_id, env_kwargs, row=True)
    elif "rl" in jobs:
        scenario = config.get("rl_scenario", offline.RL_SCENARIO)
        with bar(total=config["rl_budget"], desc=f"offline: RL training (on {scenario})", unit="rep") as b:
            results["rl"] = offline.rl_offline(env_kwargs, out / "offline", config["rl_budget"], callback=_counter(b),
                                               env_id=env_id, scenario=scenario, start=sweep if rl_start else None)
    return results


def offline_repetitions(tuners: Sequence[str], off: Mapping[str, Mapping[str, Any]],
                        summaries: Sequence[tuple[str, Mapping[str, Any]]]) -> dict[str, int]:
    """The offline repetitions each tuner's row cost: those of the offline job it needs
    (:data:`~agents.benchmark.protocol.NEEDS_OFFLINE`), or more if its episodes' summaries report more of their own
    (``summary["n_offline_repetitions"]``: e.g. a plug-in's, or a robust ILC law that ran its sweep itself), counted
    whether the work ran in this run or was found in a cache; a saved policy's row (``rl-model``) the training
    repetitions saved with it.

    Args:
        tuners: The run's tuners (the names of its rows).
        off: The offline results, by job (each with ``"repetitions"``).
        summaries: ``(tuner, summary)`` of every episode.
    """
    cost = {t: int(off[NEEDS_OFFLINE.get(t, t)]["repetitions"]) for t in tuners
            if (t in NEEDS_OFFLINE or t == "rl-model") and NEEDS_OFFLINE.get(t, t) in off}
    for tuner, summary in summaries:
        own = summary.get("n_offline_repetitions") if isinstance(summary, Mapping) else None
        if isinstance(own, int | float) and not isinstance(own, bool) and own > cost.get(tuner, 0):
            cost[tuner] = int(own)
    return cost


def _training_text(res: Mapping[str, Any]) -> str:
    """`` (a saved policy ...)`` or `` (... training repetitions on ..., ... min)`` for an RL offline result."""
    if "train_seeds" not in res:
        return ""
    minutes = "" if res.get("training_time_s") is None else f", {res['training_time_s'] / 60:.1f} min"
    if res.get("reused"):
        changed = " as the preset was defined then, not as now" if res.get("scenario_changed") else ""
        return (f" (the saved policy {res['model']}, trained on {res.get('scenario')}{changed}{minutes}; not trained "
                "again)")
    n, scenario = res.get("training_repetitions"), res.get("scenario")
    return f" ({n} training repetitions on {scenario}{minutes}: {res['model']})"


def run_benchmark(config: dict[str, Any], executor: Any, out: Path, resume: bool = False, force: bool = False,
                  echo: Echo = log_line, bar: BarFactory = no_bar, figures: bool = True) -> dict[str, Any]:
    """Run the benchmark of ``config`` (:func:`benchmark_config`) on ``executor`` into ``out``; write the report.

    Args:
        config: The run's configuration.
        executor: Where the offline sweep and the episodes run.
        out: The run directory (see :func:`prepare_dir` for ``resume`` and ``force``).
        resume: Continue the killed run in ``out`` (its configuration must be ``config``).
        force: Start over in a directory holding a run (moved aside).
        echo: Where the table, the offline cost and the written paths go.
        bar: The progress bars (offline jobs, episodes).
        figures: Draw the figures (False: the tables and the files only; :func:`.report.figures_from` draws them
            from ``benchmark.json`` later). Not part of the configuration: a resume may choose either.

    Returns:
        What ``benchmark.json`` holds: ``{"env_id", "config", "offline", "summary", "part_check", "episodes"}``
        (``part_check``: :func:`.report.met_but_not_a_part`).

    Raises:
        RunDirError: See :func:`prepare_dir`.
        agents.runs.log.RunLogMismatch: If a log in ``out`` belongs to another run.
    """
    tuners, env_kwargs, env_id = config["tuners"], config["env"], config.get("env_id", DEFAULT_ENV_ID)
    out = prepare_dir(out, config, resume=resume, force=force, echo=echo)
    echo(building_message(env_id) + " (every product a scenario uses is planned once)")
    off = run_offline(config, [t for t in tuners if t != "rl-model"], out, executor, bar=bar)
    if "rl-model" in tuners:
        off["rl-model"] = offline.rl_model(config["model"], env_id, env_kwargs)
    tasks = []
    for scenario in config["scenarios"]:
        for tuner in (t for t in tuners if t not in COMPUTED):
            job = "rl-model" if tuner == "rl-model" else NEEDS_OFFLINE.get(tuner)
            name = "rl" if tuner == "rl-model" else tuner
            for seed in config["seeds"]:
                tasks.append(EpisodeJob(
                    tuner=name, scenario=_episode_scenario(config, scenario), seed=seed, env_kwargs=env_kwargs,
                    budget=config["episode_length"] + 1, log_path=str(episode_log_path(out, tuner, scenario, seed)),
                    offline=None if job is None else jsonable(off[job]), label=tuner, env_id=env_id,
                ))
    with bar(total=len(tasks), desc="episodes", unit="episode") as b:
        results = run_jobs(executor, run_episode, tasks, progress=lambda: b.update(1))
    offline_cost = offline_repetitions(tuners, off, [(task.name, res.summary) for task, res in
                                                     zip(tasks, results, strict=True)])
    ran = []
    for task, res in zip(tasks, results, strict=True):
        scenario = task.scenario if isinstance(task.scenario, str) else task.scenario["name"]
        ran.append({"tuner": task.name, "scenario": scenario, "seed": task.seed, "metrics": res.metrics,
                    "evaluations": res.evaluations, "summary": res.summary, "wall_time_s": res.wall_time_s,
                    "replayed": res.replayed, "offline_repetitions": offline_cost.get(task.name, 0),
                    "tuner_ms_per_rep": 1e3 * res.tuner_time_s / max(len(res.evaluations), 1)})
    bound: list[dict[str, Any]] = []
    off_oracle: dict[str, Any] = {}
    if ORACLE in tuners:
        scenarios, _ = resolve_scenarios([_episode_scenario(config, name) for name in config["scenarios"]], env_id,
                                         config["env"])
        bound, hypothetical = oracle_episodes(scenarios, config["seeds"], config["episode_length"], env_kwargs,
                                              config["grid"], executor, out / "offline" / "oracle.jsonl",
                                              env_id=env_id, bar=bar, levels=config.get("oracle_levels", (0.0,)))
        off_oracle = {"hypothetical_repetitions": hypothetical, "grid": config["grid"],
                      "levels": list(config.get("oracle_levels", [0.0]))}
    # the table's order: scenario by scenario, the tuners as given
    order = {(s, t): k for k, (s, t) in enumerate((s, t) for s in config["scenarios"] for t in tuners)}
    episodes = sorted([*ran, *bound], key=lambda ep: order[(ep["scenario"], ep["tuner"])])
    rows = report.summarise(episodes, offline_cost)
    table = report.report_text(rows)
    (out / "table.md").write_text(table)
    offline_time = {t: off.get(NEEDS_OFFLINE.get(t, t), {}).get("training_time_s") for t in offline_cost}
    overhead = report.overhead_table(rows, report.repetition_seconds(episodes), offline_time)
    (out / "overhead.md").write_text(overhead)
    report.write_csvs(out, episodes)
    drawn = report.write_figures(out, episodes, rows, config["scenarios"]) if figures else []
    part_check = report.met_but_not_a_part([ep for ep in episodes if ep["tuner"] not in COMPUTED])  # real parts
    data = {"env_id": env_id, "config": config, "offline": off, "summary": rows, "part_check": part_check,
            "episodes": episodes}
    if ORACLE in tuners:  # not offline work of a tuner: the bound's hypothetical parts
        data["oracle"] = off_oracle
    (out / "benchmark.json").write_text(json.dumps(jsonable(data), allow_nan=True))
    echo("")
    echo(table)
    echo("the tuners' own compute per repetition (wall-clock, overhead.md):\n\n" + overhead)
    echo(f"{env_id}: " + report.part_check_text(part_check))
    echo("offline work: " + ", ".join(f"{job} {res['repetitions']} repetitions" + _training_text(res)
                                      for job, res in off.items()) if off else "no offline work")
    if ORACLE in tuners:
        n_levels = len(off_oracle["levels"])
        echo(f"oracle: {off_oracle['hypothetical_repetitions']} hypothetical repetitions (every repetition at each "
             f"of {len(config['grid'])} grid x" + (f" at each of {n_levels} levels" if n_levels > 1 else "")
             + "; a bound, no tuner's cost)")
    echo(f"written: {out / 'benchmark.json'}, {out / 'episodes.csv'}, {out / 'repetitions.csv'}, "
         f"{out / 'table.md'}, " + (", ".join(str(f) for f in drawn) if figures else
                                    "no figures (agents.benchmark.report.figures_from draws them from benchmark.json)"))
    return data
