"""A grid of tied weights at many plants, each (plant, setting) one repetition: what the oracle and the robust
fixed baseline read.

A plant is a :class:`~agents.benchmark.calibration.Point` (a scenario's repetition under one seed); a setting is
x = log10(Q/R) of the tied weights (:func:`~agents.benchmark.calibration.tied_weights`; on ``TetraWinding-v1``
at the env's initial pose weights). :func:`grid_results` runs every distinct (plant, x) once on an executor
(:func:`~agents.benchmark.calibration.distinct_jobs`: the machinery of the calibration) and returns, per plant
and x, what the repetition returned (its error vector, reward and info). Each distinct repetition is appended to a
:class:`~agents.runs.log.RunLog` as it completes, so a killed run resumes without running it again.

Each repetition runs on a fresh env of the point's conditions and product under the nominal scenario, reset with
the point's seed: on a plant without measurement noise it is the repetition the episode's env runs at that
point (to rounding: a tuner's weights pass through the action map, which can change their last bit); with noise
(``joint_noise_std > 0``) the noise is drawn anew.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from agents.base import jsonable
from agents.benchmark.calibration import Point, distinct_jobs, tied_setting
from agents.runs.log import RunLog
from agents.runs.progress import BarFactory, no_bar
from winding_env.parallel import DEFAULT_ENV_ID, RepetitionJob, env_key, run_jobs, run_repetition_job

#: What :func:`grid_results` keeps of a repetition: ``{"obs": e, "reward": r, "info": info}``.
GridResult = dict[str, Any]


def job_key(job: RepetitionJob) -> str:
    """The key of a repetition in the log: its env, weights and seed (canonical JSON)."""
    return env_key({"env_id": job.env_id, "env": job.env_kwargs, "q": job.q, "r": job.r, "pose": job.pose,
                    "seed": job.seed})


def grid_results(points: Sequence[Point], grid: Sequence[float], base: dict[str, Any], executor: Any, log: RunLog,
                 env_id: str = DEFAULT_ENV_ID, bar: BarFactory = no_bar, desc: str = "grid repetitions",
                 levels: Sequence[float] = (0.0,)) -> tuple[list[list[GridResult]], int]:
    """Every point at every x of ``grid`` (at every level of ``levels``): one repetition each, identical ones run
    once and logged.

    Args:
        points: The plants.
        grid: The x = log10(Q/R) of the tied settings.
        levels: The overall scales ``log10 sqrt(Q R)`` of the tied settings
            (:func:`~agents.benchmark.calibration.tied_weights`): the settings are every x at the first level,
            then every x at the next, and so on.
        base: ``gym.make`` keywords every repetition shares (layers, edges, ...).
        executor: Where the repetitions run.
        log: Where each distinct repetition is appended as it completes (the ones it holds are not run again).
        env_id: The registered env of every repetition.
        bar: The progress bar of the distinct repetitions (those of the log count at once).
        desc: Its name.

    Returns:
        ``(results, distinct)``: ``results[i][k]`` is point ``i`` at setting ``k``, that is at
        ``grid[k % len(grid)]`` and ``levels[k // len(grid)]`` (``{"obs", "reward", "info"}``), ``distinct`` the
        repetitions it took (the log's ones included).

    Raises:
        ValueError: If ``grid`` or ``levels`` is empty.
    """
    if not grid:
        raise ValueError("a grid needs at least one x = log10(Q/R)")
    if not levels:
        raise ValueError("a grid needs at least one level")
    settings = [tied_setting(x, level) for level in levels for x in grid]
    jobs, keys = distinct_jobs(points, settings, base, env_id)
    done = {r["key"]: {k: r[k] for k in ("obs", "reward", "info")} for r in log.evaluations()}
    names = [job_key(job) for job in jobs]
    todo = [i for i, name in enumerate(names) if name not in done]

    def keep(i: int, res: Any) -> None:
        log.append({"type": "evaluation", "key": names[todo[i]], "obs": [float(v) for v in res.obs],
                    "reward": float(res.reward), "info": jsonable(res.info)})
        record = log.records[-1]  # as read back: a resumed run sees the same
        done[names[todo[i]]] = {k: record[k] for k in ("obs", "reward", "info")}

    with bar(total=len(jobs), desc=desc, unit="rep") as progress:
        progress.update(len(jobs) - len(todo))
        run_jobs(executor, run_repetition_job, [jobs[i] for i in todo], progress=progress.update, on_result=keep)
    n = len(settings)
    results = [[done[names[keys[p * n + j]]] for j in range(n)] for p in range(len(points))]
    return results, len(jobs)
