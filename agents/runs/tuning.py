"""Tuning runs as the ``tune`` and ``demo`` commands make them: one tuner on one env, its results on disk.

Either registered env (``env_id``: ``TetraWinding-v0``, the default, or ``TetraWinding-v1``). :func:`run_tune`
builds the env, runs the tuner of its configuration (:class:`~agents.ilc.ILCConfig`,
:class:`~agents.bo.BOConfig` or :class:`~agents.rl.RLConfig`) with a resumable evaluation log (ILC and
BO: ``<out>/evaluations.jsonl``; RL: its checkpoints, :mod:`agents.rl.runner`), and writes
``<out>/result.json`` and ``<out>/evaluations.csv``; :func:`tune_report` is the text the command prints.
:func:`run_demo` is the paper's iterative law from identity weights with its defaults.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from concurrent.futures import Executor
from dataclasses import asdict
from pathlib import Path
from typing import Any

import gymnasium as gym

from winding_env import DEFAULT_ENV_ID  # importing the package registers the ids
from agents.base import Callback, TuningResult, jsonable
from agents.runs.report import kpi_table, weights_text, write_evaluations_csv, write_json
from agents.runs.log import RunLog, open_run_log

logger = logging.getLogger(__name__)

#: ``(total or None, label) -> (callback per evaluation, close)``: a progress display of a run.
Progress = Callable[[int | None, str], tuple[Callback, Callable[[], object]]]

#: What building an env costs on a cold disk cache, per registered id, on a 2-core machine: v1's default task
#: took 853 s (the ``wall_time`` the planner cache recorded when it was first planned, the machine loaded); v1's
#: short task, ``gym.make("TetraWinding-v1", layers=1, edges=1)`` on an empty cache, 86 s (planning and
#: compiling, the machine shared).
BUILD_COST: dict[str, str] = {
    "TetraWinding-v0": "1 to 4 min for a 4-layer product by the load (the default task's reference is shipped)",
    "TetraWinding-v1": "3 to 14 min for a 4-layer product by the load (its nozzle-aware planner; the default task's "
                       "reference is shipped), about 1.5 min for --layers 1 --edges 1",
}


def building_message(env_id: str = DEFAULT_ENV_ID) -> str:
    """The line a command prints before it builds its first env of ``env_id``."""
    cost = BUILD_COST.get(env_id, "once")
    return (f"building {env_id} (a new configuration plans its reference and compiles the NMPC once, "
            f"{cost}; cached on disk afterwards)")


#: :func:`building_message` of ``TetraWinding-v0`` (the former constant).
BUILDING = building_message()


def logged_env_id(header: Mapping[str, Any]) -> str:
    """The env id a run log's header records (``"env_id"``; absent: ``TetraWinding-v0``, the logs of before)."""
    return str(header.get("env_id", DEFAULT_ENV_ID))


def with_env_id(header: dict[str, Any], env_id: str) -> dict[str, Any]:
    """``header`` with ``"env_id"`` unless it is v0's (v0 logs written before the id existed still resume)."""
    return header if env_id == DEFAULT_ENV_ID else {**header, "env_id": env_id}


def check_resumed_env(log_path: Path, env_id: str, run_dir: Path | None = None) -> None:
    """Refuse to continue the run log at ``log_path`` (if any) with another env than the one it was written on.

    ``run_dir`` is the run directory the message names (default: the log's directory).

    Raises:
        ValueError: If the log records another env id (a clear message naming both and the flag to give).
    """
    if not log_path.is_file():
        return
    from agents.runs.log import scan_log

    try:
        header = scan_log(log_path).header
    except ValueError:  # not a run log: the log's own checks say so
        return
    held = logged_env_id(header)
    if held != env_id:
        raise ValueError(f"--resume {run_dir or log_path.parent}: the run there is on {held}, not {env_id}; "
                         f"resume it with --env {held} (or write this run to another directory)")


def _agent(config: Any) -> str:
    from agents.bo import BOConfig
    from agents.ilc import ILCConfig
    from agents.rl import RLConfig

    for name, cls in (("ilc", ILCConfig), ("bo", BOConfig), ("rl", RLConfig)):
        if isinstance(config, cls):
            return name
    raise ValueError(f"not a tuner configuration (ILCConfig, BOConfig or RLConfig): {config!r}")


def _no_progress(total: int | None, label: str) -> tuple[Callback | None, Callable[[], object]]:
    return None, lambda: None


def run_tune(
    config: Any,
    out: Path,
    *,
    env_kwargs: dict[str, Any],
    seed: int = 0,
    budget: int | None = None,
    executor: Executor | None = None,
    resume: bool = False,
    force: bool = False,
    save_sensitivity: Path | None = None,
    rl: Mapping[str, Any] | None = None,
    progress: Progress | None = None,
    notify: Callable[[str], object] | None = None,
    env_id: str = DEFAULT_ENV_ID,
) -> TuningResult:
    """Run one tuner on the registered env ``env_id`` and write its results into ``out``.

    Args:
        config: An :class:`~agents.ilc.ILCConfig`, :class:`~agents.bo.BOConfig` or :class:`~agents.rl.RLConfig`.
        out: The run directory (created).
        env_kwargs: ``layers``, ``edges``, ``joint_noise_std`` of the env (also written into ``result.json``).
        seed: Seed of the env and the tuner.
        budget: Most evaluations (None: the tuner's default; BO ``config.budget``, RL 300).
        executor: Where independent proposals (ILC probes, BO batches) run; None: in this env, one by one.
        resume: Continue the killed run in ``out`` (its log replayed, or RL's last checkpoint).
        force: Start over where an earlier run left its log (kept beside it).
        save_sensitivity: ILC: store the final sensitivity matrix S there (.npy/.json).
        rl: RL: keyword arguments of :func:`agents.rl.runner.run_rl` (``scenario``, ``train_seeds``,
            ``eval_seeds``, ``checkpoint_every``, ``model``).
        progress: Shows the run's progress.
        notify: Receives what an RL resume does (default: logged).
        env_id: The registered env (``TetraWinding-v0`` or ``TetraWinding-v1``); ``result.json`` records it,
            and a run directory written on another id is not resumed.

    Raises:
        ValueError: An earlier run's log in the way, a log of another configuration or env, a bad batch, or an
            RL run refused (:func:`agents.rl.runner.run_rl`).
    """
    agent = _agent(config)
    if resume:
        for log_path in (out / "evaluations.jsonl", out / "rl_checkpoints" / "evaluations.jsonl"):
            check_resumed_env(log_path, env_id, out)
    out.mkdir(parents=True, exist_ok=True)
    env = gym.make(env_id, **env_kwargs)
    try:
        from agents.runs.batch import ExecutorEvaluator

        evaluator = None if executor is None else ExecutorEvaluator(executor, env_kwargs, seed=seed, env_id=env_id)
        if agent == "rl":
            from agents.rl.runner import run_rl

            res = run_rl(env, config, out, seed=seed, budget=budget, env_kwargs=env_kwargs, resume=resume,
                         force=force, progress=progress, notify=notify or logger.info, env_id=env_id,
                         **dict(rl or {}))
        else:
            tuner = _tuner(config)
            header = with_env_id({"script": "tune", "agent": agent, "seed": seed, "budget": budget,
                                  "env": env_kwargs, "config": jsonable(asdict(config)),
                                  "batched": executor is not None}, env_id)
            log: RunLog = open_run_log(out, "evaluations.jsonl", header, resume=resume, force=force)
            n = (budget or config.budget) if agent == "bo" else budget
            callback, close = (progress or _no_progress)(n, agent.upper())
            try:
                res = tuner.run(env, budget=n, callback=callback, seed=seed, log=log, evaluator=evaluator)
            finally:
                close()
            if agent == "ilc" and save_sensitivity is not None and tuner.S is not None:
                from agents.ilc import save_sensitivity as save

                save(save_sensitivity, tuner.S, {"parameters": tuner.space.names if tuner.space else None})
    finally:
        env.close()
    data = res.to_dict()
    data["env_id"] = env_id
    data["env"] = env_kwargs
    write_json(out / "result.json", data)
    write_evaluations_csv(out / "evaluations.csv", res.evaluations, {"agent": res.agent})
    return res


def _tuner(config: Any) -> Any:
    from agents.bo import BOConfig, BOTuner
    from agents.ilc import ILCTuner

    return BOTuner(config) if isinstance(config, BOConfig) else ILCTuner(config)


def sweep_origin(summary: Mapping[str, Any]) -> str:
    """Where the robust law's nominal sweep of an ILC run came from, in words (its ``summary()``)."""
    source = summary.get("sweep_source")
    if source == "shipped":
        return "loaded from the sweeps shipped with the package, not run again"
    if source == "given":
        return "given to the tuner"
    return "run now" if summary.get("n_offline_run_here") else "from the cache"


def tune_report(res: TuningResult, out: Path) -> str:
    """What ``tune`` prints after a run: the KPIs per repetition, the stop, the best and final weights."""
    lines = [kpi_table(res.evaluations),
             f"\nagent {res.agent}: {len(res.evaluations)} evaluations, "
             f"targets first met at evaluation {res.converged_at_evaluation}, stopped by {res.stopped_by}, "
             f"{res.wall_time_s:.1f} s"]
    s = res.summary
    if res.agent == "ilc":
        lines.append(f"ILC ({s.get('law', 'paper')} law): {s['n_sensitivity_runs']} sensitivity runs + "
                     f"{s['n_update_repetitions']} update repetitions; targets met at update "
                     f"{s['converged_at_update']} (stop: {s['stop_reason']})")
        if s.get("n_offline_repetitions"):
            lines.append(f"offline: the nominal sweep, {s['n_offline_repetitions']} repetitions on the nominal plant "
                         f"({sweep_origin(s)})")
    if res.agent == "rl":
        lines.append(f"RL policy from the initial weights: repetitions to meet the targets per seed "
                     f"{s['policy_evaluation']['repetitions_to_targets']}")
    if res.best is not None:
        lines.append(f"best: evaluation {res.best.index} (cost {res.best.cost:.4g}, targets met "
                     f"{res.best.targets_met})")
    lines.append("final weights:\n" + weights_text(res.final_weights))
    lines.append(f"results: {out / 'result.json'}, {out / 'evaluations.csv'}")
    return "\n".join(lines)


def run_demo(out: Path, *, layers: int = 4, edges: int | None = None, seed: int = 0,
             progress: Progress | None = None, env_id: str = DEFAULT_ENV_ID) -> TuningResult:
    """The ILC tuner with its defaults (``ILCConfig()``, the robust law) from the env's initial weights (identity Q
    and R; on v1 its initial pose); writes ``result.json`` and ``evaluations.csv``.

    On either env the law steps along log10(Q/R) with the sensitivity of its nominal sweep (run once per task,
    cached, its repetitions reported as offline; :mod:`agents.ilc.sweep`).
    """
    from agents.ilc import ILCConfig, ILCTuner

    env = gym.make(env_id, layers=layers, edges=edges)
    tuner = ILCTuner(ILCConfig())
    callback, close = (progress or _no_progress)(None, "ILC repetitions")
    try:
        res = tuner.run(env, callback=callback, seed=seed)
    finally:
        close()
        env.close()
    data = res.to_dict()
    data["env_id"] = env_id
    data["env"] = {"layers": layers, "edges": edges}
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "result.json", data)
    write_evaluations_csv(out / "evaluations.csv", res.evaluations, {"agent": res.agent})
    return res


def ship_demo_sweep(directory: Path, *, layers: int = 4, edges: int | None = None,
                    env_id: str = DEFAULT_ENV_ID) -> Any:
    """Run the nominal sweep of the demo's task afresh and write it into ``directory`` (the package's shipped sweeps
    are ``agents/ilc/shipped/``: :mod:`agents.ilc.sweep`); returns the :class:`~agents.ilc.sweep.NominalSweep`."""
    from agents.ilc import ILCConfig, ILCTuner
    from agents.ilc.sweep import ship

    env = gym.make(env_id, layers=layers, edges=edges)  # the env run_demo tunes: the same task, the same key
    try:
        task = ILCTuner(ILCConfig()).sweep_task(env)
    finally:
        env.close()
    return ship(directory, *task)


def demo_report(res: TuningResult, out: Path, *, layers: int = 4, edges: int | None = None,
                env_id: str = DEFAULT_ENV_ID) -> str:
    """What ``demo`` prints after its run."""
    s = res.summary
    met = s["converged_at_update"]
    start = "identity weights" if env_id == DEFAULT_ENV_ID else "identity Q and R at the env's initial pose weights"
    return "\n".join([
        f"{env_id} (layers={layers}, edges={edges}): the robust ILC law (log10(Q/R), the nominal sweep's "
        f"sensitivity) from {start}",
        "purpose: initial = identity weights, sensitivity = perturbation probe (counted), update = the law's step",
        kpi_table(res.evaluations),
        f"\n{s['n_sensitivity_runs']} sensitivity runs + {s['n_update_repetitions']} update repetitions "
        f"= {len(res.evaluations)} repetitions in all (offline, on the nominal plant before them: "
        f"{s.get('n_offline_repetitions', 0)} repetitions of the nominal sweep, "
        f"{sweep_origin(s)}); "
        + (f"all targets met after update {met} (evaluation {res.converged_at_evaluation})"
           if met is not None else f"targets NOT met (stop: {s['stop_reason']})"),
        "final (held) weights:\n" + weights_text(res.final_weights),
        f"results: {out / 'result.json'}",
    ])
