"""Run batches of independent repetitions on any ``concurrent.futures.Executor``: here, a local pool, dask.

A repetition depends only on the env's configuration, its weights and its seed (``reset``
restarts the controller's warm start, the QP solver and the servo), so a batch gives the same
results, bit for bit, whichever executor runs it and in whatever order; only the wall-clock
KPIs differ (``solve_time_ms_*``: in ``info["kpi"]`` only with ``wall_clock_kpis=True``).

Executors (:func:`make_executor`; each is a context manager that releases what it started):

* ``make_executor("serial")``: in this process; ``submit`` runs the call inline.
* ``make_executor("process", workers=2)``: a local pool of spawned processes that replaces
  itself when a worker dies.
* ``make_executor("dask", workers=2)``: a ``dask.distributed`` ``LocalCluster`` of single-threaded
  worker processes, started and stopped; ``make_executor("dask", scheduler="tcp://host:8786")``
  connects to a running cluster instead (fails within ``timeout`` seconds, default
  :data:`DEFAULT_CONNECT_TIMEOUT`, with a ``ConnectionError`` naming the address). Needs the
  optional extra: ``pip install 'tetrawinding[distributed]'``.

An executor's unit of work is a *job* (the winding *task* is something else: what the robot
winds). Jobs carry only small data: a frozen :class:`RepetitionJob` ``(env_kwargs, q, r, seed,
trajectory, env_id, pose)`` (``env_id`` a registered id, default ``TetraWinding-v0``; ``pose`` the
two pose weights of ``TetraWinding-v1``, None: the env's initial ones); :func:`run_repetition_job`
runs one in whatever process it lands in and returns a :class:`RepetitionResult` ``(obs, reward,
info, worker)`` (the info without the trajectory unless asked). Each process keeps one warm env per
configuration (keyed by the env id and the canonical JSON of ``env_kwargs``, :func:`env_key`), built
on first use; a first build that had to plan the reference
or compile the NMPC (a cold disk cache on that machine) logs a WARNING naming the worker.

:func:`run_jobs` is the ordered map: results in input order, an optional ``on_result(index,
result)`` called once per item in input order (to append to a log as results come in), and a
job whose worker was lost (process killed) resubmitted up to ``retries`` times (default
:data:`DEFAULT_RETRIES`) before :class:`WorkerLostError`. An exception raised by a job itself is
not retried.

:func:`measure.task_overhead` and :func:`measure.repetition_throughput` measure what an executor
costs.

Example (the main module must be import-safe: workers are spawned)::

    from winding_env.parallel import RepetitionJob, make_executor, run_jobs, run_repetition_job

    if __name__ == "__main__":
        env_kwargs = {"layers": 1, "wall_clock_kpis": False}
        jobs = [RepetitionJob(env_kwargs, q=(100.0,) * 3, r=(r,) * 6) for r in (1e-3, 1e-2, 1e-1)]
        with make_executor("process", workers=2) as executor:   # or "serial", or "dask"
            results = run_jobs(executor, run_repetition_job, jobs,
                               on_result=lambda i, res: print(i, res.info["kpi"]["rmse_mm"]))
        rewards = [res.reward for res in results]
"""

from winding_env.parallel.executors import (
    DEFAULT_CONNECT_TIMEOUT,
    KINDS,
    DaskExecutor,
    ProcessExecutor,
    SerialExecutor,
    make_executor,
)
from winding_env.parallel.jobs import (
    DEFAULT_ENV_ID,
    MAX_WARM_ENVS,
    RepetitionJob,
    RepetitionResult,
    clear_env_cache,
    env_key,
    run_repetition_job,
    with_warm_env,
)
from winding_env.parallel.runner import DEFAULT_RETRIES, WorkerLostError, is_worker_lost, run_jobs

__all__ = [
    "DEFAULT_CONNECT_TIMEOUT",
    "DEFAULT_ENV_ID",
    "DEFAULT_RETRIES",
    "KINDS",
    "MAX_WARM_ENVS",
    "DaskExecutor",
    "ProcessExecutor",
    "RepetitionJob",
    "RepetitionResult",
    "SerialExecutor",
    "WorkerLostError",
    "clear_env_cache",
    "env_key",
    "is_worker_lost",
    "make_executor",
    "run_jobs",
    "run_repetition_job",
    "with_warm_env",
]
