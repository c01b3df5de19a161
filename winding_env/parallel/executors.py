"""Three ``concurrent.futures.Executor``\\ s behind one factory: in this process, a local pool, dask.

:func:`make_executor` returns, for ``kind``:

* ``"serial"``: :class:`SerialExecutor`, which runs each call inline in ``submit``;
* ``"process"``: :class:`ProcessExecutor`, a pool of spawned processes that replaces itself when
  a worker dies (a dead worker breaks a ``ProcessPoolExecutor`` for good);
* ``"dask"``: :class:`DaskExecutor`, a ``dask.distributed`` client's executor, connected to a
  running scheduler or to a ``LocalCluster`` it starts (``pip install 'tetrawinding[distributed]'``).

Each is a context manager: leaving it releases what it started (processes, client, cluster). A pool's
workers also end on their own when the process that started them dies without leaving it (killed by
SIGTERM or SIGKILL): each watches its parent (:data:`ORPHAN_POLL_S`), so that no orphan goes on computing
and writing to a run directory that a ``--resume`` may already be continuing.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from winding_env.parallel.jobs import clear_env_cache

logger = logging.getLogger(__name__)

#: The kinds :func:`make_executor` accepts.
KINDS = ("serial", "process", "dask")

#: Seconds allowed to connect to a dask scheduler before giving up.
DEFAULT_CONNECT_TIMEOUT = 5.0

_INSTALL_HINT = "pip install 'tetrawinding[distributed]'"

#: Seconds between a pool worker's checks that the process that started it is alive.
ORPHAN_POLL_S = 1.0


def _exit_when_orphaned(parent: int, period: float) -> None:
    """Loop of a worker's watch thread: end the worker once its parent is gone (it was re-parented)."""
    while True:
        time.sleep(period)
        if os.getppid() != parent:
            logger.warning("worker %d: the process that started it (%d) is gone; exiting", os.getpid(), parent)
            os._exit(1)


def _start_worker(parent: int, initializer: Callable[..., object] | None, initargs: tuple[Any, ...]) -> None:
    """A pool worker's initializer: start the orphan watch, then the caller's initializer."""
    threading.Thread(target=_exit_when_orphaned, args=(parent, ORPHAN_POLL_S), daemon=True,
                     name="orphan-watch").start()
    if initializer is not None:
        initializer(*initargs)


def _check_workers(workers: int) -> int:
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    return workers


class SerialExecutor(Executor):
    """Runs every call in this process, inside ``submit``; the future it returns is already done.

    ``shutdown`` closes the warm environments of this process (:func:`jobs.clear_env_cache`).
    """

    def __init__(self) -> None:
        self._shutdown = False

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future[Any]:
        if self._shutdown:
            raise RuntimeError("cannot schedule new futures after shutdown")
        future: Future[Any] = Future()
        future.set_running_or_notify_cancel()
        try:
            future.set_result(fn(*args, **kwargs))
        except Exception as exc:  # noqa: BLE001 - delivered through the future, as a pool would
            future.set_exception(exc)
        return future

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        if not self._shutdown:
            self._shutdown = True
            clear_env_cache()


class ProcessExecutor(Executor):
    """A local pool of spawned worker processes that replaces itself when a worker dies.

    A worker killed mid-task fails every task in flight with ``BrokenProcessPool`` (the pool
    cannot tell which one it was running); the next ``submit`` starts a fresh pool, so that
    :func:`winding_env.parallel.run_jobs` can resubmit them. Workers are spawned, not forked
    (PyBullet clients and CasADi solvers do not survive a fork): the caller's main module must be
    import-safe (``if __name__ == "__main__":``).

    Args:
        workers: Worker processes.
        initializer: Called in every new worker process (also in those of a replacement pool), after the
            worker has started watching its parent (it exits within :data:`ORPHAN_POLL_S` of its parent's death).
        initargs: Its arguments.

    Raises:
        ValueError: If ``workers < 1``.
    """

    def __init__(
        self, workers: int, *, initializer: Callable[..., object] | None = None, initargs: tuple[Any, ...] = ()
    ) -> None:
        self.workers = _check_workers(workers)
        self._initializer = initializer
        self._initargs = initargs
        self._lock = threading.Lock()
        self._pool: ProcessPoolExecutor | None = self._new_pool()
        #: How many times the pool was replaced after a worker died.
        self.restarts = 0

    def _new_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            max_workers=self.workers, mp_context=mp.get_context("spawn"),
            initializer=_start_worker, initargs=(os.getpid(), self._initializer, self._initargs),
        )

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future[Any]:
        with self._lock:
            if self._pool is None:
                raise RuntimeError("cannot schedule new futures after shutdown")
            try:
                return self._pool.submit(fn, *args, **kwargs)
            except BrokenProcessPool as exc:
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = self._new_pool()
                self.restarts += 1
                logger.warning("a worker process died (%s): started a new pool of %d workers (restart %d)",
                               exc, self.workers, self.restarts)
                return self._pool.submit(fn, *args, **kwargs)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        with self._lock:
            pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=wait, cancel_futures=cancel_futures)


def _import_distributed() -> Any:
    try:
        import distributed
    except ImportError as exc:
        raise ImportError(f"the dask executor needs dask.distributed: {_INSTALL_HINT}") from exc
    return distributed


class DaskExecutor(Executor):
    """The executor of a ``dask.distributed.Client`` (``client.get_executor(pure=False)``).

    Connects to the scheduler at ``scheduler``, or starts a ``LocalCluster`` of ``workers``
    single-threaded worker processes (no dashboard) and stops it on shutdown. Every submission
    is a new task (``pure=False``: a resubmitted item is not deduplicated into its failed
    predecessor). Dask reschedules the tasks of a worker that died on the others by itself; it
    gives up on a task (``KilledWorker``) after ``distributed.scheduler.allowed-failures`` deaths.
    Remote workers need this package installed and ``TETRAWINDING_CACHE`` where they can write.

    Args:
        scheduler: Address of a running scheduler (``"tcp://host:8786"``), or None for a local cluster.
        workers: Worker processes of the local cluster (ignored with ``scheduler``).
        timeout: Seconds allowed to connect to ``scheduler``.

    Raises:
        ValueError: If ``workers < 1`` or ``timeout <= 0``.
        ConnectionError: If the scheduler cannot be reached within ``timeout`` (names the address).
        ImportError: If ``distributed`` is not installed.
    """

    def __init__(self, scheduler: str | None = None, workers: int = 2,
                 timeout: float = DEFAULT_CONNECT_TIMEOUT) -> None:
        _check_workers(workers)
        if not timeout > 0:
            raise ValueError(f"timeout must be > 0 s, got {timeout!r}")
        distributed = _import_distributed()
        self.scheduler = scheduler
        self._cluster: Any = None
        if scheduler is None:
            self._cluster = distributed.LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                silence_logs=logging.WARNING,  # dask's INFO lines (workers up, comms closed) are not ours to print
            )
            try:
                self.client = distributed.Client(self._cluster, set_as_default=False)
            except BaseException:
                self._cluster.close()
                raise
        else:
            try:
                self.client = distributed.Client(scheduler, timeout=timeout, set_as_default=False)
            except Exception as exc:  # noqa: BLE001 - refused, timed out, or not a dask scheduler
                raise ConnectionError(
                    f"cannot reach the dask scheduler at {scheduler} within {timeout:g} s "
                    f"({type(exc).__name__}: {exc})"
                ) from None
        self._executor = self.client.get_executor(pure=False)
        self._closed = False

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Future[Any]:
        return self._executor.submit(fn, *args, **kwargs)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        if self._closed:
            return
        self._closed = True
        self._executor.shutdown(wait=wait and not cancel_futures)
        self.client.close()
        if self._cluster is not None:
            self._cluster.close()


def make_executor(
    kind: str, workers: int = 2, scheduler: str | None = None, *, timeout: float = DEFAULT_CONNECT_TIMEOUT
) -> Executor:
    """An executor for batches of independent jobs (see :func:`winding_env.parallel.run_jobs`).

    Args:
        kind: ``"serial"`` (in this process), ``"process"`` (local spawned process pool) or
            ``"dask"`` (a ``dask.distributed`` cluster).
        workers: Worker processes of the local pool or of the local dask cluster (ignored by
            ``"serial"``, and by ``"dask"`` with a ``scheduler``).
        scheduler: Address of a running dask scheduler (``"tcp://host:8786"``); only with ``"dask"``.
        timeout: Seconds allowed to connect to ``scheduler``.

    Returns:
        A ``concurrent.futures.Executor``; use it as a context manager to release what it started.

    Raises:
        ValueError: If ``kind`` is unknown, ``workers < 1``, ``timeout <= 0``, or ``scheduler``
            is given for another kind than ``"dask"``.
        ConnectionError: If the dask scheduler cannot be reached within ``timeout``.
        ImportError: If ``kind="dask"`` and ``distributed`` is not installed.
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    _check_workers(workers)
    if scheduler is not None and kind != "dask":
        raise ValueError(f"scheduler is only for kind='dask', got scheduler={scheduler!r} with kind={kind!r}")
    if kind == "serial":
        return SerialExecutor()
    if kind == "process":
        return ProcessExecutor(workers)
    return DaskExecutor(scheduler, workers=workers, timeout=timeout)
