"""The KPI landscape: one repetition per weight setting and plant condition, as a table and files.

:func:`plan_landscape` turns a request (settings, a scenario and its seeds and repetitions, condition
overrides, or the calibration's scenarios) into a :class:`LandscapePlan`, refusing what cannot run
before anything runs; :func:`run_landscape` evaluates it on an executor
(:func:`agents.benchmark.calibration.evaluate`), shows the table (or the calibration's Markdown) and
writes ``landscape.json``, ``landscape.csv`` and, when calibrating, ``calibration.md``.
``python scripts/landscape.py`` (:mod:`agents.cli.landscape`) is the command line.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agents.benchmark.calibration import (
    CONDITION_FIELDS,
    Point,
    Setting,
    calibration,
    calibration_markdown,
    compact,
    env_presets,
    evaluate,
    points_of,
    resolve_scenarios,
)
from agents.runs.progress import BarFactory, Echo, log_line, no_bar
from winding_env.conditions import PER_JOINT_FIELDS
from winding_env.parallel.jobs import DEFAULT_ENV_ID
from winding_env.scenarios import PRESETS, Scenario, get_scenario

#: The settings (Q, R) evaluated when none is given: from the identity to the stiffest.
DEFAULT_SETTINGS: tuple[Setting, ...] = tuple((q, r, None) for q, r in (
    (1.0, 1.0), (10.0, 1.0), (100.0, 1.0), (100.0, 0.1), (10.0, 0.01), (100.0, 0.01), (100.0, 0.001),
    (1000.0, 0.01), (1e6, 1e-6)))


@dataclass(frozen=True)
class LandscapePlan:
    """What :func:`run_landscape` evaluates.

    Attributes:
        points: The plants (one repetition's conditions and product each).
        settings: The weight settings, each evaluated at every point.
        base: ``gym.make`` keywords every repetition shares.
        calibrate: Read the rows as a calibration (tied settings, the nominal scenario first).
        extra: What ``landscape.json`` records of the request (scenario, overrides, product).
        env_id: The registered env of every repetition (on v1 each Q, R setting runs at the env's initial
            pose weights).
    """

    points: tuple[Point, ...]
    settings: tuple[Setting, ...]
    base: dict[str, Any]
    calibrate: bool
    extra: dict[str, Any]
    env_id: str = DEFAULT_ENV_ID


def plan_landscape(
    *, layers: int | None = 1, edges: int | None = None, solver: str | None = None,
    settings: Sequence[Setting] = (), scenario: str | None = None, seeds: Sequence[int] = (0,),
    repetitions: Sequence[int] | None = (0,), overrides: dict[str, Any] | None = None, product: str | None = None,
    calibrate: bool = False, scenarios: Sequence[str | Scenario] = (), env_id: str = DEFAULT_ENV_ID,
    presets: str | None = None,
) -> LandscapePlan:
    """The plan of a landscape or calibration run.

    Args:
        layers: Winding layers (None: each product's own).
        edges: Keep only the first ``edges`` edges (None: all).
        solver: NMPC backend (None: the env's default).
        settings: Weight settings (empty: :data:`DEFAULT_SETTINGS`).
        scenario: A preset name or the path of a scenario JSON file (None: nominal).
        seeds: Seeds of the schedules (and of the repetitions).
        repetitions: Repetitions of each schedule (None: all of them).
        overrides: Base conditions replacing the scenario's (``gym.make`` keywords of the conditions).
        product: Base product replacing the scenario's.
        calibrate: Evaluate the nominal plant (first seed, repetition 0) and every repetition of
            ``scenarios`` instead of ``scenario``; needs tied settings only.
        presets: The preset table the scenario names are read from (None: the env's own, ``"v1"`` on
            ``TetraWinding-v1``); recorded when given.
        scenarios: With ``calibrate``, the scenarios besides nominal: presets by name, and user-defined ones
            (:class:`Scenario`, named by their name; ``landscape.json`` records their definitions).
        env_id: The registered env.

    Raises:
        ValueError: On a request that cannot run (an untied setting with ``calibrate``, a
            repetition past the schedule, a refused override or scenario, a scenario name taken twice or a
            user-defined scenario under a preset's name, an unknown env id).
        OSError: If the scenario file cannot be read.
    """
    overrides = dict(overrides or {})
    chosen = tuple(settings) or DEFAULT_SETTINGS
    base: dict[str, Any] = {"layers": layers, "edges": edges, "wall_clock_kpis": True}
    table = {} if presets is None else {"presets": presets}
    table_name = env_presets(env_id, table)
    if solver:
        base["solver"] = solver
    names: list[str] = []
    definitions: dict[str, dict[str, Any]] = {}
    if calibrate:
        if any(x is None for _, _, x in chosen):
            raise ValueError("--calibrate evaluates tied weights only: give --x, not --setting")
        others, definitions = resolve_scenarios([s for s in scenarios if s not in ("", "nominal")], env_id, table)
        resolved = [get_scenario("nominal", table_name), *others]
        names = [sc.name for sc in resolved]
        points = points_of(resolved[0], [seeds[0]], [0], overrides, product, env_id)
        for sc in resolved[1:]:
            points += points_of(sc, seeds, None, overrides, product, env_id)
    else:
        if scenario is None or scenario in PRESETS:
            one = get_scenario(scenario or "nominal", table_name)
        else:
            one = Scenario.from_json(scenario)
        points = points_of(one, seeds, repetitions, overrides, product, env_id)
    extra: dict[str, Any] = {"env_id": env_id, "scenario": names if calibrate else scenario,
                             "overrides": {k: compact(v) for k, v in overrides.items()}, "product": product}
    if definitions:
        extra["scenario_definitions"] = definitions
    if presets is not None:
        extra["presets"] = presets
    return LandscapePlan(tuple(points), chosen, base, calibrate, extra, env_id)


def _short(cond: dict[str, Any]) -> str:
    return (f"{cond['payload_mass']:5.2f} {cond['thread_tension']:5.1f} {max(cond['viscous_friction']):5.2f} "
            f"{max(cond['coulomb_friction']):5.2f} {min(cond['servo_bandwidth']):5.0f} {cond['joint_noise_std']:7.1e}")


def table_text(rows: list[dict]) -> str:
    """A fixed-width table of the rows.

    Conditions: payload kg, tension N, largest viscous and Coulomb friction, smallest servo bandwidth, noise rad.
    """
    lines = [f"{'scenario':>10} {'seed':>4} {'rep':>3} {'product':>15} {'m kg':>5} {'T N':>5} {'b max':>5} "
             f"{'Fcmax':>5} {'w min':>5} {'noise':>7} {'Q':>8} {'R':>8} {'RMSE':>8} {'max':>8} {'RMSdu':>8} "
             f"{'sat':>6} {'effort':>8} {'solve med':>9} {'p99':>7} {'fail':>5} {'steps':>6} {'wall s':>7} met"]
    for row in rows:
        lines.append(
            f"{row['scenario']:>10} {row['seed']:4d} {row['repetition']:3d} {row['product']:>15} "
            f"{_short(row['conditions'])} "
            f"{row['Q']:8.3g} {row['R']:8.3g} {row['rmse_mm']:8.3f} {row['max_error_mm']:8.3f} {row['rms_du']:8.4f} "
            f"{row['sat_ratio']:6.3f} {row['control_effort']:8.1f} {row['solve_time_ms_median']:9.2f} "
            f"{row['solve_time_ms_p99']:7.2f} {row['solver_failures']:5d} {row['n_steps']:6d} {row['wall_s']:7.2f} "
            f"{'yes' if row['targets_met'] else 'no'}")
    return "\n".join(lines)


def write_files(out: Path, env: dict[str, Any], rows: list[dict], extra: dict[str, Any]) -> list[Path]:
    """``landscape.json`` (everything) and ``landscape.csv`` (flat: per-joint conditions space-separated).

    Returns:
        The two paths.
    """
    out.mkdir(parents=True, exist_ok=True)
    (out / "landscape.json").write_text(json.dumps({"env": env, **extra, "rows": rows}, indent=2))
    flat = []
    for row in rows:
        cond = {f: (" ".join(f"{v:g}" for v in row["conditions"][f]) if f in PER_JOINT_FIELDS
                    else row["conditions"][f]) for f in CONDITION_FIELDS}
        pose = row.get("weights", {}).get("pose")  # v1: the pose weights the repetition ran at
        flat.append({**{k: v for k, v in row.items() if k not in ("e", "conditions", "weights")},
                     **({} if pose is None else {"w_axis": pose[0], "w_posture": pose[1]}), **cond})
    with open(out / "landscape.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(flat[0]))
        writer.writeheader()
        writer.writerows(flat)
    return [out / "landscape.json", out / "landscape.csv"]


def run_landscape(plan: LandscapePlan, executor: Any, out: Path, command: str, echo: Echo = log_line,
                  bar: BarFactory = no_bar) -> dict[str, Any]:
    """Evaluate ``plan`` on ``executor``, show the table or the calibration, and write the files into ``out``.

    Args:
        plan: From :func:`plan_landscape`.
        executor: Where the repetitions run.
        out: Output directory (created).
        command: The command line, quoted at the top of ``calibration.md``.
        echo: Where the table, the calibration and the written paths go.
        bar: The progress bar of the repetitions.

    Returns:
        What ``landscape.json`` holds: ``{"env", "env_id", "scenario", "overrides", "product", ["calibration"],
        "rows"}``.
    """
    rows = evaluate(plan.points, plan.settings, plan.base, executor, echo=echo, bar=bar, env_id=plan.env_id)
    extra = dict(plan.extra)
    if plan.calibrate:
        xs = [x for _, _, x in plan.settings if x is not None]
        cal = calibration(rows, xs)
        text = calibration_markdown(cal, xs, command, env_id=plan.env_id)
        echo(text)
        out.mkdir(parents=True, exist_ok=True)
        (out / "calibration.md").write_text(text + "\n")
        extra["calibration"] = cal
    else:
        echo(table_text(rows))
    echo(f"wall time per repetition: median {np.median([r['wall_s'] for r in rows]):.2f} s")
    paths = write_files(out, plan.base, rows, extra)
    echo(f"wrote {paths[0]} and {paths[1]}")
    return {"env": plan.base, **extra, "rows": rows}
