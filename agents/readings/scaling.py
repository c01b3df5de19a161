"""How the benchmark scales out: episode throughput per executor, per-task overhead, and a projection.

:func:`measure_scaling` runs one mix of benchmark episodes (ILC variants and baselines under
several scenarios, distinct held-out seeds) with 1 and 2 workers on the local process pool and on
a local dask cluster, in alternating rounds (the machine's speed drifts between batches, so every
configuration gets a share of each drift), each round with fresh logs (nothing replayed). It
reports the medians, checks that every configuration gave the serial KPIs, measures the per-task
overhead of each executor on a trivial task, and projects a 1000-episode benchmark on N workers
from the measured figures with Amdahl's law, the serial fraction ``f`` taken from the measured
2-worker speed-up ``S2 = 1 / (f + (1 - f) / 2)``. The projection assumes one core per worker and
the measured per-episode time; it is labelled as such wherever it is printed.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from agents.benchmark.protocol import EpisodeJob, run_episode
from winding_env.parallel.jobs import DEFAULT_ENV_ID

#: The episode mix: (tuner, scenario); seeds are distinct per episode.
EPISODE_MIX: tuple[tuple[str, str], ...] = (
    ("ilc-monitor", "wear"), ("ilc-monitor", "tension"), ("ilc", "spool"), ("ilc-monitor-ratio", "shift"),
    ("fixed-identity", "random"), ("ilc-monitor", "nominal"), ("ilc", "tension"), ("fixed-identity", "wear"),
)


def episode_jobs(env_kwargs: dict[str, Any], episode_length: int, log_dir: Path,
                 env_id: str = DEFAULT_ENV_ID) -> list[EpisodeJob]:
    """The mix as jobs on ``env_id``, logging into ``log_dir``."""
    return [EpisodeJob(tuner=t, scenario=s, seed=i, env_kwargs=env_kwargs, budget=episode_length + 1,
                       log_path=str(log_dir / f"{t}__{s}__{i}.jsonl"), env_id=env_id)
            for i, (t, s) in enumerate(EPISODE_MIX)]


def _fingerprint(results: Sequence[Any]) -> list[list[Any]]:
    return [[(ev["purpose"], ev["kpi"], ev["e"]) for ev in res.evaluations] for res in results]


def measure_scaling(
    env_kwargs: dict[str, Any],
    episode_length: int = 20,
    rounds: int = 3,
    progress: Callable[[], object] | None = None,
    env_id: str = DEFAULT_ENV_ID,
) -> dict[str, Any]:
    """Throughput of the episode mix on ``env_id`` with 1 and 2 workers, process pool and dask (module docstring).

    Returns:
        A JSON-ready dict: per configuration the median episodes/s and repetitions/s and every
        round's figure, the speed-ups, dask against the pool, the per-task overheads, whether all
        configurations gave the serial KPIs, and the projection.
    """
    from winding_env.parallel import make_executor, run_jobs
    from winding_env.parallel.measure import task_overhead

    configs = [("process", 1), ("process", 2), ("dask", 1), ("dask", 2)]
    with tempfile.TemporaryDirectory(prefix="tetrawinding-scaling-") as tmp:
        root = Path(tmp)
        with make_executor("serial") as serial:
            reference = run_jobs(serial, run_episode, episode_jobs(env_kwargs, episode_length, root / "serial", env_id))
        expected = _fingerprint(reference)
        executors = {c: make_executor(c[0], workers=c[1]) for c in configs}
        times: dict[tuple[str, int], list[float]] = {c: [] for c in configs}
        same = True
        try:
            for c, ex in executors.items():  # warm-up: workers up, envs built, functions imported
                warm = episode_jobs(env_kwargs, episode_length, root / f"warm-{c[0]}-{c[1]}", env_id)
                run_jobs(ex, run_episode, warm)
            for r in range(rounds):
                for c, ex in executors.items():
                    jobs = episode_jobs(env_kwargs, episode_length, root / f"r{r}-{c[0]}-{c[1]}", env_id)
                    start = time.perf_counter()
                    results = run_jobs(ex, run_episode, jobs)
                    times[c].append(time.perf_counter() - start)
                    same = same and _fingerprint(results) == expected
                    if progress is not None:
                        progress()
            overhead = {f"{c[0]}_{c[1]}": task_overhead(ex, n=50).__dict__ for c, ex in executors.items()}
        finally:
            for ex in executors.values():
                ex.shutdown()
    n_episodes = len(EPISODE_MIX)
    reps = n_episodes * (episode_length + 1)
    throughput = {f"{c[0]}_{c[1]}": {
        "episodes_per_s": n_episodes / statistics.median(t), "repetitions_per_s": reps / statistics.median(t),
        "round_s": t} for c, t in times.items()}
    speedup = {kind: statistics.median([a / b for a, b in zip(times[(kind, 1)], times[(kind, 2)], strict=True)])
               for kind in ("process", "dask")}
    dask_vs_process = statistics.median([p / d for p, d in zip(times[("process", 2)], times[("dask", 2)], strict=True)])
    episode_s = statistics.median(times[("process", 1)]) / n_episodes
    f = min(max(2.0 / speedup["process"] - 1.0, 0.0), 1.0)
    projection = {n: 1000 * episode_s * (f + (1.0 - f) / n) for n in (1, 2, 8, 32)}
    return {
        "env_id": env_id, "env": env_kwargs, "episode_length": episode_length, "episodes": n_episodes, "rounds": rounds,
        "mix": [list(m) for m in EPISODE_MIX], "throughput": throughput, "speedup_2_workers": speedup,
        "dask_2_vs_process_2": dask_vs_process, "overhead_s": overhead, "same_kpis_as_serial": same,
        "projection": {"label": "PROJECTION (Amdahl's law from the measured 2-worker speed-up; one core per "
                                "worker, this machine's per-episode time)",
                       "serial_fraction": f, "episode_s": episode_s,
                       "hours_for_1000_episodes": {str(n): t / 3600.0 for n, t in projection.items()}},
    }


def markdown(result: dict[str, Any]) -> str:
    """The throughput table and projection of docs/results/scale_out.md."""
    lines = ["| executor | workers | episodes/s | repetitions/s | speed-up vs 1 worker | per-task overhead ms "
             "(alone / in a batch) |", "|---|---|---|---|---|---|"]
    for key, t in result["throughput"].items():
        kind, workers = key.rsplit("_", 1)
        sp = "1" if workers == "1" else f"{result['speedup_2_workers'][kind]:.2f}x"
        o = result["overhead_s"][key]
        lines.append(f"| {kind} | {workers} | {t['episodes_per_s']:.3f} | {t['repetitions_per_s']:.2f} | {sp} | "
                     f"{1e3 * o['round_trip_s']:.2f} / {1e3 * o['batch_s_per_task']:.2f} |")
    p = result["projection"]
    lines += ["", f"{p['label']}: serial fraction f = {p['serial_fraction']:.3f}, {p['episode_s']:.2f} s an episode:",
              "", "| workers N | 1 | 2 | 8 | 32 |", "|---|---|---|---|---|",
              "| 1000 episodes, hours (projected) | " + " | ".join(f"{h:.2f}" for h in
                                                             p["hours_for_1000_episodes"].values()) + " |"]
    return "\n".join(lines)
