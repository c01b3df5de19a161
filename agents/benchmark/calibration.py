"""Tied weights over plant conditions: the schedules an episode draws, their repetitions, and the calibration.

With tied weights ``diag(Q) = 10^(x/2) I3`` and ``diag(R) = 10^(-x/2) I6`` (:func:`tied_weights`) the
KPIs depend on ``x = log10(Q/R)`` only, so a sweep over x is a one-dimensional picture of a plant. On
``TetraWinding-v1`` the pose weights ``[w_axis, w_posture]`` are held at the env's initial ones
(:func:`initial_pose`: (0.1, 1.0)), as the tied tuners hold them, and every weights dict carries them
(``"pose"``); there the KPIs depend on x at that pose.

* :func:`scenario_schedule` is the schedule of conditions and products that ``env.reset(seed=...)``
  draws for a scenario, and :func:`points_of` its repetitions as :class:`Point` (one plant each);
  :func:`resolve_scenarios` reads presets by name beside user-defined scenarios (refusing a name twice)
  and :func:`check_schedule` draws a scenario's schedules before anything runs (the benchmark uses both).
* :func:`evaluate` runs every (point, setting) as one repetition on an executor (identical ones
  once; :func:`timed_repetition` is what the workers run) and returns one row of KPIs each.
* :func:`calibration` reads rows of the nominal scenario and of drifting ones: per scenario and x
  the worst RMSE/max error, how many repetitions meet every target, and where the *nominal-best*
  weights miss; :func:`calibration_markdown` writes it as Markdown.
* :func:`nominal_best_x` is the nominal-best rule, shared with the benchmark's offline sweep
  (:func:`agents.benchmark.offline.nominal_best`): the smallest RMSE among the x that meet every
  target at the nominal plant (ties: the smallest x).

``python scripts/landscape.py --calibrate`` (:mod:`agents.readings.landscape`) is the command line.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

from gymnasium.utils import seeding

from agents.runs.progress import BarFactory, Echo, log_line, no_bar
from winding_env import version_kwargs
from winding_env.conditions import Conditions
from winding_env.envs.config import checked_weights, config_from_kwargs
from winding_env.kpi import CLEARANCE_KPIS, WINDING_KPIS
from winding_env.parallel import (
    DEFAULT_ENV_ID,
    RepetitionJob,
    RepetitionResult,
    env_key,
    run_jobs,
    run_repetition_job,
)
from winding_env.scenarios import PRESETS, Scenario, get_scenario

#: KPIs of a row, in table order.
COLUMNS = ["rmse_mm", "max_error_mm", "mean_error_mm", "rms_du", "sat_ratio", "control_effort",
           "solve_time_ms_mean", "solve_time_ms_median", "solve_time_ms_p99", "solver_failures", "n_steps",
           *WINDING_KPIS, *CLEARANCE_KPIS]
#: The plant conditions, in the order of :class:`~winding_env.conditions.Conditions`.
CONDITION_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(Conditions))
#: The presets whose conditions change within an episode: the calibration's default scenarios.
DRIFTING = ("wear", "spool", "tension", "random", "shift", "changeover")

#: A weight setting: (diag Q value, diag R value, x = log10(Q/R) if tied else None).
Setting = tuple[float, float, float | None]


def tied_weights(x: float, level: float = 0.0) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """diag(Q) and diag(R) of the tied setting ``x = log10(Q/R)``: ``Q = 10^(x/2 + level)``,
    ``R = 10^(-x/2 + level)``. ``level = log10 sqrt(Q R)`` is the overall scale of the tracking cost: the KPIs
    do not depend on it on v0 (the NMPC's minimiser is scale invariant), but on v1 it weighs the tracking against
    the pose terms, which are absolute (a level of +1 is the pose weights divided by 10)."""
    return (10 ** (x / 2 + level),) * 3, (10 ** (-x / 2 + level),) * 6


def in_bounds(x: float, level: float = 0.0) -> bool:
    """Whether the env accepts the tied setting ``x`` at ``level`` (:func:`tied_weights`): its Q and R pass the env's
    own check of the action's weight bounds (:func:`winding_env.envs.config.checked_weights`)."""
    try:
        checked_weights(*tied_weights(x, level))
    except ValueError:
        return False
    return True


def initial_pose(env_id: str, env_kwargs: Mapping[str, Any] | None = None) -> tuple[float, float] | None:
    """The pose weights ``(w_axis, w_posture)`` of ``gym.make(env_id, **env_kwargs)``'s first repetition.

    None when that env has no pose weights in its action (``TetraWinding-v0``). Builds no env.

    Raises:
        ValueError: On an unknown id or keywords the env refuses.
    """
    config = config_from_kwargs(**{**version_kwargs(env_id), **dict(env_kwargs or {})})
    pose = config.initial_weights().get("pose")
    return None if pose is None else (float(pose[0]), float(pose[1]))


def preset_definition(name: str, env_id: str = DEFAULT_ENV_ID, env_kwargs: Mapping[str, Any] | None = None
                      ) -> dict[str, Any]:
    """The definition of the scenario preset ``name`` as it is now (``Scenario.to_dict``), in the table
    ``gym.make(env_id, **env_kwargs)`` reads (:func:`env_presets`).

    Raises:
        ValueError: If ``name`` is no preset.
    """
    if name not in PRESETS:
        raise ValueError(f"no scenario preset {name!r}; the presets: {', '.join(PRESETS)}")
    return get_scenario(name, env_presets(env_id, env_kwargs)).to_dict()


def env_record(env_id: str, env_kwargs: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """What ``gym.make(env_id, **env_kwargs)`` is, as a trained RL policy records it (:mod:`agents.rl.record`):
    ``{"env_id", "task": {"edge_length", "core_center", "tcp_speed", "layers", "edges"}, "n_errors", "n_actions",
    "initial_pose"}`` (the task of the base product). Builds no env.

    Raises:
        ValueError: On an unknown id or keywords the env refuses.
    """
    config = config_from_kwargs(**{**version_kwargs(env_id), **dict(env_kwargs or {})})
    task = config.task
    pose = config.initial_weights().get("pose")
    return {"env_id": env_id,
            "task": {"edge_length": float(config.product.edge_length),
                     "core_center": [float(c) for c in config.product.core_center],
                     "tcp_speed": float(config.product.tcp_speed), "layers": int(task.layers),
                     "edges": None if task.edges is None else int(task.edges)},
            "n_errors": int(config.n_errors), "n_actions": 11 if config.pose_action else 9,
            "initial_pose": None if pose is None else [float(w) for w in pose]}


def tied_weights_dict(x: float, pose: Sequence[float] | None = None) -> dict[str, list[float]]:
    """The weights dict of the tied setting ``x``: ``{"Q", "R"}``, and ``"pose"`` when ``pose`` is given (v1)."""
    q, r = tied_weights(x)
    weights = {"Q": list(q), "R": list(r)}
    if pose is not None:
        weights["pose"] = [float(w) for w in pose]
    return weights


def tied_setting(x: float, level: float = 0.0) -> Setting:
    """The tied setting ``x`` at ``level`` (:func:`tied_weights`) as a :data:`Setting`."""
    return 10 ** (x / 2 + level), 10 ** (-x / 2 + level), x


def nominal_best_x(sweep: Iterable[tuple[float, bool, float]]) -> float | None:
    """The nominal-best x of a sweep given as ``(x, targets_met, rmse_mm)``: the smallest RMSE among the x that
    meet every target (ties: the smallest x); None if none does."""
    best = min(((rmse, x) for x, met, rmse in sweep if met), default=None)
    return None if best is None else best[1]


# ---------------------------------------------------------------------------------------------- conditions
@dataclass(frozen=True)
class Point:
    """One repetition's plant: the scenario, seed and repetition it comes from, its conditions and product."""

    scenario: str
    seed: int
    repetition: int
    conditions: Conditions
    product: str


def scenario_schedule(scenario: Scenario, seed: int, overrides: dict[str, Any],
                      env_id: str = DEFAULT_ENV_ID) -> list[tuple[Conditions, str]]:
    """The schedule ``env.reset(seed=seed)`` of ``env_id`` draws for ``scenario`` (its base replaced by ``overrides``).

    Raises:
        ValueError: If an override is refused (as ``gym.make`` would refuse it).
    """
    return scenario_draw(scenario, seed, overrides, env_id)[0]


def scenario_draw(scenario: Scenario, seed: int, overrides: dict[str, Any], env_id: str = DEFAULT_ENV_ID
                  ) -> tuple[list[tuple[Conditions, str]], list[bool]]:
    """:func:`scenario_schedule`, and for each repetition whether an abrupt change took effect at it (as
    ``info["abrupt_change"]`` of the episode says).

    Raises:
        ValueError: If an override is refused (as ``gym.make`` would refuse it).
    """
    # validates the overrides as gym.make(env_id) does
    config = config_from_kwargs(**{**version_kwargs(env_id), "scenario": scenario, **overrides})
    rng, _ = seeding.np_random(seed)
    return config.scenario.draw(rng, config.episode_steps + 1)


def env_presets(env_id: str = DEFAULT_ENV_ID, env_kwargs: Mapping[str, Any] | None = None) -> str:
    """The preset table (:data:`winding_env.scenarios.PRESET_TABLES`) ``gym.make(env_id, **env_kwargs)`` reads a
    scenario name from: its ``presets`` keyword, else its version's (``"v1"`` on ``TetraWinding-v1``), else
    ``"v0"``."""
    return str({**version_kwargs(env_id), **dict(env_kwargs or {})}.get("presets", "v0"))


def resolve_scenarios(scenarios: Sequence[str | Scenario | Mapping[str, Any]], env_id: str = DEFAULT_ENV_ID,
                      env_kwargs: Mapping[str, Any] | None = None
                      ) -> tuple[list[Scenario], dict[str, dict[str, Any]]]:
    """Presets by name (from the table ``gym.make(env_id, **env_kwargs)`` reads, :func:`env_presets`) and
    user-defined scenarios (a :class:`Scenario` or its dict form), and the definitions of the user-defined ones
    (:meth:`Scenario.to_dict`), by name.

    Raises:
        ValueError: On an unknown preset, a user-defined scenario under a preset's name, or a name given twice.
    """
    resolved: list[Scenario] = []
    definitions: dict[str, dict[str, Any]] = {}
    for given in scenarios:
        scenario = get_scenario(given, env_presets(env_id, env_kwargs))
        if not isinstance(given, str):
            if scenario.name in PRESETS:
                raise ValueError(f"scenario {scenario.name!r}: a preset's name; give a user-defined scenario another")
            definitions[scenario.name] = scenario.to_dict()
        if any(scenario.name == r.name for r in resolved):
            raise ValueError(f"scenario {scenario.name!r} is given twice")
        resolved.append(scenario)
    return resolved, definitions


def check_schedule(scenario: Scenario, seeds: Sequence[int], episode_length: int) -> None:
    """Draw ``scenario`` 's schedule of ``episode_length + 1`` repetitions for every seed, as ``reset`` does: a
    schedule that fails, fails before anything runs.

    Raises:
        ValueError: If a change drives a condition outside its limits (the message names the repetition).
    """
    for seed in seeds:
        try:
            scenario.schedule(seeding.np_random(seed)[0], episode_length + 1)
        except ValueError as exc:
            raise ValueError(f"{exc} (seed {seed}, episode length {episode_length})") from exc


def points_of(scenario: Scenario, seeds: Sequence[int], repetitions: Sequence[int] | None,
              overrides: dict[str, Any], product: str | None, env_id: str = DEFAULT_ENV_ID) -> list[Point]:
    """The points of ``scenario`` for every seed and the given repetitions (None: all).

    ``product`` replaces the scenario's base product (not the ones a changeover switches to).

    Raises:
        ValueError: If a repetition lies past the schedule, or an override is refused.
    """
    points = []
    for seed in seeds:
        schedule = scenario_schedule(scenario, seed, overrides, env_id)
        reps = range(len(schedule)) if repetitions is None else repetitions
        for rep in reps:
            if rep >= len(schedule):
                raise ValueError(f"--repetition {rep}: scenario {scenario.name!r} has repetitions "
                                 f"0-{len(schedule) - 1}")
            cond, prod = schedule[rep]
            if product is not None and prod == scenario.product:
                prod = product
            points.append(Point(scenario.name, seed, rep, cond, prod))
    return points


def compact(value: Any) -> Any:
    """A per-joint tuple whose joints agree as one number (shorter keys and tables)."""
    if isinstance(value, tuple):
        return value[0] if len(set(value)) == 1 else list(value)
    return value


def env_kwargs_of(point: Point, base: dict[str, Any]) -> dict[str, Any]:
    """``gym.make`` keywords of an env whose plant is ``point``'s (under the nominal scenario)."""
    return {**base, "product": point.product,
            **{f: compact(getattr(point.conditions, f)) for f in CONDITION_FIELDS}}


# ---------------------------------------------------------------------------------------------- evaluation
def timed_repetition(task: RepetitionJob) -> tuple[RepetitionResult, float]:
    """:func:`~winding_env.parallel.run_repetition_job` and its wall time, s (importable: runs in the workers)."""
    start = time.perf_counter()
    result = run_repetition_job(task)
    return result, time.perf_counter() - start


def distinct_jobs(points: Sequence[Point], settings: Sequence[Setting], base: dict[str, Any],
                  env_id: str = DEFAULT_ENV_ID) -> tuple[list[RepetitionJob], list[int]]:
    """The distinct repetitions of every (point, setting), and for each pair (point-major, setting-minor) the index
    of its job: identical plants and weights run once (the seed counts only on a plant with measurement noise)."""
    keys: list[int] = []
    tasks: list[RepetitionJob] = []
    index: dict[tuple[str, float, float, int | None], int] = {}
    for point in points:
        kwargs = env_kwargs_of(point, base)
        noisy = point.conditions.joint_noise_std > 0.0  # only then does the seed change the result
        for q, r, _ in settings:
            key = (env_key(kwargs), q, r, point.seed if noisy else None)
            if key not in index:
                index[key] = len(tasks)
                tasks.append(RepetitionJob(kwargs, (q,) * 3, (r,) * 6, seed=point.seed, env_id=env_id))
            keys.append(index[key])
    return tasks, keys


def evaluate(points: Sequence[Point], settings: Sequence[Setting], base: dict[str, Any], executor: Any,
             echo: Echo = log_line, bar: BarFactory = no_bar, env_id: str = DEFAULT_ENV_ID) -> list[dict[str, Any]]:
    """One row per (point, setting): KPIs, e, conditions, wall time; identical repetitions run once.

    Args:
        points: The plants.
        settings: The weight settings, each applied at every point (on v1 at the env's initial pose).
        base: ``gym.make`` keywords every repetition shares (layers, edges, solver, ...).
        executor: Where the repetitions run (:func:`winding_env.parallel.make_executor`).
        echo: Where the count of distinct repetitions goes.
        bar: The progress bar of the repetitions.
        env_id: The registered env of every repetition.

    Returns:
        Rows in the order point-major, setting-minor; each with the repetition's ``weights`` dict.
    """
    tasks, keys = distinct_jobs(points, settings, base, env_id)
    echo(f"{len(points)} condition(s) x {len(settings)} setting(s): {len(tasks)} distinct repetition(s)")
    with bar(total=len(tasks), desc="repetitions", unit="rep") as progress:
        results = run_jobs(executor, timed_repetition, tasks, progress=progress.update)
    rows = []
    k = 0
    for point in points:
        for q, r, x in settings:
            result, wall = results[keys[k]]
            k += 1
            info = result.info
            rows.append({
                "scenario": point.scenario, "seed": point.seed, "repetition": point.repetition,
                "product": point.product, "x": x, "Q": q, "R": r, "wall_s": wall,
                "targets_met": bool(info["targets_met"]), "aborted": info["aborted"] is not None, "e": result.obs,
                **{c: info["kpi"][c] for c in COLUMNS},
                **({} if env_id == DEFAULT_ENV_ID else {"weights": info["weights"],
                                                        "collision": info.get("collision") is not None}),
                "conditions": point.conditions.to_dict(),
            })
    return rows


# ---------------------------------------------------------------------------------------------- calibration
def _fmt_x(x: float) -> str:
    return f"{x:g}"


def _part(cell: list[dict[str, Any]]) -> dict[str, float]:
    """The worst tilt and the smallest core clearance over the rows of a cell (none if a row lacks them)."""
    if not all("tilt_max_deg" in c and "core_clearance_min_mm" in c for c in cell):
        return {}
    return {"tilt_max_deg": max(c["tilt_max_deg"] for c in cell),
            "core_clearance_min_mm": min(c["core_clearance_min_mm"] for c in cell)}


def _describe(cond: dict[str, Any], product: str) -> str:
    bits = [f"{cond['payload_mass']:.1f} kg", f"{cond['thread_tension']:.0f} N",
            f"b<={max(cond['viscous_friction']):.1f}", f"Fc<={max(cond['coulomb_friction']):.1f}",
            f"{min(cond['servo_bandwidth']):.0f} rad/s"]
    if cond["joint_noise_std"] > 0:
        bits.append(f"noise {cond['joint_noise_std']:.0e}")
    return ", ".join(bits) + ("" if product == "tetra80" else f", {product}")


def calibration(rows: list[dict], xs: Sequence[float]) -> dict[str, Any]:
    """The calibration table and its summary, from tied rows of the nominal scenario and the others.

    The nominal-best x (:func:`nominal_best_x`) is read at the nominal scenario's first point (its
    repetition 0).

    Returns:
        ``{"nominal_meeting": [x], "nominal_best": x or None, "table": {scenario: {x: cell}},
        "summary": {scenario: {...}}}``; a cell is the worst RMSE and max error over the scenario's
        points and how many of them meet every target.
    """
    by: dict[tuple[str, int, int], dict[float, dict]] = {}
    for row in rows:
        by.setdefault((row["scenario"], row["seed"], row["repetition"]), {})[row["x"]] = row
    nominal = next(v for k, v in by.items() if k[0] == "nominal")
    meeting = [x for x in xs if nominal[x]["targets_met"]]
    best = nominal_best_x((x, nominal[x]["targets_met"], nominal[x]["rmse_mm"]) for x in xs)
    scenarios = list(dict.fromkeys(k[0] for k in by))
    table, summary = {}, {}
    for name in scenarios:
        pts = [v for k, v in by.items() if k[0] == name]
        cells = {}
        for x in xs:
            cell = [p[x] for p in pts]
            cells[_fmt_x(x)] = {"rmse_mm": max(c["rmse_mm"] for c in cell), "max_error_mm": max(c["max_error_mm"]
                                for c in cell), "met": sum(c["targets_met"] for c in cell), "n": len(cell),
                                **_part(cell)}
        table[name] = cells
        # the points where the nominal-best x misses, with their row at that x
        misses = [] if best is None else [(p, p[best]) for p in pts if not p[best]["targets_met"]]
        rescue = [{x for x in xs if p[x]["targets_met"]} for p, _ in misses]
        worst = max(misses, key=lambda m: m[1]["max_error_mm"]) if misses else None
        summary[name] = {
            "points": len(pts), "misses": len(misses),
            "miss_at": [(row["seed"], row["repetition"]) for _, row in misses],
            "meet_at_every_miss": sorted(set.intersection(*rescue)) if rescue else [],
            "meet_at_some_miss": sorted(set.union(*rescue)) if rescue else [],
            "misses_no_x_meets": sum(1 for s in rescue if not s),
            "meet_everywhere": [x for x in xs if cells[_fmt_x(x)]["met"] == len(pts)],
            **({"fixed": None, "oracle": None, "headroom": None} if best is None else
               headroom(len(pts), len(misses), sum(1 for p in pts if not any(p[x]["targets_met"] for x in xs)))),
            "worst_miss": None if worst is None else {
                "seed": worst[1]["seed"], "repetition": worst[1]["repetition"],
                "conditions": _describe(worst[1]["conditions"], worst[1]["product"]),
                "rmse_mm": worst[1]["rmse_mm"], "max_error_mm": worst[1]["max_error_mm"],
                "meeting_x": sorted(x for x in xs if worst[0][x]["targets_met"])},
        }
    return {"nominal_meeting": meeting, "nominal_best": best, "table": table, "summary": summary}


def headroom(points: int, misses: int, none_meets: int) -> dict[str, float]:
    """What adaptation can gain on a scenario, from its calibration counts: of ``points`` repetitions, the
    nominal-best x misses ``misses`` and no x of the grid meets ``none_meets`` (a subset of the misses).

    ``fixed`` is the share of the points the nominal-best x meets, ``oracle`` the share some x of the grid meets
    (the bound of every tuner that moves the same weights), and ``headroom`` the share where the nominal-best x
    misses and some x meets: ``oracle - fixed``.

    Raises:
        ValueError: On counts that do not fit together.
    """
    if points <= 0 or not 0 <= none_meets <= misses <= points:
        raise ValueError(f"headroom needs 0 <= none_meets <= misses <= points, points >= 1; got points {points}, "
                         f"misses {misses}, none_meets {none_meets}")
    return {"fixed": (points - misses) / points, "oracle": (points - none_meets) / points,
            "headroom": (misses - none_meets) / points}


#: A scenario has headroom when at least this share of its points is missed by the nominal-best x and met by some x.
HEADROOM_AT_LEAST = 0.15
#: ... and the oracle meets at least this share.
ORACLE_AT_LEAST = 0.85


def headroom_markdown(cal: dict[str, Any]) -> str:
    """The headroom table of :func:`calibration`: per drifting scenario the nominal-best x's share of met points,
    the grid's (the oracle's) and their difference, and whether the scenario has headroom (at least
    :data:`HEADROOM_AT_LEAST`, with the oracle at :data:`ORACLE_AT_LEAST` or more)."""
    best = cal["nominal_best"]
    if best is None:
        return "Headroom: none measured (no x of the grid meets every target at the nominal plant)."
    lines = [f"Headroom: the share of the points the nominal-best x = {_fmt_x(best)} "
             "meets (fixed), the share some x of the grid meets (oracle), and the share where the first misses and "
             f"some x meets (headroom). A scenario has headroom at {HEADROOM_AT_LEAST:.0%} or more, with the oracle "
             f"at {ORACLE_AT_LEAST:.0%} or more.", "",
             "| scenario | points | fixed | oracle | headroom | has headroom |", "|---|---|---|---|---|---|"]
    for name, s in cal["summary"].items():
        if name == "nominal":
            continue
        ok = s["headroom"] >= HEADROOM_AT_LEAST - 1e-12 and s["oracle"] >= ORACLE_AT_LEAST - 1e-12
        lines.append(f"| {name} | {s['points']} | {s['fixed']:.2f} | {s['oracle']:.2f} | {s['headroom']:.2f} | "
                     f"{'yes' if ok else 'no'} |")
    return "\n".join(lines)


def _xs_text(values: Sequence[float]) -> str:
    return ", ".join(map(_fmt_x, values)) or "none"


def calibration_markdown(cal: dict[str, Any], xs: Sequence[float], command: str,
                         env_id: str = DEFAULT_ENV_ID) -> str:
    """The calibration table and summary of :func:`calibration` as Markdown, under the ``command`` that made it.

    On an env with the part's errors in its targets (``TetraWinding-v1``) each cell adds the worst
    nozzle tilt (``t``, degrees) and the smallest core clearance (``c``, mm).
    """
    part = env_id != DEFAULT_ENV_ID
    lines = [f"`{command}`", "", f"Env: {env_id}" + (" (tied Q and R; the pose weights held at the env's initial "
                                                    "ones)" if part else "") + ".", "",
             "Cells: worst RMSE/max error (mm) over every seed and repetition"
             + ("; t: worst max nozzle tilt (deg); c: smallest core clearance (mm)" if part else "")
             + "; `*` all of them meet every target, else how many do.", "",
             "| scenario | " + " | ".join(f"x={_fmt_x(x)}" for x in xs) + " |",
             "|---|" + "---|" * len(xs)]
    for name, cells in cal["table"].items():
        out = []
        for x in xs:
            c = cells[_fmt_x(x)]
            mark = "*" if c["met"] == c["n"] else f" {c['met']}/{c['n']}"
            shown = part and "tilt_max_deg" in c
            extra = f" t{c['tilt_max_deg']:.1f} c{c['core_clearance_min_mm']:.1f}" if shown else ""
            out.append(f"{c['rmse_mm']:.2f}/{c['max_error_mm']:.2f}{extra}{mark}")
        lines.append(f"| {name} | " + " | ".join(out) + " |")
    best = cal["nominal_best"]
    lines += ["", f"Meeting every target at the nominal plant: x = {', '.join(map(_fmt_x, cal['nominal_meeting']))}; "
              f"nominal-best (smallest RMSE among them): x = {_fmt_x(best) if best is not None else 'none'}.", ""]
    if best is None:
        return "\n".join([*lines, headroom_markdown(cal)])
    lines += ["| scenario | repetitions | nominal-best misses | worst miss (seed/rep: conditions, RMSE/max mm) | "
              "x meeting there | x meeting at every miss | misses no x meets | x meeting everywhere |",
              "|---|---|---|---|---|---|---|---|"]
    for name, s in cal["summary"].items():
        if name == "nominal":
            continue
        w = s["worst_miss"]
        worst = "-" if w is None else (f"{w['seed']}/{w['repetition']}: {w['conditions']}, "
                                       f"{w['rmse_mm']:.2f}/{w['max_error_mm']:.2f}")
        every = _xs_text(s["meet_at_every_miss"]) if s["misses"] else "-"
        lines.append(f"| {name} | {s['points']} | {s['misses']} | {worst} | "
                     f"{'-' if w is None else _xs_text(w['meeting_x'])} | {every} "
                     f"| {s['misses_no_x_meets']} | {_xs_text(s['meet_everywhere'])} |")
    return "\n".join([*lines, "", headroom_markdown(cal)])
