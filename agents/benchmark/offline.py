"""The benchmark's offline work: what some tuners learn before the episodes, on the nominal plant.

Each job runs once per benchmark on seeds disjoint from the held-out ones (from
:data:`~agents.benchmark.protocol.OFFLINE_SEED` on), logs every repetition to its own
:class:`~agents.runlog.RunLog` (a killed benchmark resumes it), and returns its result and its
cost in repetitions, which the benchmark reports next to the tuners that use it:

* :func:`nominal_best`: a sweep of tied weights over x = log10(Q/R) on the nominal plant; the
  setting of the nominal-best rule (:func:`~agents.benchmark.calibration.nominal_best_x`: the
  smallest RMSE among those that meet every target; the lowest RMSE overall if none does): the
  "fixed nominal-best" baseline;
* :func:`bo_offline`: Bayesian optimisation on the nominal plant (the paper's Controller 1),
  its best evaluation's weights;
* :func:`warm_start`: what the adaptive BO tuners (``bo-tv``, ``bo-et``, ``bo-safe``) start from: the
  nominal-best weights and every evaluation of the sweep and of offline tied BO (the same logs: run
  beside ``fixed-nominal-best`` and ``bo-offline-tied``, nothing is simulated twice).

Each takes the registered env id (``env_id``, default ``TetraWinding-v0``). On ``TetraWinding-v1`` the
sweep's tied weights hold the pose weights at the env's initial ones, and every weights dict it
returns carries them (``"pose"``); a log's header names the id unless it is v0's (v0 logs written
before the id existed still resume).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents.base import Callback
from agents.benchmark.calibration import initial_pose, nominal_best_x, tied_weights_dict
from agents.benchmark.protocol import NOMINAL_BEST_GRID, OFFLINE_SEED
from agents.runlog import RunLog
from winding_env.parallel.jobs import DEFAULT_ENV_ID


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
        ``{"weights": {"Q", "R"[, "pose"]}, "x": x, "repetitions": len(grid), "rows": [...]}``.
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
            "met": [r["x"] for r in met], "rows": [{k: r[k] for k in ("x", "targets_met", "kpi")} for r in rows]}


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


def rl_offline(
    env_kwargs: dict[str, Any],
    out_dir: Path,
    budget: int,
    callback: Callback | None = None,
    env_id: str = DEFAULT_ENV_ID,
) -> dict[str, Any]:
    """Train the RL policy with domain randomisation (scenario ``random``) on training seeds (from 1000 on).

    Returns:
        ``{"model": path, "repetitions": n, "config": {...}, "train_seeds": [...]}``.
    """
    from dataclasses import asdict

    from agents.rl import RLConfig, RLTuner

    cfg = RLConfig(stop_on_targets=False)
    env = gym.make(env_id, **{**env_kwargs, "scenario": "random"})
    try:
        tuner = RLTuner(cfg)
        seeds = list(range(OFFLINE_SEED, OFFLINE_SEED + budget))
        # checkpointed: a killed benchmark resumes the training (resume=True starts afresh when there is none)
        res = tuner.learn(env, budget=budget, seed=OFFLINE_SEED, train_seeds=seeds, callback=callback,
                          checkpoint_dir=out_dir / "rl", checkpoint_every=50, resume=True)
        path = tuner.save(out_dir / "rl" / "model.zip")
    finally:
        env.close()
    return {"model": str(path), "repetitions": len(res.evaluations), "config": asdict(cfg), "train_seeds": seeds}
