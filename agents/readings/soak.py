"""Soak checks: environments come and go and long runs go on without leaking (Linux: they read ``/proc``).

:func:`lifecycle_check` counts what ``gym.make`` / ``reset`` / ``close`` cycles leave behind (file
descriptors, threads, PyBullet clients); :func:`long_run_check` follows the resident set size over
consecutive repetitions; :func:`run_soak` runs both, reports and writes the figures to a JSON file.
``python scripts/soak.py`` (:mod:`agents.cli.soak`) is the command line; its ``--help`` says what passes.
"""

from __future__ import annotations

import gc
import json
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pybullet as pb

import winding_env  # noqa: F401  (registers the id)
from agents.runs.progress import BarFactory, Echo, log_line, no_bar
from winding_env.parallel.jobs import DEFAULT_ENV_ID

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


def lifecycle_check(cycles: int, env_kwargs: dict[str, Any], progress: Callable[[], None] | None = None,
                    env_id: str = DEFAULT_ENV_ID) -> dict[str, Any]:
    """``cycles`` make/reset/close cycles: what they leave behind.

    One cycle runs first, unmeasured (the first env of a configuration plans and compiles, and imports open
    libraries for good).
    """
    env = gym.make(env_id, **env_kwargs)
    env.reset(seed=0)
    env.close()
    before = _snapshot()
    ids = []
    start = time.perf_counter()
    for _ in range(cycles):
        env = gym.make(env_id, **env_kwargs)
        ids.append(env.unwrapped._plant.client_id)  # type: ignore[attr-defined]  # the PyBullet client it holds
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
                   samples: int = 20, seed: int = 0, progress: Callable[[], None] | None = None,
                   env_id: str = DEFAULT_ENV_ID) -> dict[str, Any]:
    """``repetitions`` consecutive repetitions after ``warmup``: growth of the resident set size."""
    rng = np.random.default_rng(seed)
    env = gym.make(env_id, **env_kwargs)
    try:
        env.reset(seed=seed)
        n_action = env.unwrapped.action_map.n  # type: ignore[attr-defined]  # 9 on v0, 11 on v1
        need_reset = False

        def one() -> dict[str, Any]:
            nonlocal need_reset
            if need_reset:
                need_reset = False
                return env.reset()[1]
            _, _, terminated, truncated, info = env.step(rng.uniform(-1.0, 1.0, n_action))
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


def summary_lines(out: dict[str, Any]) -> list[str]:
    """The report of :func:`run_soak`'s figures: one line per check."""
    lines = []
    if "lifecycle" in out:
        c = out["lifecycle"]
        lines.append(
            f"lifecycle, {c['cycles']} cycles ({c['s_per_cycle']:.2f} s each): file descriptors "
            f"{c['fds_before']} -> {c['fds_after']}, threads {c['threads_before']} -> {c['threads_after']}, "
            f"PyBullet clients {len(c['clients_before'])} -> {len(c['clients_after'])} (ids used "
            f"{c['client_ids_used']}, still connected {c['still_connected']}): {'ok' if c['ok'] else 'LEAK'}")
    if "long_run" in out:
        r = out["long_run"]
        lines.append(
            f"long run, {r['repetitions']} repetitions after {r['warmup']} ({r['s_per_repetition']:.3f} s each, "
            f"{r['aborted_repetitions']} aborted): RSS {r['rss_mb_start']:.1f} -> {r['rss_mb_end']:.1f} MB "
            f"(growth {r['rss_growth_mb']:+.2f} MB, limit {r['rss_limit_mb']:g}; peak {r['rss_peak_mb']:.1f}; "
            f"trend {r['rss_slope_mb_per_100']:+.3f} MB per 100), file descriptors {r['fds_before']} -> "
            f"{r['fds_after']}, threads {r['threads_before']} -> {r['threads_after']}: "
            f"{'ok' if r['ok'] else 'GROWS'}")
    return lines


def run_soak(env_kwargs: dict[str, Any], json_path: Path, cycles: int = 50, repetitions: int = 500, warmup: int = 5,
             rss_limit_mb: float = 20.0, seed: int = 0, echo: Echo = log_line, bar: BarFactory = no_bar,
             env_id: str = DEFAULT_ENV_ID) -> bool:
    """Both checks (a count of 0 skips one), their report, and their figures written to ``json_path``.

    Args:
        env_kwargs: ``gym.make`` keywords of the task.
        json_path: Where the figures go (its directory is created).
        cycles: make/reset/close cycles of :func:`lifecycle_check`.
        repetitions: Consecutive repetitions of :func:`long_run_check`.
        warmup: Repetitions before the RSS baseline.
        rss_limit_mb: Largest RSS growth that passes, MB.
        seed: Seed of the env and of the random actions.
        echo: Where the report goes.
        bar: The progress bars of the checks.
        env_id: The registered env (recorded in the JSON file).

    Returns:
        Whether every check that ran passed.
    """
    out: dict[str, Any] = {"env_id": env_id, "env": env_kwargs, "python_pid": os.getpid()}
    echo(f"{env_id} {env_kwargs}: building the first env (plans and compiles when the caches are cold)")
    if cycles:
        with bar(total=cycles, desc="make/reset/close", unit="cycle") as b:
            out["lifecycle"] = lifecycle_check(cycles, env_kwargs, progress=lambda: b.update(1), env_id=env_id)
    if repetitions:
        with bar(total=repetitions, desc="repetitions", unit="rep") as b:
            out["long_run"] = long_run_check(repetitions, warmup, env_kwargs, rss_limit_mb, seed=seed,
                                             progress=lambda: b.update(1), env_id=env_id)
    ok = all(part["ok"] for key, part in out.items() if key in ("lifecycle", "long_run"))
    out["ok"] = ok
    for line in summary_lines(out):
        echo(line)
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(out, indent=2))
    echo(f"{'passed' if ok else 'FAILED'}; figures in {json_path}")
    return ok
