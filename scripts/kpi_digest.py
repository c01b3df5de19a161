#!/usr/bin/env python
"""Print a digest of TetraWinding-v0's results, to check that a change left them bit-identical.

Runs a fixed set of repetitions (the default task at four weight settings, from a stable one to
the chaotic one, plus a short task with measurement noise) and prints, per repetition, the KPIs
that are deterministic functions of the seed and the weights, and one SHA-256 over their exact
bytes and those of the measured trajectory (TCP positions, joint positions, commands, torques).
Run it before and after a change: equal digests mean bit-identical results.

Examples:
    python scripts/kpi_digest.py                 # default task (about 5 s with warm caches)
    python scripts/kpi_digest.py --json          # the digest and KPIs as one JSON object
"""

from __future__ import annotations

import argparse
import hashlib
import json
from typing import Any

import gymnasium as gym
import numpy as np

import winding_env  # noqa: F401  (registers the id)

#: (label, env kwargs, seed, diag Q value, diag R value)
CASES: tuple[tuple[str, dict[str, Any], int, float, float], ...] = (
    ("default identity", {}, 0, 1.0, 1.0),
    ("default good", {}, 0, 100.0, 0.01),
    ("default aggressive-stable", {}, 0, 200.0, 0.01),
    ("default chaotic", {}, 0, 1e3, 1e-2),
    ("short noisy", {"layers": 1, "joint_noise_std": 1e-4}, 3, 23.58, 0.04241),
)
KPI_KEYS = ("rmse_mm", "max_error_mm", "mean_error_mm", "rms_du", "sat_ratio", "control_effort", "solver_failures",
            "n_steps")
TRAJECTORY_KEYS = ("p_meas", "q", "qd", "u", "tau", "saturated", "solver_failed")


def run_case(kwargs: dict[str, Any], seed: int, q: float, r: float) -> tuple[dict[str, float], bytes]:
    """One repetition: its KPIs and the exact bytes of its trajectory."""
    env = gym.make("TetraWinding-v0", **kwargs)
    try:
        obs, info = env.reset(seed=seed, options={"Q": [q] * 3, "R": [r] * 6})
        traj = info["trajectory"]
        blob = np.asarray(obs, dtype=np.float32).tobytes()
        blob += b"".join(np.ascontiguousarray(traj[k]).tobytes() for k in TRAJECTORY_KEYS)
        return {k: info["kpi"][k] for k in KPI_KEYS}, blob
    finally:
        env.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    total = hashlib.sha256()
    rows = []
    for label, kwargs, seed, q, r in CASES:
        kpi, blob = run_case(kwargs, seed, q, r)
        digest = hashlib.sha256(blob + json.dumps(kpi, sort_keys=True).encode()).hexdigest()
        total.update(digest.encode())
        rows.append({"case": label, "env": kwargs, "seed": seed, "Q": q, "R": r, "kpi": kpi, "sha256": digest})
    result = {"digest": total.hexdigest(), "cases": rows}
    if args.json:
        print(json.dumps(result))
        return 0
    for row in rows:
        k = row["kpi"]
        print(f"{row['case']:<26} RMSE {k['rmse_mm']!r:<22} max {k['max_error_mm']!r:<22} "
              f"rms du {k['rms_du']!r:<24} {row['sha256'][:16]}")
    print(f"digest {result['digest']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
