"""Run TetraWinding-v0 (or, with --env, v1) once per weight setting (and plant condition) and print the KPIs.

Examples:
    python scripts/landscape.py --layers 1
    python scripts/landscape.py --env TetraWinding-v1 --layers product --calibrate --x 2:4.5:0.25 --seeds 0-4
    python scripts/landscape.py --setting 1,1 --setting 100,0.01 --setting 1000,0.01
    python scripts/landscape.py --layers 4 --servo-bandwidth 150 --x 2,2.5,3,3.5
    python scripts/landscape.py --layers 4 --scenario wear --seeds 0 --repetition all --x 3,3.5 --workers 2
    python scripts/landscape.py --layers product --calibrate --x 2:4.5:0.25 --seeds 0-4 --workers 2
    python scripts/landscape.py --calibrate --scenarios --scenario-file my_cell.json --x 2:4.5:0.25 --seeds 0-4

Weights: each ``--setting Q,R`` applies ``diag(Q) = Q I3`` and ``diag(R) = R I6``; ``--x LIST``
adds tied settings ``Q = 10^(x/2)``, ``R = 10^(-x/2)`` (with tied weights the KPIs depend on
``x = log10(Q/R)`` only). ``LIST`` is ``1.5,2,2.5`` or ``START:STOP:STEP`` (``2:4.5:0.25``). On
``--env TetraWinding-v1`` every setting runs at the env's initial pose weights (w_axis 0.1, w_posture 1),
as the tied tuners hold them; its targets add the nozzle's tilt and the core clearance, and the
calibration's cells add the worst tilt and the smallest clearance.

Conditions: ``--scenario NAME`` (a preset of ``winding_env.scenarios.PRESETS`` or a scenario JSON
file) with ``--seeds S`` (also ``0,1,2``, ``0-4`` or ``0-4 7``) draws the episode's schedule exactly as
``env.reset(seed=S)`` does; ``--repetition L`` (0 is the repetition ``reset`` runs, ``all`` every
repetition of the schedule, also ``0,5,20``) picks the repetitions whose conditions and product
each setting is evaluated under. ``--payload-mass ... --joint-noise-std`` replace the scenario's
base conditions (as the ``gym.make`` keywords do: a drift then starts from them), ``--product``
its base product. Every (condition, setting) is one repetition: ``reset(seed=S)`` of an env built
with that repetition's conditions and product; identical ones run once. ``--workers 2`` runs them
on a local process pool (``winding_env.parallel``; ``--executor dask`` with ``--scheduler`` on a cluster).

``--calibrate`` evaluates the ``--x`` grid at the nominal plant and over the schedules of the
drifting presets (``--scenarios``, default all; ``--seeds``; every repetition) and prints the
calibration table: rows are scenarios, cells the worst RMSE/max error (mm) over every seed and
repetition, ``*`` when every one of them meets all targets, else how many do; then, per
scenario, where the nominal-best weights (smallest RMSE among the x that meet the targets at the
nominal plant) miss and which x meet the targets there. ``--scenario-file FILE.json ...`` (repeatable)
adds your own scenarios (the format of ``winding_env.scenarios.Scenario.from_dict``, docs/conditions.md),
each read and validated before anything runs and named in the table by its ``"name"`` (a preset's name is
refused); ``--scenarios`` with no name calibrates the files' alone, beside the nominal plant.

Results go to ``OUT/landscape.json`` and ``OUT/landscape.csv`` (one row per condition and
setting, with the conditions), and ``OUT/calibration.md`` with ``--calibrate``; ``landscape.json`` records
the definitions of the ``--scenario-file`` scenarios.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from agents.benchmark.calibration import CONDITION_FIELDS, DRIFTING, Setting, tied_setting
from agents.cli import args as _cli
from agents.readings.landscape import plan_landscape, run_landscape
from agents.runs.lock import hold_run_dir
from winding_env.conditions import LIMITS
from winding_env.nmpc import SOLVERS
from winding_env.parallel.cli import add_executor_arguments, check_executor_arguments, executor_from_arguments
from winding_env.products import PRODUCTS
from winding_env.scenarios import PRESET_TABLES, PRESETS


# ---------------------------------------------------------------------------------------------- argument types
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


def parse_repetition(text: str) -> list[int] | None:
    """``all`` (None), or one item of a list of repetitions, the seed lists' syntax (``L``, ``L1,L2``, ``LO-HI``)."""
    if text == "all":
        return None
    try:
        return _cli.seed_items()(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"--repetition is 'L', 'L1,L2', 'LO-HI' or 'all'; got {text!r}") from None


# ---------------------------------------------------------------------------------------------- command
def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    _cli.add_env_argument(parser)
    parser.add_argument("--layers", type=parse_layers, default=1,
                        help="winding layers, or 'product' for each product's own (default 1: the short task)")
    parser.add_argument("--edges", type=_cli.edges, default=None, help="keep only the first N edges")
    parser.add_argument("--setting", type=parse_setting, action="append", help="Q,R (repeatable)")
    parser.add_argument("--x", type=parse_x, nargs="+", action="extend",
                        help="tied settings Q=10^(x/2), R=10^(-x/2): values, or START:STOP:STEP (inclusive)")
    parser.add_argument("--solver", choices=SOLVERS, default=None, help="NMPC backend (default: the env's)")
    parser.add_argument("--scenario", type=parse_scenario, default=None,
                        help="preset name or scenario JSON file (default: nominal)")
    parser.add_argument("--seeds", type=_cli.seed_items(), nargs="+", default=[[0]],
                        help="seeds of the schedule and the repetition: S, S1,S2, LO-HI or 'LO-HI S' (default 0)")
    parser.add_argument("--seed", type=_cli.seed_items(), nargs="+", dest="seeds", default=argparse.SUPPRESS,
                        help=argparse.SUPPRESS)  # the former name of --seeds
    parser.add_argument("--repetition", type=parse_repetition, nargs="+", default=[[0]],
                        help="repetition(s) of the schedule: L, L1,L2, LO-HI (e.g. '0-4 7'), or all")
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
    parser.add_argument("--presets", choices=list(PRESET_TABLES), default=None,
                        help="the preset table scenario names are read from (default: the env's own; "
                             "TetraWinding-v1 reads 'v1', the others 'v0')")
    parser.add_argument("--calibrate", action="store_true", help="print the calibration table (see above)")
    parser.add_argument("--scenarios", type=_cli.name_items(PRESETS, "scenario preset"), nargs="*",
                        default=[list(DRIFTING)], metavar="NAME",
                        help="with --calibrate: the drifting presets (default all); '--scenarios' with no name: "
                             "none, to calibrate the --scenario-file ones only")
    _cli.add_scenario_file_argument(parser, help="with --calibrate: your own scenarios, JSON files in the format of "
                                                 "Scenario.from_dict, beside the presets and named by their "
                                                 "\"name\"; repeatable")
    parser.add_argument("--out", type=_cli.output_dir, default=Path("runs/landscape"))
    add_executor_arguments(parser, default="serial", workers=1)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Evaluate the settings (or the calibration); returns the exit status (0)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.executor == "serial" and args.workers > 1:  # --workers N alone: a local process pool
        args.executor = "process"
    check_executor_arguments(parser, args)
    _cli.check_env(parser, {"--layers": ("layers", args.layers), "--edges": ("edges", args.edges)}, args.env_id)
    if args.scenario_files and not args.calibrate:
        parser.error("argument --scenario-file: needs --calibrate (the plain landscape takes a file with --scenario)")
    files = _cli.file_scenarios(parser, args.scenario_files, _cli.flatten(args.seeds))
    settings: list[Setting] = [(q, r, None) for q, r in (args.setting or [])]
    settings += [tied_setting(x) for xs in (args.x or []) for x in xs]
    try:
        plan = plan_landscape(
            layers=args.layers, edges=args.edges, solver=args.solver, settings=settings, scenario=args.scenario,
            seeds=_cli.flatten(args.seeds),
            repetitions=None if None in args.repetition else _cli.flatten(args.repetition),
            overrides={f: getattr(args, f) for f in CONDITION_FIELDS if getattr(args, f) is not None},
            product=args.product, calibrate=args.calibrate, scenarios=[*_cli.flatten(args.scenarios), *files],
            env_id=args.env_id, presets=args.presets)
    except (ValueError, OSError) as exc:
        parser.error(str(exc))
    command = "python scripts/landscape.py " + " ".join(sys.argv[1:] if argv is None else argv)
    with hold_run_dir(args.out, "landscape", on_busy=parser.error), \
            executor_from_arguments(args, parser) as executor:  # one writer per run directory
        run_landscape(plan, executor, args.out, command, echo=print, bar=tqdm)
    return 0
