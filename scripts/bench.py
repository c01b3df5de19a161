"""Benchmark the NMPC backends on one repetition of the winding task and print one JSON object.

Runs, on the same reference and in one process (so that timings compare as ratios within one
run on a shared machine):

* three backends: IPOPT (the paper's reference) with its NLP functions evaluated in CasADi's
  virtual machine (``ipopt``) and compiled to C (``ipopt_compiled``: the honest baseline, the
  headline speed-up is against it), and the default fast backend, at four weight settings:
  identity, good (Q=100, R=0.01), aggressive-stable (Q=200, R=0.01: past the servo's stability
  margin but not chaotic) and aggressive (Q=1e3, R=1e-2: chaotic closed loop);
* where IPOPT's solve time goes (good setting, both IPOPT backends): CasADi's NLP functions
  (objective, constraints, gradient, Jacobian, Lagrangian Hessian; IPOPT's own timers) against
  the rest (IPOPT's linear algebra and iterations, CasADi's call overhead);
* IPOPT against itself with a 100x tighter tolerance at the aggressive setting, which measures
  how much the chaotic closed loop amplifies solver round-off (the floor of any agreement claim);
* a profile of the default backend's repetition (NMPC solve, NMPC glue, plant, rollout glue);
* scale-out (:func:`agents.benchmark.scaling.measure_scaling`): a mix of benchmark episodes
  with 1 and 2 workers on the local process pool and on a local dask cluster, in alternating
  rounds; the per-task overhead of each executor; and from those measured figures a projection of
  a 1000-episode benchmark on 1, 2, 8 and 32 workers (Amdahl's law), labelled as a projection.

Usage::

    python scripts/bench.py [--layers 4] [--json] [--rounds 3] [--skip-scale-out]

The first run compiles IPOPT's NLP functions (tens of seconds, cached on disk), before the timed
repetitions.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import casadi  # noqa: E402
import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

import winding_env  # noqa: E402,F401  (registers the id)
from agents.benchmark.scaling import markdown as scaling_markdown  # noqa: E402
from agents.benchmark.scaling import measure_scaling  # noqa: E402
from winding_env.nmpc import ControllerConfig, TrackingNMPC  # noqa: E402

SETTINGS: dict[str, tuple[float, float]] = {
    "identity": (1.0, 1.0),
    "good": (100.0, 0.01),
    "aggressive_stable": (200.0, 0.01),
    "aggressive": (1e3, 1e-2),
}
AGREEMENT_SETTINGS = ("identity", "good", "aggressive_stable")
#: Label of the compiled IPOPT backend in the results (``solver="ipopt", ipopt_compiled=True``).
IPOPT_COMPILED = "ipopt_compiled"
COMPARED = ("rmse_mm", "max_error_mm", "rms_du")
KPI_KEYS = ("rmse_mm", "max_error_mm", "rms_du", "sat_ratio", "solver_failures")


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def _weights(q: float, r: float) -> dict[str, np.ndarray]:
    return {"Q": np.full(3, q), "R": np.full(6, r)}


def _repetition(env: Any, q: float, r: float) -> dict[str, Any]:
    start = time.perf_counter()
    _, info = env.reset(options=_weights(q, r))
    wall = time.perf_counter() - start
    solve_ms = 1e3 * env.unwrapped.last_log.solve_time_s  # wall-clock figures are kept out of info
    traj = info["trajectory"]
    sim_time = float(traj["t"][-1] - traj["t"][0])
    return {
        "solve_ms_median": float(np.median(solve_ms)),
        "solve_ms_p99": float(np.percentile(solve_ms, 99)),
        "solve_ms_max": float(np.max(solve_ms)),
        "repetition_s": wall,
        "rtf": sim_time / wall,
        "n_steps": int(solve_ms.size),
        "kpi": {k: info["kpi"][k] for k in KPI_KEYS},
    }


def _rel(a: float, b: float) -> float:
    return abs(a - b) / max(abs(b), 1e-12)


def _profile(env: Any, q: float, r: float) -> dict[str, float]:
    """Fractions of one repetition's wall time: NMPC solve, NMPC glue, plant, rollout glue."""
    inner = env.unwrapped
    ctrl, plant = inner._controller, inner._plant
    acc = {"controller": 0.0, "plant": 0.0}
    depth = {"controller": 0, "plant": 0}  # plant.step calls tcp_position: count nested calls once

    def timed(fn: Any, key: str) -> Any:
        def wrapper(*args: Any) -> Any:
            depth[key] += 1
            t0 = time.perf_counter()
            try:
                return fn(*args)
            finally:
                depth[key] -= 1
                if depth[key] == 0:
                    acc[key] += time.perf_counter() - t0

        return wrapper

    ctrl.solve = timed(ctrl.solve, "controller")
    plant.step = timed(plant.step, "plant")
    plant.tcp_position = timed(plant.tcp_position, "plant")
    try:
        start = time.perf_counter()
        _, info = env.reset(options=_weights(q, r))
        total = time.perf_counter() - start
    finally:
        del ctrl.solve, plant.step, plant.tcp_position
    solve = float(np.sum(env.unwrapped.last_log.solve_time_s))
    return {
        "repetition_s": total,
        "nmpc": solve / total,
        "nmpc_glue": (acc["controller"] - solve) / total,
        "plant": acc["plant"] / total,
        "glue": (total - acc["controller"] - acc["plant"]) / total,
    }


def _ipopt_split(env: Any, q: float, r: float) -> dict[str, float]:
    """Mean per solve: solve time, time in the NLP functions (IPOPT's stats), IPOPT iterations."""
    backend = env.unwrapped._controller._backend
    nlp_s: list[float] = []
    iterations: list[int] = []
    solve = backend.solve

    def wrapper(*args: Any) -> Any:
        out = solve(*args)
        stats = backend.function.stats()
        nlp_s.append(sum(v for k, v in stats.items() if k.startswith("t_wall_nlp_")))
        iterations.append(int(stats.get("iter_count", 0)))
        return out

    backend.solve = wrapper
    try:
        _, info = env.reset(options=_weights(q, r))
    finally:
        del backend.solve
    solve_ms = 1e3 * float(np.mean(env.unwrapped.last_log.solve_time_s))
    nlp_ms = 1e3 * float(np.mean(nlp_s))
    return {"solve_ms_mean": solve_ms, "nlp_functions_ms_mean": nlp_ms, "rest_ms_mean": solve_ms - nlp_ms,
            "iterations_mean": float(np.mean(iterations))}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--layers", type=int, default=4, help="winding layers of the task (default 4)")
    parser.add_argument("--scale-layers", type=int, default=1,
                        help="layers of the task of the scale-out measurement's benchmark episodes (default 1)")
    parser.add_argument("--scale-episode-length", type=int, default=20,
                        help="steps of each of those episodes (default 20, the benchmark's)")
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds of the scale-out measurement")
    parser.add_argument("--skip-scale-out", action="store_true", help="measure the backends only")
    parser.add_argument("--json", action="store_true", help="print only the JSON object")
    args = parser.parse_args(argv)

    load_start = os.getloadavg()
    default = ControllerConfig().solver
    env_kwargs = {"ipopt": {"solver": "ipopt"}, IPOPT_COMPILED: {"solver": "ipopt", "ipopt_compiled": True},
                  default: {"solver": default}}
    backends = list(env_kwargs)
    steps = len(backends) * len(SETTINGS) + 2 + 1 + 1 + (0 if args.skip_scale_out else 4 * args.rounds)
    progress = tqdm(total=steps, disable=args.json, desc="bench", file=sys.stderr)
    envs = {b: gym.make("TetraWinding-v0", layers=args.layers, **env_kwargs[b]) for b in backends}
    per_setting: dict[str, dict[str, Any]] = {name: {} for name in SETTINGS}
    for name, (q, r) in SETTINGS.items():
        for b in backends:  # interleaved, so that load changes hit every backend alike
            per_setting[name][b] = _repetition(envs[b], q, r)
            progress.update(1)

    split = {b: _ipopt_split(envs[b], *SETTINGS["good"]) for b in ("ipopt", IPOPT_COMPILED)}
    progress.update(2)

    # The chaos floor: IPOPT against IPOPT with a 100x tighter tolerance.
    tight = TrackingNMPC(ControllerConfig(solver="ipopt", tol=1e-10,
                                          tcp_offset=envs["ipopt"].unwrapped.config.controller.tcp_offset))
    envs["ipopt"].unwrapped._controller, saved = tight, envs["ipopt"].unwrapped._controller
    chaos = _repetition(envs["ipopt"], *SETTINGS["aggressive"])
    envs["ipopt"].unwrapped._controller = saved
    progress.update(1)

    profile = _profile(envs[default], *SETTINGS["good"])
    progress.update(1)
    for env in envs.values():
        env.close()
    parallel = None if args.skip_scale_out else measure_scaling(
        {"layers": args.scale_layers}, episode_length=args.scale_episode_length, rounds=args.rounds,
        progress=lambda: progress.update(1))
    progress.close()

    def rel_diff(names: tuple[str, ...], a: str = default, b: str = "ipopt") -> dict[str, float]:
        return {k: max(_rel(per_setting[n][a]["kpi"][k], per_setting[n][b]["kpi"][k]) for n in names) for k in COMPARED}

    def speedup(slow: str, fast: str, setting: str) -> float:
        return per_setting[setting][slow]["solve_ms_median"] / per_setting[setting][fast]["solve_ms_median"]

    primary = {b: per_setting["good"][b] for b in backends}
    all_solves = {b: max(per_setting[n][b]["solve_ms_max"] for n in SETTINGS) for b in backends}
    result = {
        "default_backend": default,
        "compared_backends": backends,
        "layers": args.layers,
        "primary_setting": "good",
        "headline": f"{default} vs {IPOPT_COMPILED}",
        "speedup_vs_ipopt_compiled": speedup(IPOPT_COMPILED, default, "good"),
        "speedup_vs_ipopt": speedup("ipopt", default, "good"),
        "ipopt_compiled_speedup_vs_ipopt": speedup("ipopt", IPOPT_COMPILED, "good"),
        "backends": primary,
        "speedup_vs_ipopt_compiled_per_setting": {n: speedup(IPOPT_COMPILED, default, n) for n in SETTINGS},
        "speedup_vs_ipopt_per_setting": {n: speedup("ipopt", default, n) for n in SETTINGS},
        "ipopt_compiled_speedup_vs_ipopt_per_setting": {n: speedup("ipopt", IPOPT_COMPILED, n) for n in SETTINGS},
        "solve_ms_max_over_settings": all_solves,
        "kpi_rel_diff": rel_diff(AGREEMENT_SETTINGS),
        "kpi_rel_diff_vs_ipopt_compiled": rel_diff(AGREEMENT_SETTINGS, b=IPOPT_COMPILED),
        "kpi_rel_diff_settings": list(AGREEMENT_SETTINGS),
        "kpi_rel_diff_aggressive": rel_diff(("aggressive",)),
        "ipopt_compiled_vs_ipopt_kpi_rel_diff": rel_diff(tuple(SETTINGS), a=IPOPT_COMPILED),
        "ipopt_compiled_same_kpis_as_ipopt": all(
            per_setting[n][IPOPT_COMPILED]["kpi"] == per_setting[n]["ipopt"]["kpi"] for n in SETTINGS
        ),
        "ipopt_time_split_good": split,
        "ipopt_vs_ipopt_tol1e-10_aggressive": {
            k: _rel(chaos["kpi"][k], per_setting["aggressive"]["ipopt"]["kpi"][k]) for k in COMPARED
        },
        "settings": {n: {"Q": q, "R": r, **per_setting[n]} for n, (q, r) in SETTINGS.items()},
        "profile_fractions": profile,
        "scale_out": parallel,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "peak_rss_mb_note": "this process holds three environments (IPOPT, compiled IPOPT, default backend)",
        "machine": {
            "cpu": _cpu_model(),
            "cores": os.cpu_count(),
            "python": platform.python_version(),
            "casadi": casadi.__version__,
            "numpy": np.__version__,
            "gymnasium": gym.__version__,
            "platform": platform.platform(),
            "loadavg_start": load_start,
            "loadavg_end": os.getloadavg(),
        },
    }
    print(json.dumps(result, indent=None if args.json else 2))
    if not args.json:
        print("\n" + markdown_table(result))
        good = result["backends"]
        print(
            f"\n{default} per solve (median, good setting): {result['speedup_vs_ipopt_compiled']:.0f}x faster than "
            f"compiled IPOPT ({good[default]['solve_ms_median']:.3f} ms against "
            f"{good[IPOPT_COMPILED]['solve_ms_median']:.3f} ms), {result['speedup_vs_ipopt']:.0f}x faster than "
            f"plain IPOPT ({good['ipopt']['solve_ms_median']:.3f} ms); compiling makes IPOPT "
            f"{result['ipopt_compiled_speedup_vs_ipopt']:.2f}x faster, same KPIs: "
            f"{result['ipopt_compiled_same_kpis_as_ipopt']}"
        )
        for b, entry in split.items():
            print(
                f"{b}: mean solve {entry['solve_ms_mean']:.3f} ms = NLP functions "
                f"{entry['nlp_functions_ms_mean']:.3f} ms + IPOPT and call overhead {entry['rest_ms_mean']:.3f} ms "
                f"({entry['iterations_mean']:.2f} iterations)"
            )
        if parallel is not None:
            print(f"\nscale-out, {parallel['episodes']} benchmark episodes of {parallel['episode_length'] + 1} "
                  f"repetitions (layers={args.scale_layers}), median of {parallel['rounds']} alternating rounds; "
                  f"same KPIs as serial: {parallel['same_kpis_as_serial']}; dask 2 workers / process 2 workers: "
                  f"{parallel['dask_2_vs_process_2']:.3f}\n")
            print(scaling_markdown(parallel))
    return 0


def markdown_table(result: dict[str, Any]) -> str:
    """The per-setting results as the Markdown table of the README's Performance section."""
    lines = [
        "| setting (Q, R) | backend | solve ms median / p99 / max | repetition s | real-time factor "
        "| RMSE mm | max mm | RMS du rad/s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, entry in result["settings"].items():
        for backend in result["compared_backends"]:
            b = entry[backend]
            k = b["kpi"]
            lines.append(
                f"| {name} ({entry['Q']:g}, {entry['R']:g}) | {backend} | {b['solve_ms_median']:.3f} / "
                f"{b['solve_ms_p99']:.3f} / {b['solve_ms_max']:.2f} | {b['repetition_s']:.2f} | {b['rtf']:.1f} "
                f"| {k['rmse_mm']:.4f} | {k['max_error_mm']:.4f} | {k['rms_du']:.5f} |"
            )
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
