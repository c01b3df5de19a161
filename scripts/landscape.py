#!/usr/bin/env python
"""Run TetraWinding-v0 once per weight setting and print the KPIs: how the weights shape the task.

Examples:
    python scripts/landscape.py --layers 1
    python scripts/landscape.py --setting 1,1 --setting 100,0.01 --setting 1000,0.01

Each ``--setting Q,R`` applies ``diag(Q) = Q I3`` and ``diag(R) = R I6``. Results go to
``OUT/landscape.json`` and ``OUT/landscape.csv``.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import winding_env  # noqa: E402,F401  (registers TetraWinding-v0)
from scripts import _cli  # noqa: E402
from winding_env.conditions import LIMITS  # noqa: E402
from winding_env.nmpc import SOLVERS  # noqa: E402

DEFAULT_SETTINGS = ["1,1", "10,1", "100,1", "100,0.1", "10,0.01", "100,0.01", "100,0.001", "1000,0.01", "1e6,1e-6"]
COLUMNS = ["rmse_mm", "max_error_mm", "mean_error_mm", "rms_du", "sat_ratio", "control_effort",
           "solve_time_ms_mean", "solve_time_ms_median", "solve_time_ms_p99", "solver_failures", "n_steps"]


def parse_setting(text: str) -> tuple[float, float]:
    """``"Q,R"`` -> (Q, R), within the bounds of the action space."""
    return _cli.weight_setting(text)


def evaluate(env: gym.Env, q: float, r: float, seed: int) -> dict:
    """One repetition with diag(Q) = q, diag(R) = r: KPIs, e, wall time."""
    start = time.perf_counter()
    obs, info = env.reset(seed=seed, options={"Q": [q] * 3, "R": [r] * 6})
    wall = time.perf_counter() - start
    return {"Q": q, "R": r, "wall_s": wall, "targets_met": bool(info["targets_met"]),
            "e": [float(x) for x in obs], **{k: info["kpi"][k] for k in COLUMNS}}


def print_table(rows: list[dict]) -> None:
    """A fixed-width table of the rows."""
    head = (f"{'Q':>8} {'R':>8} {'RMSE':>8} {'max':>8} {'RMSdu':>8} {'sat':>6} {'effort':>8} {'solve med':>9} "
            f"{'p99':>7} {'fail':>5} {'steps':>6} {'wall s':>7} met")
    print(head)
    for row in rows:
        print(f"{row['Q']:8.3g} {row['R']:8.3g} {row['rmse_mm']:8.3f} {row['max_error_mm']:8.3f} {row['rms_du']:8.4f} "
              f"{row['sat_ratio']:6.3f} {row['control_effort']:8.1f} {row['solve_time_ms_median']:9.2f} "
              f"{row['solve_time_ms_p99']:7.2f} {row['solver_failures']:5d} {row['n_steps']:6d} {row['wall_s']:7.2f} "
              f"{'yes' if row['targets_met'] else 'no'}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--layers", type=_cli.layers, default=1, help="winding layers (default 1: the short task)")
    parser.add_argument("--edges", type=_cli.edges, default=None, help="keep only the first N edges")
    parser.add_argument("--setting", type=parse_setting, action="append", help="Q,R (repeatable)")
    parser.add_argument("--solver", choices=SOLVERS, default=None, help="NMPC backend (default: the env's)")
    parser.add_argument("--payload-mass", type=_cli.float_in(*LIMITS["payload_mass"], unit="kg"), default=None,
                        help="TCP payload, kg (env default 1)")
    parser.add_argument("--servo-bandwidth", type=_cli.float_in(*LIMITS["servo_bandwidth"], unit="rad/s"),
                        default=None, help="servo bandwidth, rad/s (env default 250)")
    parser.add_argument("--seed", type=_cli.seed, default=0)
    parser.add_argument("--out", type=_cli.output_dir, default=Path("runs/landscape"))
    args = parser.parse_args(argv)
    _cli.check_env(parser, {"--layers": ("layers", args.layers), "--edges": ("edges", args.edges),
                            "--payload-mass": ("payload_mass", args.payload_mass),
                            "--servo-bandwidth": ("servo_bandwidth", args.servo_bandwidth)})
    settings = args.setting or [parse_setting(s) for s in DEFAULT_SETTINGS]
    kwargs = {"layers": args.layers, "edges": args.edges}
    if args.solver:
        kwargs["solver"] = args.solver
    for name in ("payload_mass", "servo_bandwidth"):
        if getattr(args, name) is not None:
            kwargs[name] = getattr(args, name)
    env = gym.make("TetraWinding-v0", **kwargs)
    rows = [evaluate(env, q, r, args.seed) for q, r in tqdm(settings, desc="repetitions", unit="rep")]
    env.close()
    print_table(rows)
    print(f"wall time per repetition: median {np.median([r['wall_s'] for r in rows]):.2f} s")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "landscape.json").write_text(json.dumps({"env": kwargs, "rows": rows}, indent=2))
    with open(args.out / "landscape.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=[k for k in rows[0] if k != "e"])
        writer.writeheader()
        writer.writerows([{k: v for k, v in r.items() if k != "e"} for r in rows])
    print(f"wrote {args.out / 'landscape.json'} and {args.out / 'landscape.csv'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
