#!/usr/bin/env python
"""Run TetraWinding-v0 once per weight setting (and plant condition) and print the KPIs.

Examples:
    python scripts/landscape.py --layers 1
    python scripts/landscape.py --setting 1,1 --setting 100,0.01 --setting 1000,0.01
    python scripts/landscape.py --layers 4 --servo-bandwidth 150 --x 2,2.5,3,3.5
    python scripts/landscape.py --layers 4 --scenario wear --seed 0 --repetition all --x 3,3.5 --workers 2
    python scripts/landscape.py --layers product --calibrate --x 2:4.5:0.25 --seed 0-4 --workers 2

Weights: each ``--setting Q,R`` applies ``diag(Q) = Q I3`` and ``diag(R) = R I6``; ``--x LIST``
adds tied settings ``Q = 10^(x/2)``, ``R = 10^(-x/2)`` (with tied weights the KPIs depend on
``x = log10(Q/R)`` only). ``LIST`` is ``1.5,2,2.5`` or ``START:STOP:STEP`` (``2:4.5:0.25``).

Conditions: ``--scenario NAME`` (a preset of ``winding_env.scenarios.PRESETS`` or a scenario JSON
file) with ``--seed S`` (also ``0,1,2`` or ``0-4``) draws the episode's schedule exactly as
``env.reset(seed=S)`` does; ``--repetition L`` (0 is the repetition ``reset`` runs, ``all`` every
repetition of the schedule, also ``0,5,20``) picks the repetitions whose conditions and product
each setting is evaluated under. ``--payload-mass ... --joint-noise-std`` replace the scenario's
base conditions (as the ``gym.make`` keywords do: a drift then starts from them), ``--product``
its base product. Every (condition, setting) is one repetition: ``reset(seed=S)`` of an env built
with that repetition's conditions and product; identical ones run once. ``--workers 2`` runs them
on a local process pool (``winding_env.parallel``; ``--executor dask`` with ``--scheduler`` on a cluster).

``--calibrate`` evaluates the ``--x`` grid at the nominal plant and over the schedules of the
drifting presets (``--scenarios``, default all; ``--seed``; every repetition) and prints the
calibration table: rows are scenarios, cells the worst RMSE/max error (mm) over every seed and
repetition, ``*`` when every one of them meets all targets, else how many do; then, per
scenario, where the nominal-best weights (smallest RMSE among the x that meet the targets at the
nominal plant) miss and which x meet the targets there.

Results go to ``OUT/landscape.json`` and ``OUT/landscape.csv`` (one row per condition and
setting, with the conditions), and ``OUT/calibration.md`` with ``--calibrate``.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's package, also in the workers

import numpy as np  # noqa: E402
from gymnasium.utils import seeding  # noqa: E402
from tqdm import tqdm  # noqa: E402

import winding_env  # noqa: E402,F401  (registers TetraWinding-v0)
from agents.cli import args as _cli  # noqa: E402
from agents.runlock import hold_run_dir  # noqa: E402
from winding_env.conditions import LIMITS, PER_JOINT_FIELDS, Conditions  # noqa: E402
from winding_env.envs.config import config_from_kwargs  # noqa: E402
from winding_env.kpi import WINDING_KPIS  # noqa: E402
from winding_env.nmpc import SOLVERS  # noqa: E402
from winding_env.parallel import (  # noqa: E402
    RepetitionResult,
    RepetitionTask,
    env_key,
    run_repetition_task,
    run_tasks,
)
from winding_env.parallel.cli import (  # noqa: E402
    add_executor_arguments,
    check_executor_arguments,
    executor_from_arguments,
)
from winding_env.products import PRODUCTS, get_product  # noqa: E402
from winding_env.scenarios import PRESETS, Scenario, get_scenario  # noqa: E402

DEFAULT_SETTINGS = ["1,1", "10,1", "100,1", "100,0.1", "10,0.01", "100,0.01", "100,0.001", "1000,0.01", "1e6,1e-6"]
COLUMNS = ["rmse_mm", "max_error_mm", "mean_error_mm", "rms_du", "sat_ratio", "control_effort",
           "solve_time_ms_mean", "solve_time_ms_median", "solve_time_ms_p99", "solver_failures", "n_steps",
           *WINDING_KPIS]
CONDITION_FIELDS = ("payload_mass", "thread_tension", "viscous_friction", "coulomb_friction", "servo_bandwidth",
                    "joint_noise_std")
DRIFTING = ("wear", "spool", "tension", "random", "shift", "changeover")


# ---------------------------------------------------------------------- argument parsing
def parse_setting(text: str) -> tuple[float, float]:
    """``"Q,R"`` -> (Q, R), inside the weights' bounds."""
    return _cli.weight_setting(text)


def parse_x(text: str) -> list[float]:
    """``"1.5,2,2.5"`` or ``"START:STOP:STEP"`` (inclusive) -> the x values."""
    try:
        if ":" in text:
            start, stop, step = (float(v) for v in text.split(":"))
            if step <= 0 or stop < start:
                raise ValueError
            values = [round(start + i * step, 10) for i in range(int(np.floor((stop - start) / step + 1e-9)) + 1)]
        else:
            values = [float(v) for v in text.split(",")]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--x is 'x1,x2,...' or 'START:STOP:STEP' with STEP > 0; got {text!r}"
                                         ) from exc
    if not all(0.0 <= v <= 12.0 for v in values):  # Q in [1, 1e6], R in [1e-6, 1]
        raise argparse.ArgumentTypeError(f"tied x = log10(Q/R) must lie in [0, 12], got {text!r}")
    return values


def parse_ints(text: str, name: str) -> list[int]:
    """``"3"``, ``"0,2,5"`` or ``"0-4"`` -> the non-negative integers."""
    try:
        if "-" in text:
            lo, hi = (int(v) for v in text.split("-"))
            values = list(range(lo, hi + 1))
        else:
            values = [int(v) for v in text.split(",")]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{name} is 'N', 'N1,N2,...' or 'LO-HI'; got {text!r}") from exc
    if not values or min(values) < 0:
        raise argparse.ArgumentTypeError(f"{name} needs non-negative integers, got {text!r}")
    return values


def parse_layers(text: str) -> int | None:
    """An integer in [1, 20], or ``product`` (None: each product's own layers)."""
    if text == "product":
        return None
    return _cli.layers(text)


def per_joint(name: str) -> Any:
    """A parser of one number (every joint) or six comma-separated ones, inside the field's limits."""
    lo, hi = LIMITS[name]

    def parse(text: str) -> float | tuple[float, ...]:
        try:
            values = tuple(float(v) for v in text.split(","))
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"expected one number or six comma-separated numbers, got {text!r}"
                                             ) from exc
        if len(values) not in (1, 6):
            raise argparse.ArgumentTypeError(f"expected one number or six (one per joint), got {len(values)}")
        if not all(lo <= v <= hi for v in values):  # NaN fails too
            raise argparse.ArgumentTypeError(f"values must lie in [{lo:g}, {hi:g}], got {text!r}")
        return values[0] if len(values) == 1 else values

    return parse


def parse_scenario(text: str) -> str:
    """A preset name, or the path of a scenario JSON file."""
    if text in PRESETS or Path(text).is_file():
        return text
    raise argparse.ArgumentTypeError(f"not a preset ({', '.join(PRESETS)}) nor a scenario JSON file: {text!r}")


def parse_repetition(text: str) -> str:
    """``all``, or what :func:`parse_ints` accepts."""
    if text != "all":
        parse_ints(text, "--repetition")
    return text


def parse_scenarios(text: str) -> str:
    """Comma-separated preset names."""
    bad = [n for n in text.split(",") if n and n not in PRESETS]
    if bad or not any(text.split(",")):
        raise argparse.ArgumentTypeError(f"unknown preset(s) {bad}; presets: {', '.join(PRESETS)}")
    return text


# ---------------------------------------------------------------------- conditions
@dataclass(frozen=True)
class Point:
    """One repetition's plant: the scenario, seed and repetition it comes from, its conditions and product."""

    scenario: str
    seed: int
    repetition: int
    conditions: Conditions
    product: str


def scenario_schedule(scenario: Scenario, seed: int, overrides: dict[str, Any]) -> list[tuple[Conditions, str]]:
    """The schedule ``env.reset(seed=seed)`` draws for ``scenario`` (its base replaced by ``overrides``)."""
    config = config_from_kwargs(scenario=scenario, **overrides)  # validates the overrides as gym.make does
    rng, _ = seeding.np_random(seed)
    return config.scenario.schedule(rng, config.episode_steps + 1)


def points_of(scenario: Scenario, seeds: Sequence[int], repetitions: Sequence[int] | None,
              overrides: dict[str, Any], product: str | None) -> list[Point]:
    """The points of ``scenario`` for every seed and the given repetitions (None: all)."""
    points = []
    for seed in seeds:
        schedule = scenario_schedule(scenario, seed, overrides)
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


def _compact(value: Any) -> Any:
    """A per-joint tuple whose joints agree as one number (shorter keys and tables)."""
    if isinstance(value, tuple):
        return value[0] if len(set(value)) == 1 else list(value)
    return value


def env_kwargs_of(point: Point, base: dict[str, Any]) -> dict[str, Any]:
    """``gym.make`` keywords of an env whose plant is ``point``'s (under the nominal scenario)."""
    return {**base, "product": point.product,
            **{f: _compact(getattr(point.conditions, f)) for f in CONDITION_FIELDS}}


# ---------------------------------------------------------------------- evaluation
def timed_repetition(task: RepetitionTask) -> tuple[RepetitionResult, float]:
    """:func:`run_repetition_task` and its wall time, s (picklable: runs in the workers)."""
    start = time.perf_counter()
    result = run_repetition_task(task)
    return result, time.perf_counter() - start


def evaluate(points: Sequence[Point], settings: Sequence[tuple[float, float, float | None]], base: dict[str, Any],
             executor: Any) -> list[dict[str, Any]]:
    """One row per (point, setting): KPIs, e, conditions, wall time; identical repetitions run once."""
    keys, tasks, index = [], [], {}
    for point in points:
        kwargs = env_kwargs_of(point, base)
        noisy = point.conditions.joint_noise_std > 0.0  # only then does the seed change the result
        for q, r, _ in settings:
            key = (env_key(kwargs), q, r, point.seed if noisy else None)
            if key not in index:
                index[key] = len(tasks)
                tasks.append(RepetitionTask(kwargs, (q,) * 3, (r,) * 6, seed=point.seed))
            keys.append(index[key])
    print(f"{len(points)} condition(s) x {len(settings)} setting(s): {len(tasks)} distinct repetition(s)")
    with tqdm(total=len(tasks), desc="repetitions", unit="rep") as bar:
        results = run_tasks(executor, timed_repetition, tasks, progress=bar.update)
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
                "conditions": point.conditions.to_dict(),
            })
    return rows


# ---------------------------------------------------------------------- output
def _short(cond: dict[str, Any]) -> str:
    return (f"{cond['payload_mass']:5.2f} {cond['thread_tension']:5.1f} {max(cond['viscous_friction']):5.2f} "
            f"{max(cond['coulomb_friction']):5.2f} {min(cond['servo_bandwidth']):5.0f} {cond['joint_noise_std']:7.1e}")


def print_table(rows: list[dict]) -> None:
    """A fixed-width table of the rows.

    Conditions: payload kg, tension N, largest viscous and Coulomb friction, smallest servo bandwidth, noise rad.
    """
    head = (f"{'scenario':>10} {'seed':>4} {'rep':>3} {'product':>15} {'m kg':>5} {'T N':>5} {'b max':>5} "
            f"{'Fcmax':>5} {'w min':>5} {'noise':>7} {'Q':>8} {'R':>8} {'RMSE':>8} {'max':>8} {'RMSdu':>8} "
            f"{'sat':>6} {'effort':>8} {'solve med':>9} {'p99':>7} {'fail':>5} {'steps':>6} {'wall s':>7} met")
    print(head)
    for row in rows:
        print(f"{row['scenario']:>10} {row['seed']:4d} {row['repetition']:3d} {row['product']:>15} "
              f"{_short(row['conditions'])} "
              f"{row['Q']:8.3g} {row['R']:8.3g} {row['rmse_mm']:8.3f} {row['max_error_mm']:8.3f} {row['rms_du']:8.4f} "
              f"{row['sat_ratio']:6.3f} {row['control_effort']:8.1f} {row['solve_time_ms_median']:9.2f} "
              f"{row['solve_time_ms_p99']:7.2f} {row['solver_failures']:5d} {row['n_steps']:6d} {row['wall_s']:7.2f} "
              f"{'yes' if row['targets_met'] else 'no'}")


def write_files(out: Path, env: dict[str, Any], rows: list[dict], extra: dict[str, Any]) -> None:
    """``landscape.json`` (everything) and ``landscape.csv`` (flat: per-joint conditions space-separated)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "landscape.json").write_text(json.dumps({"env": env, **extra, "rows": rows}, indent=2))
    flat = []
    for row in rows:
        cond = {f: (" ".join(f"{v:g}" for v in row["conditions"][f]) if f in PER_JOINT_FIELDS
                    else row["conditions"][f]) for f in CONDITION_FIELDS}
        flat.append({**{k: v for k, v in row.items() if k not in ("e", "conditions")}, **cond})
    with open(out / "landscape.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(flat[0]))
        writer.writeheader()
        writer.writerows(flat)
    print(f"wrote {out / 'landscape.json'} and {out / 'landscape.csv'}")


# ---------------------------------------------------------------------- calibration
def _fmt_x(x: float) -> str:
    return f"{x:g}"


def _describe(cond: dict[str, Any], product: str) -> str:
    bits = [f"{cond['payload_mass']:.1f} kg", f"{cond['thread_tension']:.0f} N",
            f"b<={max(cond['viscous_friction']):.1f}", f"Fc<={max(cond['coulomb_friction']):.1f}",
            f"{min(cond['servo_bandwidth']):.0f} rad/s"]
    if cond["joint_noise_std"] > 0:
        bits.append(f"noise {cond['joint_noise_std']:.0e}")
    return ", ".join(bits) + ("" if product == "tetra80" else f", {product}")


def calibration(rows: list[dict], xs: Sequence[float]) -> dict[str, Any]:
    """The calibration table and its summary, from tied rows of the nominal scenario and the others.

    The nominal-best x is the one with the smallest RMSE among those meeting every target at the
    nominal scenario (its repetition 0).
    """
    by: dict[tuple[str, int, int], dict[float, dict]] = {}
    for row in rows:
        by.setdefault((row["scenario"], row["seed"], row["repetition"]), {})[row["x"]] = row
    nominal = next(v for k, v in by.items() if k[0] == "nominal")
    meeting = [x for x in xs if nominal[x]["targets_met"]]
    best = min(meeting, key=lambda x: nominal[x]["rmse_mm"]) if meeting else None
    scenarios = list(dict.fromkeys(k[0] for k in by))
    table, summary = {}, {}
    for name in scenarios:
        pts = [v for k, v in by.items() if k[0] == name]
        cells = {}
        for x in xs:
            cell = [p[x] for p in pts]
            cells[_fmt_x(x)] = {"rmse_mm": max(c["rmse_mm"] for c in cell), "max_error_mm": max(c["max_error_mm"]
                                for c in cell), "met": sum(c["targets_met"] for c in cell), "n": len(cell)}
        table[name] = cells
        misses = [] if best is None else [p for p in pts if not p[best]["targets_met"]]
        rescue = [{x for x in xs if p[x]["targets_met"]} for p in misses]
        worst = max(misses, key=lambda p: p[best]["max_error_mm"]) if misses else None
        summary[name] = {
            "points": len(pts), "misses": len(misses),
            "miss_at": [(p[best]["seed"], p[best]["repetition"]) for p in misses],
            "meet_at_every_miss": sorted(set.intersection(*rescue)) if rescue else [],
            "meet_at_some_miss": sorted(set.union(*rescue)) if rescue else [],
            "misses_no_x_meets": sum(1 for s in rescue if not s),
            "meet_everywhere": [x for x in xs if cells[_fmt_x(x)]["met"] == len(pts)],
            "worst_miss": None if worst is None else {
                "seed": worst[best]["seed"], "repetition": worst[best]["repetition"],
                "conditions": _describe(worst[best]["conditions"], worst[best]["product"]),
                "rmse_mm": worst[best]["rmse_mm"], "max_error_mm": worst[best]["max_error_mm"],
                "meeting_x": sorted(x for x in xs if worst[x]["targets_met"])},
        }
    return {"nominal_meeting": meeting, "nominal_best": best, "table": table, "summary": summary}


def calibration_markdown(cal: dict[str, Any], xs: Sequence[float], command: str) -> str:
    """The calibration table and summary as Markdown."""
    lines = [f"`{command}`", "",
             "Cells: worst RMSE/max error (mm) over every seed and repetition; `*` all of them meet every "
             "target, else how many do.", "",
             "| scenario | " + " | ".join(f"x={_fmt_x(x)}" for x in xs) + " |",
             "|---|" + "---|" * len(xs)]
    for name, cells in cal["table"].items():
        out = []
        for x in xs:
            c = cells[_fmt_x(x)]
            mark = "*" if c["met"] == c["n"] else f" {c['met']}/{c['n']}"
            out.append(f"{c['rmse_mm']:.2f}/{c['max_error_mm']:.2f}{mark}")
        lines.append(f"| {name} | " + " | ".join(out) + " |")
    best = cal["nominal_best"]
    lines += ["", f"Meeting every target at the nominal plant: x = {', '.join(map(_fmt_x, cal['nominal_meeting']))}; "
              f"nominal-best (smallest RMSE among them): x = {_fmt_x(best) if best is not None else 'none'}.", ""]
    if best is None:
        return "\n".join(lines)
    lines += ["| scenario | repetitions | nominal-best misses | worst miss (seed/rep: conditions, RMSE/max mm) | "
              "x meeting there | x meeting at every miss | misses no x meets | x meeting everywhere |",
              "|---|---|---|---|---|---|---|---|"]
    for name, s in cal["summary"].items():
        if name == "nominal":
            continue
        w = s["worst_miss"]
        worst = "-" if w is None else (f"{w['seed']}/{w['repetition']}: {w['conditions']}, "
                                       f"{w['rmse_mm']:.2f}/{w['max_error_mm']:.2f}")
        fmt = (lambda v: ", ".join(map(_fmt_x, v)) or "none")  # noqa: E731
        every = fmt(s["meet_at_every_miss"]) if s["misses"] else "-"
        lines.append(f"| {name} | {s['points']} | {s['misses']} | {worst} | "
                     f"{'-' if w is None else fmt(w['meeting_x'])} | {every} "
                     f"| {s['misses_no_x_meets']} | {fmt(s['meet_everywhere'])} |")
    return "\n".join(lines)


# ---------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--layers", type=parse_layers, default=1,
                        help="winding layers, or 'product' for each product's own (default 1: the short task)")
    parser.add_argument("--edges", type=_cli.edges, default=None, help="keep only the first N edges")
    parser.add_argument("--setting", type=parse_setting, action="append", help="Q,R (repeatable)")
    parser.add_argument("--x", type=parse_x, action="append", help="tied settings Q=10^(x/2), R=10^(-x/2)")
    parser.add_argument("--solver", choices=SOLVERS, default=None, help="NMPC backend (default: the env's)")
    parser.add_argument("--scenario", type=parse_scenario, default=None,
                        help="preset name or scenario JSON file (default: nominal)")
    parser.add_argument("--seed", type=lambda t: parse_ints(t, "--seed"), default=[0],
                        help="seed(s) of the schedule and the repetition: S, S1,S2 or LO-HI (default 0)")
    parser.add_argument("--repetition", type=parse_repetition, default="0",
                        help="repetition(s) of the schedule: L, L1,L2, LO-HI or all")
    parser.add_argument("--payload-mass", type=_cli.float_in(*LIMITS["payload_mass"], unit="kg"), default=None,
                        help="TCP payload, kg (nominal 1)")
    parser.add_argument("--thread-tension", type=_cli.float_in(*LIMITS["thread_tension"], unit="N"), default=None,
                        help="thread tension, N (nominal 0)")
    parser.add_argument("--viscous-friction", type=per_joint("viscous_friction"), default=None,
                        help="N m s/rad, 1 or 6 values")
    parser.add_argument("--coulomb-friction", type=per_joint("coulomb_friction"), default=None,
                        help="N m, 1 or 6 values")
    parser.add_argument("--servo-bandwidth", type=per_joint("servo_bandwidth"), default=None,
                        help="rad/s, 1 or 6 (nominal 250)")
    parser.add_argument("--joint-noise-std", type=_cli.float_in(*LIMITS["joint_noise_std"], unit="rad"), default=None,
                        help="joint measurement noise, rad (nominal 0)")
    parser.add_argument("--product", choices=sorted(PRODUCTS), default=None,
                        help="product (default: the scenario's, tetra80)")
    parser.add_argument("--calibrate", action="store_true", help="print the calibration table (see above)")
    parser.add_argument("--scenarios", type=parse_scenarios, default=",".join(DRIFTING),
                        help="with --calibrate: the drifting scenarios")
    parser.add_argument("--out", type=_cli.output_dir, default=Path("runs/landscape"))
    add_executor_arguments(parser, default="serial", workers=1)
    args = parser.parse_args(argv)
    if args.executor == "serial" and args.workers > 1:  # --workers N alone: a local process pool
        args.executor = "process"
    check_executor_arguments(parser, args)
    _cli.check_env(parser, {"--layers": ("layers", args.layers), "--edges": ("edges", args.edges)})

    settings: list[tuple[float, float, float | None]] = [(q, r, None) for q, r in (args.setting or [])]
    settings += [(10 ** (x / 2), 10 ** (-x / 2), x) for xs in (args.x or []) for x in xs]
    if not settings:
        settings = [(*parse_setting(s), None) for s in DEFAULT_SETTINGS]
    overrides = {f: getattr(args, f) for f in CONDITION_FIELDS if getattr(args, f) is not None}
    repetitions = None if args.repetition == "all" else parse_ints(args.repetition, "--repetition")
    base: dict[str, Any] = {"layers": args.layers, "edges": args.edges, "wall_clock_kpis": True}
    if args.solver:
        base["solver"] = args.solver
    names: list[str] = []
    try:
        if args.product is not None:
            get_product(args.product)
        if args.calibrate:
            if any(x is None for _, _, x in settings):
                parser.error("--calibrate evaluates tied weights only: give --x, not --setting")
            names = ["nominal", *(n for n in args.scenarios.split(",") if n and n != "nominal")]
            scenarios = [get_scenario(n) for n in names]
            points = points_of(scenarios[0], [args.seed[0]], [0], overrides, args.product)
            for sc in scenarios[1:]:
                points += points_of(sc, args.seed, None, overrides, args.product)
        else:
            if args.scenario is None:
                scenario = PRESETS["nominal"]
            elif args.scenario in PRESETS:
                scenario = PRESETS[args.scenario]
            else:
                scenario = Scenario.from_json(args.scenario)
            points = points_of(scenario, args.seed, repetitions, overrides, args.product)
    except (ValueError, OSError) as exc:
        parser.error(str(exc))
    with hold_run_dir(args.out, "landscape", on_busy=parser.error):  # one writer per run directory
        with executor_from_arguments(args, parser) as executor:
            rows = evaluate(points, settings, base, executor)
        extra: dict[str, Any] = {"scenario": names if args.calibrate else args.scenario,
                                 "overrides": {k: _compact(v) for k, v in overrides.items()}, "product": args.product}
        if args.calibrate:
            xs = [x for _, _, x in settings if x is not None]
            cal = calibration(rows, xs)
            command = "python scripts/landscape.py " + " ".join(sys.argv[1:] if argv is None else argv)
            text = calibration_markdown(cal, xs, command)
            print(text)
            args.out.mkdir(parents=True, exist_ok=True)
            (args.out / "calibration.md").write_text(text + "\n")
            extra["calibration"] = cal
        else:
            print_table(rows)
        print(f"wall time per repetition: median {np.median([r['wall_s'] for r in rows]):.2f} s")
        write_files(args.out, base, rows, extra)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
