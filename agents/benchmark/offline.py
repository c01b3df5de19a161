"""The benchmark's offline work: what some tuners learn before the episodes, on the nominal plant.

Each job runs once per benchmark on seeds disjoint from the held-out ones (from
:data:`~agents.benchmark.protocol.OFFLINE_SEED` on), logs every repetition to its own
:class:`~agents.runs.log.RunLog` (a killed benchmark resumes it), and returns its result and its
cost in repetitions, which the benchmark reports next to the tuners that use it:

* :func:`nominal_best`: a sweep of tied weights over x = log10(Q/R) on the nominal plant; the
  setting of the nominal-best rule (:func:`~agents.benchmark.calibration.nominal_best_x`: the
  smallest RMSE among those that meet every target; the lowest RMSE overall if none does): the
  "fixed nominal-best" baseline; its result also carries the sweep's KPI-error sensitivity at that
  setting (:func:`sweep_sensitivity`), which ``ilc-safe`` starts from instead of probing real parts;
* :func:`bo_offline`: Bayesian optimisation on the nominal plant (the paper's Controller 1),
  its best evaluation's weights;
* :func:`warm_start`: what the adaptive BO tuners (``bo-tv``, ``bo-et``, ``bo-safe``) start from: the
  nominal-best weights and every evaluation of the sweep and of offline tied BO (the same logs: run
  beside ``fixed-nominal-best`` and ``bo-offline-tied``, nothing is simulated twice).
* :func:`ilc_sweep`: the robust ILC law's model, its nominal sweep of x = log10(Q/R)
  (:func:`agents.ilc.sweep.nominal_sweep`, 25 settings on the nominal plant, seed 1000, cached per task like the
  plans): what ``ilc-robust`` and ``ff-robust`` step on and start from. Its cost is its 25 repetitions whether
  this run ran them or found them in the cache: a repetition the cache saves is still one the row needed;
* :func:`fixed_robust`: the tied weights of a grid with the highest in-spec rate over the drift (every
  repetition of the benchmark's scenarios drawn with training seeds): the "fixed robust" baseline. A grid,
  not BO: in the one-dimensional tied space the rate is a step function of x, and the grid evaluates every
  sample point at every x once (see docs/benchmark.md).

Each takes the registered env id (``env_id``, default ``TetraWinding-v0``). On ``TetraWinding-v1`` the
sweep's tied weights hold the pose weights at the env's initial ones, and every weights dict it
returns carries them (``"pose"``); a log's header names the id unless it is v0's (v0 logs written
before the id existed still resume).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents.base import Callback
from agents.benchmark.calibration import (
    Scenario,
    initial_pose,
    nominal_best_x,
    points_of,
    preset_definition,
    tied_weights_dict,
)
from agents.benchmark.protocol import NOMINAL_BEST_GRID, OFFLINE_SEED
from agents.runs.log import RunLog
from agents.runs.progress import BarFactory, no_bar
from winding_env.parallel.jobs import DEFAULT_ENV_ID

logger = logging.getLogger(__name__)


def _nominal(env_kwargs: dict[str, Any]) -> dict[str, Any]:
    return {**env_kwargs, "scenario": "nominal"}


def _header(header: dict[str, Any], env_id: str) -> dict[str, Any]:
    return header if env_id == DEFAULT_ENV_ID else {**header, "env_id": env_id}


def nominal_best(
    env_kwargs: dict[str, Any],
    log_path: Path,
    executor: Executor,
    grid: Sequence[float] = NOMINAL_BEST_GRID,
    progress: Callable[[], object] | None = None,
    env_id: str = DEFAULT_ENV_ID,
    rows_out: list[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """Sweep tied weights on the nominal plant; the best setting's weights (module docstring).

    Args:
        env_kwargs: The env's keyword arguments (the scenario is set to ``nominal``).
        log_path: The sweep's run log.
        executor: Where the repetitions run.
        grid: The settings ``x``.
        progress: Called once per repetition.
        env_id: The registered env.
        rows_out: If given, extended with every setting's full row (``x``, ``obs``, ``reward`` when the log
            holds it, ``targets_met``, ``kpi``, ``weights``), in grid order.

    Returns:
        ``{"weights": {"Q", "R"[, "pose"]}, "x": x, "repetitions": len(grid), "rows": [...], "sensitivity":
        [[...]]}`` (:func:`sweep_sensitivity` at ``x``).
    """
    from winding_env.parallel import RepetitionJob, run_jobs, run_repetition_job

    kwargs = _nominal(env_kwargs)
    log = RunLog(log_path, _header({"kind": "nominal-best", "env": kwargs, "grid": list(grid)}, env_id))
    done = {r["x"]: r for r in log.evaluations()}
    todo = [x for x in grid if x not in done]
    pose = initial_pose(env_id, kwargs)  # v1: held at the env's initial pose; v0: None
    jobs = [RepetitionJob.from_weights_dict(kwargs, tied_weights_dict(x, pose), seed=OFFLINE_SEED, env_id=env_id)
            for x in todo]

    def keep(i: int, res: Any) -> None:
        row = {"type": "evaluation", "x": todo[i], "obs": res.obs, "reward": res.reward,
               "targets_met": bool(res.info["targets_met"]), "kpi": res.info["kpi"], "weights": res.info["weights"]}
        log.append(row)
        done[todo[i]] = row

    for _ in range(len(grid) - len(todo)):
        if progress is not None:
            progress()
    run_jobs(executor, run_repetition_job, jobs, progress=progress, on_result=keep)
    rows = [done[x] for x in grid]
    if rows_out is not None:
        rows_out.extend(rows)
    met = [r for r in rows if r["targets_met"]]
    x = nominal_best_x((r["x"], r["targets_met"], r["kpi"]["rmse_mm"]) for r in rows)
    best = done[x] if x is not None else min(rows, key=lambda r: (r["kpi"]["rmse_mm"], r["x"]))  # none meets
    return {"weights": best["weights"], "x": best["x"], "repetitions": len(grid),
            "met": [r["x"] for r in met], "rows": [{k: r[k] for k in ("x", "targets_met", "kpi")} for r in rows],
            "sensitivity": sweep_sensitivity([r["x"] for r in rows], [r["obs"] for r in rows], best["x"]).tolist()}


def sweep_sensitivity(xs: Sequence[float], errors: Sequence[Sequence[float]], x: float) -> np.ndarray:
    """de/dx at ``x`` from a sweep: the KPI-error vectors ``errors[i]`` measured at ``xs[i]`` (ascending).

    The central difference of the neighbours of ``x`` (one-sided at an end of the sweep): an ``(n_e, 1)``
    sensitivity matrix in the ratio space (one parameter, x = log10(Q/R)), what ``ilc-safe`` starts from.

    Raises:
        ValueError: If the sweep has fewer than two settings, is not ascending, its error vectors differ in
            length, or ``x`` is not one of its settings.
    """
    grid = [float(v) for v in xs]
    if len(grid) < 2 or len(errors) != len(grid) or any(b <= a for a, b in zip(grid, grid[1:], strict=False)):
        raise ValueError(f"a sensitivity needs two or more ascending settings with one error vector each, got "
                         f"{len(grid)} settings and {len(errors)} vectors")
    e = [np.asarray(v, dtype=np.float64) for v in errors]
    if len({v.shape for v in e}) != 1 or e[0].ndim != 1:
        raise ValueError("the sweep's error vectors differ in length")
    if float(x) not in grid:
        raise ValueError(f"x = {x} is not a setting of the sweep ({grid})")
    i = grid.index(float(x))
    lo, hi = max(i - 1, 0), min(i + 1, len(grid) - 1)
    return ((e[hi] - e[lo]) / (grid[hi] - grid[lo])).reshape(-1, 1)


def ilc_sweep(env_kwargs: dict[str, Any], env_id: str = DEFAULT_ENV_ID,
              grid: Sequence[float] | None = None) -> dict[str, Any]:
    """The robust ILC law's nominal sweep of the task (:func:`agents.ilc.sweep.nominal_sweep`): from the cache, else
    run here (on an env of this process) and cached.

    The task is what an episode's env rebuilds it from (``env.spec``: the id's registered keywords and
    ``env_kwargs``), the pose the env's initial one (v1), so that the sweep is the one the tuner would run itself;
    ``grid`` its settings (None: :data:`agents.ilc.sweep.SWEEP_GRID`, the law's).

    Returns:
        ``{"sweep": NominalSweep.to_dict(), "repetitions": n}``: its repetitions (25 on the law's grid), wherever
        they were run (a resumed or a cached run reports the same).
    """
    from agents.ilc.sweep import SWEEP_GRID, nominal_sweep
    from winding_env import version_kwargs

    kwargs = {**version_kwargs(env_id), **env_kwargs}
    sweep = nominal_sweep(env_id, kwargs, initial_pose(env_id, env_kwargs), SWEEP_GRID if grid is None else grid)
    return {"sweep": sweep.to_dict(), "repetitions": sweep.repetitions}


def bo_offline(
    env_kwargs: dict[str, Any],
    log_path: Path,
    param: str,
    budget: int,
    callback: Callback | None = None,
    env_id: str = DEFAULT_ENV_ID,
    evaluations_out: list[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """Bayesian optimisation on the nominal plant; its best evaluation's weights.

    ``evaluations_out``, if given, is extended with every evaluation (``Evaluation.to_dict()``).

    Returns:
        ``{"weights": {"Q", "R"[, "pose"]}, "repetitions": budget, "best_evaluation": index, "met": bool}``.
    """
    from agents.bo import BOConfig, BOTuner

    kwargs = _nominal(env_kwargs)
    cfg = BOConfig(param=param)
    log = RunLog(log_path, _header({"kind": "bo-offline", "env": kwargs, "config": cfg.__dict__, "budget": budget,
                                    "seed": OFFLINE_SEED}, env_id))
    env = gym.make(env_id, **kwargs)
    try:
        res = BOTuner(cfg).run(env, budget=budget, seed=OFFLINE_SEED, log=log, callback=callback)
    finally:
        env.close()
    assert res.best is not None
    if evaluations_out is not None:
        evaluations_out.extend(ev.to_dict() for ev in res.evaluations)
    return {"weights": res.best.weights, "repetitions": len(res.evaluations), "best_evaluation": res.best.index,
            "met": res.best.targets_met, "first_met": res.converged_at_evaluation}


def warm_start(sweep: dict[str, Any], sweep_rows: Sequence[dict[str, Any]], bo: dict[str, Any],
               bo_evaluations: Sequence[dict[str, Any]],
               reward_weights: Sequence[float] | None = None) -> dict[str, Any]:
    """The adaptive BO tuners' warm start: the nominal-best weights and the offline evaluations.

    Args:
        sweep: :func:`nominal_best`'s result.
        sweep_rows: Its full rows (``rows_out``).
        bo: :func:`bo_offline`'s result (tied).
        bo_evaluations: Its evaluations (``evaluations_out``).
        reward_weights: The env's reward weights, for sweep rows logged before the sweep kept the reward
            (their reward is then ``-sum_i w_i e_i^2``; None: every weight 1).

    Returns:
        ``{"weights", "x", "evaluations": [{"weights", "obs", "reward", "targets_met"}],
        "repetitions": sweep + BO}``.
    """
    evaluations = []
    for row in sweep_rows:
        e = np.asarray(row["obs"], dtype=np.float64)
        w = np.ones(e.size) if reward_weights is None else np.asarray(reward_weights, dtype=np.float64)
        reward = float(row["reward"]) if row.get("reward") is not None else -float(np.sum(w * e**2))
        evaluations.append({"weights": row["weights"], "obs": [float(v) for v in e], "reward": reward,
                            "targets_met": bool(row["targets_met"])})
    for ev in bo_evaluations:
        evaluations.append({"weights": ev["weights"], "obs": [float(v) for v in ev["e"]], "reward": float(ev["reward"]),
                            "targets_met": bool(ev["targets_met"])})
    return {"weights": sweep["weights"], "x": sweep["x"], "evaluations": evaluations,
            "repetitions": int(sweep["repetitions"]) + int(bo["repetitions"])}


def robust_choice(rates: Sequence[float], scraps: Sequence[float], worst: Sequence[float]) -> int:
    """The index of the grid x with the highest in-spec rate; ties: the lowest scrap rate, then the smallest mean
    worst error (``max_i e_i``), then the first.

    Raises:
        ValueError: If there is no x, or the lists differ in length.
    """
    if not rates or not len(rates) == len(scraps) == len(worst):
        raise ValueError(f"need a rate, a scrap rate and a worst error per x, got {len(rates)}, {len(scraps)} and "
                         f"{len(worst)}")
    return min(range(len(rates)), key=lambda j: (-float(rates[j]), float(scraps[j]), float(worst[j]), j))


def fixed_robust(
    env_kwargs: dict[str, Any],
    scenarios: Sequence[Scenario],
    episode_length: int,
    log_path: Path,
    executor: Executor,
    grid: Sequence[float] = NOMINAL_BEST_GRID,
    n_seeds: int = 3,
    bar: BarFactory = no_bar,
    env_id: str = DEFAULT_ENV_ID,
) -> dict[str, Any]:
    """The robust fixed weights: the tied x of ``grid`` with the highest expected in-spec rate over the drift.

    The drift is a fixed sample: every repetition of each scenario's schedule (``episode_length + 1`` of them, as
    in an episode) drawn with the training seeds ``OFFLINE_SEED .. OFFLINE_SEED + n_seeds - 1`` (never a held-out
    seed). Every (repetition, x) is one repetition (:func:`~agents.benchmark.grid.grid_results`); the rate of an
    x is the fraction of the sample at which it meets every target (ties: :func:`robust_choice`: the lower scrap
    rate, then the smaller mean worst error). On
    ``TetraWinding-v1`` the pose weights are held at the env's initial ones.

    Returns:
        ``{"weights": {"Q", "R"[, "pose"]}, "x", "rate", "rates", "scrap_rates", "mean_worst_errors" (per x),
        "grid", "seeds", "scenarios", "points", "repetitions", "at_grid_edge"}``: ``repetitions`` the distinct
        repetitions run (the offline cost); ``at_grid_edge`` whether the x is the grid's smallest or largest (the
        best fixed weights may lie past it: logged as a warning).

    Raises:
        ValueError: If ``n_seeds < 1`` or ``grid`` or ``scenarios`` is empty.
    """
    from agents.benchmark.grid import grid_results
    from agents.benchmark.metrics import is_scrap

    if n_seeds < 1 or not scenarios:
        raise ValueError(f"fixed-robust needs at least one training seed and one scenario, got {n_seeds} seed(s) "
                         f"and {len(scenarios)} scenario(s)")
    seeds = list(range(OFFLINE_SEED, OFFLINE_SEED + n_seeds))
    overrides = {"episode_length": episode_length}
    points = [p for sc in scenarios for p in points_of(sc, seeds, None, overrides, None, env_id)]
    log = RunLog(log_path, _header({"kind": "fixed-robust", "env": env_kwargs, "grid": [float(x) for x in grid]},
                                   env_id))
    results, distinct = grid_results(points, grid, env_kwargs, executor, log, env_id, bar=bar,
                                      desc="offline: fixed-robust grid over the training seeds' drift")
    n = len(results)
    rates = [sum(bool(row[j]["info"]["targets_met"]) for row in results) / n for j in range(len(grid))]
    scraps = [sum(is_scrap({"e": row[j]["obs"], "info": row[j]["info"]}) for row in results) / n
              for j in range(len(grid))]
    worst = [sum(max(float(v) for v in row[j]["obs"]) for row in results) / n for j in range(len(grid))]
    best = robust_choice(rates, scraps, worst)
    x = float(grid[best])
    at_edge = len(grid) > 1 and x in (min(grid), max(grid))
    if at_edge:
        logger.warning("fixed-robust: x = %g, an end of the grid, has the highest in-spec rate (%.3f); the best "
                       "fixed weights may lie past it: widen --grid", x, rates[best])
    return {"weights": tied_weights_dict(x, initial_pose(env_id, env_kwargs)), "x": x, "rate": rates[best],
            "rates": rates, "scrap_rates": scraps, "mean_worst_errors": worst, "grid": [float(g) for g in grid],
            "seeds": seeds, "scenarios": [sc.name for sc in scenarios], "points": len(points), "repetitions": distinct,
            "at_grid_edge": at_edge}


#: The scenario the benchmark's RL policy trains on by default: ``random``, domain randomisation.
RL_SCENARIO = "random"


def rl_config(env_id: str = DEFAULT_ENV_ID, start: dict[str, Any] | None = None) -> Any:
    """The benchmark's RL configuration on ``env_id`` (an :class:`agents.rl.RLConfig`).

    The policy acts at every repetition of an episode (``stop_on_targets=False``). On ``TetraWinding-v0`` the
    rest are :class:`~agents.rl.RLConfig`'s defaults (the reward ``cost``, sessions from the identity weights), as
    in the v0 pages. On other ids the policy is trained on the reward ``worst`` (positive exactly when every
    target is met, higher with more margin: what the table counts, unlike the cost, whose optimum sits on the
    edge of the spec), and every session starts from ``start`` (the nominal-best sweep's weights, as the other
    adaptive rows on v1 do), when given.
    """
    from agents.rl import RLConfig

    if env_id == DEFAULT_ENV_ID:
        return RLConfig(stop_on_targets=False)
    return RLConfig(stop_on_targets=False, reward="worst", initial_weights=start)


def rl_expected(env_id: str, env_kwargs: dict[str, Any], param: str) -> dict[str, Any]:
    """The record (:mod:`agents.rl.record`) a ``param`` policy must have to run on ``gym.make(env_id,
    **env_kwargs)``: the env id, the task, the policy's observation and action lengths, the held pose weights.
    (The held pose is the env's initial one: a policy whose sessions start from other pose weights holds those.)"""
    from agents.benchmark.calibration import env_record

    rec = env_record(env_id, {k: v for k, v in env_kwargs.items() if k not in ("scenario", "episode_length")})
    n_a = rec["n_actions"] if param == "diag" else 2
    return {"env_id": env_id, "task": rec["task"], "observation": rec["n_errors"] + n_a, "action": n_a,
            "held_pose": None if param == "diag" else rec["initial_pose"]}


def rl_model(path: str | Path, env_id: str, env_kwargs: dict[str, Any], row: bool = False) -> dict[str, Any]:
    """A saved policy checked against the run: what the benchmark's offline results hold for it.

    Args:
        path: The model's ``.zip``.
        env_id: The run's env.
        env_kwargs: The run's env keywords (``layers``, ``edges``).
        row: The policy stands for the benchmark's ``rl`` row (``--tuners rl --model``): its action space, reward
            and start must be :func:`rl_config`'s too (otherwise: any policy that fits the env, ``rl-model``).

    Returns:
        ``{"model", "repetitions" (its offline work: training and the sweep it started from), "config",
        "train_seeds", "training_time_s", "scenario", "scenario_changed" (the preset it trained on is defined
        otherwise now: logged as a warning), "reused": True}``.

    Raises:
        ValueError: If the file is no saved policy, or it was trained for another env id, task or action space
            (:func:`agents.rl.record.check_fits`), or (``row``) with another configuration than the benchmark's.
    """
    import zipfile

    from agents.rl import RLConfig, read_model_metadata
    from agents.rl.record import check_fits

    try:
        meta = read_model_metadata(path)
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{path} is not a policy saved by the RL tuner ({exc})") from exc
    if meta is None:
        raise ValueError(f"{path} has no record of its training (not saved by the RL tuner): train it again")
    saved = RLConfig.from_dict(meta["config"])
    expected = rl_expected(env_id, env_kwargs, saved.param)
    start = saved.initial_weights
    if start is not None and "pose" in start and expected["held_pose"] is not None:
        expected["held_pose"] = [float(w) for w in start["pose"]]  # its sessions start from, and hold, these
    check_fits(meta.get("env"), expected, f"at {path}")
    if row:
        want, warm = rl_config(env_id), env_id != DEFAULT_ENV_ID

        def text(param: str, reward: str, warm_start: bool) -> str:
            return f"{param} actions, reward {reward}, sessions from the {'nominal-best' if warm_start else 'identity'}"

        if (saved.param, saved.reward, start is not None) != (want.param, want.reward, warm):
            raise ValueError(f"the policy at {path} has {text(saved.param, saved.reward, start is not None)} "
                             f"weights; the benchmark's rl row on {env_id} has {text(want.param, want.reward, warm)} "
                             "weights (leave rl out of --tuners to run it as the row rl-model)")
    record = meta.get("env") or {}
    name, definition = record.get("scenario"), record.get("scenario_definition")
    try:
        changed = definition is not None and preset_definition(str(name), env_id, env_kwargs) != definition
    except ValueError:  # trained on a scenario that is no preset
        changed = False
    if changed:
        logger.warning("the policy at %s was trained on the preset %s as it was defined then; its definition has "
                       "changed since (train it again to train on the preset as it is now)", path, name)
    return {"model": str(path), "repetitions": int(meta.get("offline_repetitions", meta["n_training_evaluations"])),
            "config": meta["config"], "train_seeds": list(meta["train_seeds"]),
            "training_time_s": meta.get("training_time_s"), "scenario": name, "scenario_changed": changed,
            "reused": True}


def rl_offline(
    env_kwargs: dict[str, Any],
    out_dir: Path,
    budget: int,
    callback: Callback | None = None,
    env_id: str = DEFAULT_ENV_ID,
    scenario: str = RL_SCENARIO,
    start: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Train the RL policy on ``scenario`` (default ``random``: domain randomisation) on training seeds (from 1000
    on), checkpointed into ``out_dir/rl`` (a killed benchmark resumes the training).

    Args:
        env_kwargs: The env's keyword arguments (the scenario is set to ``scenario``).
        out_dir: The run's offline directory.
        budget: Training repetitions.
        callback: Called after every training repetition.
        env_id: The registered env.
        scenario: A preset of :data:`winding_env.scenarios.PRESETS` to train on.
        start: The nominal-best sweep's result (:func:`nominal_best`): on ids other than v0 every session starts
            from its weights (:func:`rl_config`), and its repetitions count in the policy's offline work.

    Returns:
        ``{"model": path, "repetitions": n (training and, with ``start``, the sweep), "training_repetitions",
        "training_time_s", "config": {...}, "train_seeds": [...], "scenario"}``.
    """
    from agents.rl import RLTuner

    warm = start is not None and env_id != DEFAULT_ENV_ID
    cfg = rl_config(env_id, start["weights"] if warm and start is not None else None)
    env = gym.make(env_id, **{**env_kwargs, "scenario": scenario})
    try:
        tuner = RLTuner(cfg)
        tuner.extra_offline_repetitions = int(start["repetitions"]) if warm and start is not None else 0
        seeds = list(range(OFFLINE_SEED, OFFLINE_SEED + budget))
        # checkpointed: a killed benchmark resumes the training (resume=True starts afresh when there is none)
        res = tuner.learn(env, budget=budget, seed=OFFLINE_SEED, train_seeds=seeds, callback=callback,
                          checkpoint_dir=out_dir / "rl", checkpoint_every=50, resume=True)
        path = tuner.save(out_dir / "rl" / "model.zip")
    finally:
        env.close()
    return {"model": str(path), "repetitions": len(res.evaluations) + tuner.extra_offline_repetitions,
            "training_repetitions": len(res.evaluations), "training_time_s": res.wall_time_s,
            "config": tuner.config_dict(), "train_seeds": seeds, "scenario": scenario}
