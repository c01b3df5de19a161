"""What an executor costs: per-task overhead on a trivial task, and repetitions per second."""

from __future__ import annotations

import statistics
import time
from collections.abc import Sequence
from concurrent.futures import Executor
from dataclasses import dataclass

from winding_env.parallel.jobs import RepetitionJob, run_repetition_job
from winding_env.parallel.runner import run_jobs


def trivial_task(x: int) -> int:
    """A task that does nothing (module-level, so that workers can import it)."""
    return x


@dataclass(frozen=True)
class Overhead:
    """Seconds an executor adds per task.

    Attributes:
        round_trip_s: Median time of one trivial task submitted alone and waited for.
        batch_s_per_task: Wall time of a batch of trivial tasks through :func:`run_jobs`,
            divided by its size (submission, transport and bookkeeping, pipelined).
    """

    round_trip_s: float
    batch_s_per_task: float


def task_overhead(executor: Executor, n: int = 100) -> Overhead:
    """Time ``n`` trivial tasks one at a time and as one batch, after a warm-up batch.

    Raises:
        ValueError: If ``n < 1``.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    run_jobs(executor, trivial_task, range(n))  # workers started and the function imported
    trips = []
    for i in range(n):
        start = time.perf_counter()
        executor.submit(trivial_task, i).result()
        trips.append(time.perf_counter() - start)
    start = time.perf_counter()
    run_jobs(executor, trivial_task, range(n))
    return Overhead(round_trip_s=statistics.median(trips), batch_s_per_task=(time.perf_counter() - start) / n)


def repetition_throughput(executor: Executor, jobs: Sequence[RepetitionJob], rounds: int = 1) -> float:
    """Repetitions per second of ``jobs`` on ``executor``: median over ``rounds``, after a warm-up round.

    The warm-up round builds the workers' environments, so the number is the steady state of a
    long run (a cold disk cache is paid in the warm-up).

    Raises:
        ValueError: If ``jobs`` is empty or ``rounds < 1``.
    """
    if not jobs or rounds < 1:
        raise ValueError(f"need jobs and rounds >= 1, got {len(jobs)} jobs and rounds={rounds}")
    run_jobs(executor, run_repetition_job, jobs)
    times = []
    for _ in range(rounds):
        start = time.perf_counter()
        run_jobs(executor, run_repetition_job, jobs)
        times.append(time.perf_counter() - start)
    return len(jobs) / statistics.median(times)
