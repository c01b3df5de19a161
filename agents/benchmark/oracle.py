"""The oracle: the best weights of a grid at every repetition, chosen knowing the repetition's conditions.

The ceiling of every tuner that moves the same weights: tied Q and R, x = log10(Q/R), and on ``TetraWinding-v1``
the pose weights held at the env's initial ones. There the tied tuners also move the overall scale of Q and R
against those pose weights (the tied ILC and BO spaces have a Q scale and an R scale), so the oracle may cross its
grid of x with ``levels`` of that scale, ``log10 sqrt(Q R)`` (:func:`~agents.benchmark.calibration.tied_weights`;
a level of +1 weighs the pose terms a tenth as much): it then bounds the tuners of that two-dimensional space.
The other levels are run only where no x of the first level meets the spec (:func:`oracle_episodes`): that
keeps the bound exact at a fraction of the cross's cost. A setting whose Q or R lies outside the action's weight
bounds (``Q_BOUNDS``, ``R_BOUNDS`` of :mod:`winding_env.envs.weights`; e.g. x = 2 at level -2, Q = 0.1) is left
out (:func:`oracle_settings`): no tuner can hold it, and the env refuses it. Rows that leave the tied space (the
diagonal BO, a feedforward correction of the reference) are not bounded by it.
For each episode (scenario, held-out seed) the oracle draws the
schedule the episode's env draws at ``reset`` (:func:`~agents.benchmark.calibration.scenario_draw`), runs every
repetition's plant at every x of the grid (:func:`~agents.benchmark.grid.grid_results`), and keeps at each
repetition the x that :func:`oracle_choice` picks: one that meets every target if some does, else one that is no
scrap if some is, and among those the one whose worst error ``max_i e_i`` is smallest (the widest margin, or the
smallest miss). Its yield is then the fraction of the repetitions at which some x of the grid meets the spec, and
its scrap the fraction at which every x is scrap: both bounds, repetition by repetition, on every tuner that moves
the same weights. (Not the env's cost ``-reward``: with signed errors it is smallest for KPIs *at* their targets,
so it would prefer the part nearest the spec's edge, and could prefer a scrapped part to one that is not.)

Its episodes have the shape of every tuner's (:func:`oracle_episodes`; evaluations with purpose ``"oracle"``,
metrics by :func:`~agents.benchmark.metrics.episode_metrics`), so that the benchmark's table, the paired tests
and the regret read them as they read a tuner's. Its evaluations are *hypothetical*: it winds grid-size parts for
every real one, a count the benchmark reports apart (``hypothetical_repetitions``) and that is no tuner's cost;
it has no compute of its own per repetition (``tuner_ms_per_rep`` is None). Noise: see :mod:`.grid`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agents.benchmark.calibration import (  # the scenarios through the calibration
    Point,
    Scenario,
    in_bounds,
    scenario_draw,
)
from agents.benchmark.grid import GridResult, grid_results
from agents.benchmark.metrics import episode_metrics, is_scrap
from agents.records import EvaluationRecorder
from agents.runs.log import RunLog
from agents.runs.progress import BarFactory, no_bar
from winding_env.envs import weights as wmap
from winding_env.parallel import DEFAULT_ENV_ID

#: The oracle's name in results (the one :mod:`.report` measures the regret against).
ORACLE = "oracle"

#: The purpose of its evaluations.
PURPOSE = "oracle"


def oracle_settings(grid: Sequence[float], levels: Sequence[float]) -> list[list[int]]:
    """For each level, the indexes of the x of ``grid`` whose setting is within the weight bounds
    (:func:`~agents.benchmark.calibration.in_bounds`).

    Raises:
        ValueError: If no x of the first level is within them (the oracle would have nothing to choose from).
    """
    kept = [[j for j, x in enumerate(grid) if in_bounds(float(x), float(m))] for m in levels]
    if levels and not kept[0]:
        raise ValueError(f"no x of the grid {list(grid)} is within the weight bounds Q in {list(wmap.Q_BOUNDS)}, "
                         f"R in {list(wmap.R_BOUNDS)} at the oracle's first level {levels[0]:g}")
    return kept


def oracle_choice(candidates: Sequence[tuple[bool, bool, float]]) -> int:
    """The candidate the oracle picks among ``(targets_met, scrap, worst_error)`` triples (one per grid setting, in
    grid order; ``worst_error`` is ``max_i e_i``).

    One that meets every target if some does, else one that is no scrap if some is; among those the smallest worst
    error; ties: the first.

    Raises:
        ValueError: If there is no candidate.
    """
    if not candidates:
        raise ValueError("the oracle needs at least one candidate")
    return min(range(len(candidates)),
               key=lambda i: (not candidates[i][0], bool(candidates[i][1]), float(candidates[i][2]), i))


def candidate(result: GridResult) -> tuple[bool, bool, float]:
    """``(targets_met, scrap, worst_error)`` of a grid result (:func:`~agents.benchmark.metrics.is_scrap`)."""
    return (bool(result["info"]["targets_met"]), is_scrap({"e": result["obs"], "info": result["info"]}),
            max(float(v) for v in result["obs"]))


def oracle_evaluations(per_repetition: Sequence[Sequence[GridResult]], abrupt: Sequence[bool]
                       ) -> tuple[list[dict[str, Any]], list[int]]:
    """The oracle's evaluation dicts of one episode and the index of the x it chose at each repetition.

    Args:
        per_repetition: For each repetition of the episode, its plant's result at every grid x
            (``{"obs", "reward", "info"}`` of :func:`~agents.benchmark.grid.grid_results`).
        abrupt: For each repetition, whether an abrupt change took effect at it (its records say so, as the
            episode's env does, for the recovery metrics).

    Raises:
        ValueError: If the lengths differ or a repetition has no result.
    """
    if len(per_repetition) != len(abrupt):
        raise ValueError(f"{len(per_repetition)} repetitions but {len(abrupt)} change flags")
    recorder = EvaluationRecorder()
    chosen = []
    for rep, (results, change) in enumerate(zip(per_repetition, abrupt, strict=True)):
        j = oracle_choice([candidate(r) for r in results])
        pick = results[j]
        info = {**pick["info"], "abrupt_change": bool(change), "repetition": rep + 1}  # as in the episode
        recorder.record(PURPOSE, pick["obs"], float(pick["reward"]), info)
        chosen.append(j)
    return [ev.to_dict() for ev in recorder.evaluations], chosen


def oracle_episodes(scenarios: Sequence[Scenario], seeds: Sequence[int], episode_length: int,
                    env_kwargs: dict[str, Any], grid: Sequence[float], executor: Any, log_path: Path,
                    env_id: str = DEFAULT_ENV_ID, bar: BarFactory = no_bar, levels: Sequence[float] = (0.0,)
                    ) -> tuple[list[dict[str, Any]], int]:
    """The oracle's episode of every (scenario, seed), as the benchmark records a tuner's.

    Args:
        scenarios: The scenarios (each ``episode_length + 1`` repetitions long, as the episodes).
        seeds: The held-out seeds of the episodes.
        episode_length: Steps after each episode's reset.
        env_kwargs: The episodes' ``gym.make`` keywords besides the scenario (layers, edges, targets, ...).
        grid: The x = log10(Q/R) the oracle chooses from.
        levels: The overall scales ``log10 sqrt(Q R)`` it chooses from, crossed with ``grid`` (default: 0 alone, the
            tied weights of :func:`~agents.benchmark.calibration.tied_weights`). Every repetition runs at every x
            of the first level; the others run only at the repetitions where no x of the first level meets the
            spec. That is the full cross's yield and scrap, repetition by repetition (a repetition that some
            setting meets is neither missed nor scrap), at a fraction of its cost; where the first level meets, the
            choice among the settings that meet is made among its own.
        executor: Where the repetitions run.
        log_path: The log of its repetitions (a killed run resumes from it).
        env_id: The registered env.
        bar: The progress bar of its distinct repetitions.

    Returns:
        ``(episodes, hypothetical)``: the episode dicts (``tuner``, ``scenario``, ``seed``, ``metrics``,
        ``evaluations``, ``summary``: the grid, the x chosen at each repetition, and with more than one level the
        levels and the level chosen) in scenario-major, seed-minor
        order, and the distinct repetitions it took (hypothetical parts: no tuner's cost).
    """
    overrides = {"episode_length": episode_length}
    points: list[Point] = []
    episodes: list[tuple[str, int, list[bool]]] = []
    for scenario in scenarios:
        for seed in seeds:
            schedule, abrupt = scenario_draw(scenario, seed, overrides, env_id)
            points += [Point(scenario.name, seed, rep, cond, product) for rep, (cond, product) in enumerate(schedule)]
            episodes.append((scenario.name, seed, abrupt))
    levels = [float(m) for m in levels]
    if not levels or len(set(levels)) != len(levels):
        raise ValueError(f"the oracle needs at least one level and no level twice, got {levels}")
    header: dict[str, Any] = {"kind": "oracle", "env": env_kwargs, "grid": [float(x) for x in grid]}
    if levels != [0.0]:  # only then: the log of a one-level oracle stays as it was (its resumes too)
        header["levels"] = levels
    log = RunLog(log_path, header if env_id == DEFAULT_ENV_ID else {**header, "env_id": env_id})
    kept = oracle_settings(grid, levels)
    results, distinct = grid_results(points, [grid[j] for j in kept[0]], env_kwargs, executor, log, env_id, bar=bar,
                                      desc="oracle: every repetition at every grid x", levels=levels[:1])
    # which (level, x) each candidate of a point is; the other levels only where no x of the first meets
    settings = [[(0, j) for j in kept[0]] for _ in points]
    missed = [i for i, res in enumerate(results) if not any(r["info"]["targets_met"] for r in res)]
    for k in range(1, len(levels)):
        if not missed or not kept[k]:
            continue
        more, n_more = grid_results([points[i] for i in missed], [grid[j] for j in kept[k]], env_kwargs, executor,
                                    log, env_id, bar=bar, desc=f"oracle: level {levels[k]:g} where no x meets",
                                    levels=levels[k:k + 1])
        distinct += n_more
        for i, res in zip(missed, more, strict=True):
            results[i] = [*results[i], *res]
            settings[i] += [(k, j) for j in kept[k]]
    left_out = [[levels[k], float(x)] for k in range(len(levels)) for j, x in enumerate(grid) if j not in kept[k]]
    rmse_target = float(env_kwargs.get("rmse_target_mm", 1.0))
    max_target = float(env_kwargs.get("max_error_target_mm", 2.0))
    out = []
    start = 0
    for name, seed, abrupt in episodes:
        evaluations, chosen = oracle_evaluations(results[start:start + len(abrupt)], abrupt)
        picked = [settings[start + rep][j] for rep, j in enumerate(chosen)]
        counts = [len(settings[start + rep]) for rep in range(len(abrupt))]
        start += len(abrupt)
        metrics = episode_metrics(evaluations, rmse_target, max_target)
        summary: dict[str, Any] = {"grid": [float(x) for x in grid], "x": [float(grid[j]) for _, j in picked],
                                   "hypothetical_repetitions_per_repetition": len(kept[0])}
        if len(levels) > 1:
            summary |= {"levels": levels, "level": [levels[k] for k, _ in picked], "settings_per_repetition": counts}
        if left_out:  # only then: the summaries of runs within the bounds stay as they were
            summary["out_of_bounds"] = left_out
        out.append({"tuner": ORACLE, "scenario": name, "seed": seed, "metrics": metrics, "evaluations": evaluations,
                    "summary": summary, "wall_time_s": 0.0, "replayed": 0, "tuner_ms_per_rep": None})
    return out, distinct
