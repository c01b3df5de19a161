#!/usr/bin/env python
"""Soak test: environments come and go and long runs go on without leaking.

Two checks, on a tiny task (``layers=1, edges=1`` by default, about 90 control steps a repetition):

* **lifecycle**: ``--cycles`` times ``gym.make`` / ``reset`` (one repetition) / ``close``; before and after, the
  open file descriptors (``/proc/self/fd``), the Python threads (``threading.active_count()``) and the live
  PyBullet clients (``pybullet.isConnected`` over every client id, and over the ids the envs used). Passes when
  none of the three grew and no env's client is still connected.
* **long run**: ``--repetitions`` consecutive repetitions (``step``, with a ``reset`` whenever an episode ends)
  with seeded random actions, after ``--warmup`` repetitions; the resident set size (``VmRSS`` of
  ``/proc/self/status``) is sampled along. Passes when it grew by less than ``--rss-limit-mb``.

Prints a summary, writes every figure to ``--json`` and exits with status 0 when both checks pass, 1 otherwise.
Linux only (it reads ``/proc``).

Examples:
    python scripts/soak.py                                  # 50 cycles, 500 repetitions
    python scripts/soak.py --cycles 5 --repetitions 50 --json runs/soak/quick.json
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import pybullet as pb  # noqa: E402
from tqdm import tqdm  # noqa: E402

import winding_env  # noqa: E402,F401  (registers the id)
from agents.cli import args as _cli  # noqa: E402

#: PyBullet's client ids run from 0 to its MAX_PHYSICS_CLIENTS (1024) - 1.
MAX_CLIENTS = 1024


def open_fds() -> int:
    """Number of open file descriptors of this process."""
    return len(os.listdir("/proc/self/fd"))


def rss_mb() -> float:
    """Resident set size of this process, MB (``VmRSS``)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc/self/status")


def live_clients() -> list[int]:
    """Ids of the PyBullet clients connected in this process."""
    return [i for i in range(MAX_CLIENTS) if pb.isConnected(physicsClientId=i)]


def _snapshot() -> dict[str, Any]:
    gc.collect()
    return {"fds": open_fds(), "threads": threading.active_count(), "clients": live_clients()}


def lifecycle_check(cycles: int, env_kwargs: dict[str, Any], progress: Callable[[], None] | None = None
                    ) -> dict[str, Any]:
    """``cycles`` make/reset/close cycles: what they leave behind.

    One cycle runs first, unmeasured (the first env of a configuration plans and compiles, and imports open
    libraries for good).
    """
    env = gym.make("TetraWinding-v0", **env_kwargs)
    env.reset(seed=0)
    env.close()
    before = _snapshot()
    ids = []
    start = time.perf_counter()
    for _ in range(cycles):
        env = gym.make("TetraWinding-v0", **env_kwargs)
        ids.append(env.unwrapped._plant.client_id)
        env.reset(seed=0)
        env.close()
        if progress is not None:
            progress()
    wall = time.perf_counter() - start
    after = _snapshot()
    still_connected = sorted({i for i in ids if pb.isConnected(physicsClientId=i)})
    ok = (after["fds"] <= before["fds"] and after["threads"] <= before["threads"] and not still_connected
          and len(after["clients"]) <= len(before["clients"]))
    return {
        "cycles": cycles, "ok": ok, "wall_s": wall, "s_per_cycle": wall / max(cycles, 1),
        "fds_before": before["fds"], "fds_after": after["fds"],
        "threads_before": before["threads"], "threads_after": after["threads"],
        "clients_before": before["clients"], "clients_after": after["clients"],
        "client_ids_used": sorted(set(ids)), "still_connected": still_connected,
    }


def long_run_check(repetitions: int, warmup: int, env_kwargs: dict[str, Any], rss_limit_mb: float,
                   samples: int = 20, seed: int = 0, progress: Callable[[], None] | None = None) -> dict[str, Any]:
    """``repetitions`` consecutive repetitions after ``warmup``: growth of the resident set size."""
    rng = np.random.default_rng(seed)
    env = gym.make("TetraWinding-v0", **env_kwargs)
    try:
        env.reset(seed=seed)
        need_reset = False

        def one() -> dict[str, Any]:
            nonlocal need_reset
            if need_reset:
                need_reset = False
                return env.reset()[1]
            _, _, terminated, truncated, info = env.step(rng.uniform(-1.0, 1.0, 9))
            need_reset = terminated or truncated
            return info

        for _ in range(warmup):
            one()
        gc.collect()
        fds0, threads0, rss0 = open_fds(), threading.active_count(), rss_mb()
        every = max(repetitions // max(samples, 1), 1)
        trace: list[tuple[int, float]] = [(0, rss0)]
        aborted = 0
        start = time.perf_counter()
        for k in range(1, repetitions + 1):
            aborted += one()["aborted"] is not None
            if k % every == 0 or k == repetitions:
                trace.append((k, rss_mb()))
            if progress is not None:
                progress()
        wall = time.perf_counter() - start
        gc.collect()
        rss1 = rss_mb()
        fds1, threads1 = open_fds(), threading.active_count()
    finally:
        env.close()
    x = np.array([k for k, _ in trace], dtype=float)
    y = np.array([r for _, r in trace])
    slope = float(np.polyfit(x, y, 1)[0]) * 100.0 if len(trace) > 2 else 0.0
    growth = rss1 - rss0
    return {
        "repetitions": repetitions, "warmup": warmup, "ok": growth < rss_limit_mb, "rss_limit_mb": rss_limit_mb,
        "rss_mb_start": rss0, "rss_mb_end": rss1, "rss_growth_mb": growth, "rss_peak_mb": float(y.max()),
        "rss_slope_mb_per_100": slope, "rss_trace": trace, "aborted_repetitions": aborted,
        "wall_s": wall, "s_per_repetition": wall / max(repetitions, 1),
        "fds_before": fds0, "fds_after": fds1, "threads_before": threads0, "threads_after": threads1,
    }


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cycles", type=_cli.int_in(0, 10_000), default=50, help="make/close cycles (default 50; 0 skips)")
    p.add_argument("--repetitions", type=_cli.int_in(0, 1_000_000), default=500,
                   help="consecutive repetitions (default 500; 0 skips)")
    p.add_argument("--warmup", type=_cli.int_in(0, 10_000), default=5, help="repetitions before the RSS baseline")
    p.add_argument("--rss-limit-mb", type=_cli.positive, default=20.0, help="largest RSS growth that passes, MB")
    p.add_argument("--layers", type=_cli.layers, default=1, help="winding layers of the task (default 1)")
    p.add_argument("--edges", type=_cli.edges, default=1, help="edges of the task (default 1)")
    p.add_argument("--seed", type=_cli.seed, default=0, help="seed of the env and the actions (default 0)")
    p.add_argument("--json", type=_cli.output_file((".json",), parent_exists=False), default=None,
                   help="where to write the figures (default runs/soak/soak.json)")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run both checks; returns the exit status (0: both pass)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    _cli.check_env(parser, {"--layers": ("layers", args.layers), "--edges": ("edges", args.edges)})
    if not sys.platform.startswith("linux"):
        parser.error("soak.py reads /proc: Linux only")
    kwargs = {"layers": args.layers, "edges": args.edges}
    out: dict[str, Any] = {"env": kwargs, "python_pid": os.getpid()}
    print(f"TetraWinding-v0 {kwargs}: building the first env (plans and compiles when the caches are cold)",
          flush=True)
    if args.cycles:
        with tqdm(total=args.cycles, desc="make/reset/close", unit="cycle", dynamic_ncols=True) as bar:
            out["lifecycle"] = lifecycle_check(args.cycles, kwargs, progress=lambda: bar.update(1))
    if args.repetitions:
        with tqdm(total=args.repetitions, desc="repetitions", unit="rep", dynamic_ncols=True) as bar:
            out["long_run"] = long_run_check(args.repetitions, args.warmup, kwargs, args.rss_limit_mb,
                                             seed=args.seed, progress=lambda: bar.update(1))
    ok = all(part["ok"] for key, part in out.items() if key in ("lifecycle", "long_run"))
    out["ok"] = ok
    if "lifecycle" in out:
        c = out["lifecycle"]
        print(f"lifecycle, {c['cycles']} cycles ({c['s_per_cycle']:.2f} s each): file descriptors "
              f"{c['fds_before']} -> {c['fds_after']}, threads {c['threads_before']} -> {c['threads_after']}, "
              f"PyBullet clients {len(c['clients_before'])} -> {len(c['clients_after'])} (ids used "
              f"{c['client_ids_used']}, still connected {c['still_connected']}): {'ok' if c['ok'] else 'LEAK'}")
    if "long_run" in out:
        r = out["long_run"]
        print(f"long run, {r['repetitions']} repetitions after {r['warmup']} ({r['s_per_repetition']:.3f} s each, "
              f"{r['aborted_repetitions']} aborted): RSS {r['rss_mb_start']:.1f} -> {r['rss_mb_end']:.1f} MB "
              f"(growth {r['rss_growth_mb']:+.2f} MB, limit {r['rss_limit_mb']:g}; peak {r['rss_peak_mb']:.1f}; "
              f"trend {r['rss_slope_mb_per_100']:+.3f} MB per 100), file descriptors {r['fds_before']} -> "
              f"{r['fds_after']}, threads {r['threads_before']} -> {r['threads_after']}: "
              f"{'ok' if r['ok'] else 'GROWS'}")
    path: Path = args.json or Path("runs") / "soak" / "soak.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2))
    print(f"{'passed' if ok else 'FAILED'}; figures in {path}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
