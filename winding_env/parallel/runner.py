"""An ordered map over any ``concurrent.futures.Executor`` that survives lost workers.

:func:`run_jobs` submits every item (a *job*), returns the results in input order and resubmits an item
whose worker was lost (a killed process breaks a local process pool: ``BrokenExecutor``; dask
gives up on a task with ``KilledWorker``), at most ``retries`` times per item. An exception raised
by the function itself is not retried (a repetition is deterministic: it would fail again); it
cancels what is still pending and propagates, with a note naming the item.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable, Iterable
from concurrent.futures import FIRST_COMPLETED, CancelledError, Executor, Future, wait
from concurrent.futures.process import BrokenProcessPool
from concurrent.futures.thread import BrokenThreadPool
from typing import TypeVar

logger = logging.getLogger(__name__)

#: Times an item is resubmitted after losing its worker before :func:`run_jobs` gives up.
DEFAULT_RETRIES = 2

T = TypeVar("T")
R = TypeVar("R")


class WorkerLostError(RuntimeError):
    """An item lost its worker more often than the retries allow."""


def is_worker_lost(exc: BaseException) -> bool:
    """Whether ``exc`` means that the worker running the job died (rather than the job failing)."""
    if isinstance(exc, BrokenProcessPool | BrokenThreadPool):
        return True
    if sys.modules.get("distributed") is not None:  # imported (and not blocked) here
        from distributed.scheduler import KilledWorker

        return isinstance(exc, KilledWorker)
    return False


def run_jobs(
    executor: Executor,
    fn: Callable[[T], R],
    items: Iterable[T],
    *,
    retries: int = DEFAULT_RETRIES,
    progress: Callable[[], object] | None = None,
    on_result: Callable[[int, R], object] | None = None,
) -> list[R]:
    """``[fn(item) for item in items]`` on ``executor``, in input order, resubmitting lost items.

    Args:
        executor: Where to run (see :func:`winding_env.parallel.make_executor`). To survive a
            killed process, an executor must be able to take new work after losing a worker: the
            ``process`` executor replaces its broken pool, dask reschedules by itself (a task it
            gave up on counts one retry here); a plain ``ProcessPoolExecutor`` cannot.
        fn: A picklable (module-level) function of one item.
        items: The inputs; each one is a job.
        retries: Resubmissions allowed per item after its worker was lost (every item in flight
            in a local pool that broke counts one).
        progress: Called with no argument each time an item completes (in completion order),
            e.g. ``tqdm(...).update``.
        on_result: Called as ``on_result(index, result)`` once per item, in input order, as soon
            as that item and every one before it are done (e.g. to append it to a log).

    Returns:
        The results, ``results[i] = fn(items[i])``.

    Raises:
        ValueError: If ``retries < 0``.
        WorkerLostError: If an item lost its worker more than ``retries`` times, or the executor
            cannot take work any more.
        Exception: Whatever ``fn`` raised for an item (with a note naming the item).
    """
    if retries < 0:
        raise ValueError(f"retries must be >= 0, got {retries}")
    work = list(items)
    n = len(work)
    missing = object()
    results: list[object] = [missing] * n
    attempts = [0] * n
    pending: dict[Future[R], int] = {}

    def submit(i: int) -> None:
        try:
            pending[executor.submit(fn, work[i])] = i
        except RuntimeError as exc:
            if not is_worker_lost(exc):
                raise
            raise WorkerLostError(
                f"the executor {type(executor).__name__} is broken and cannot replace its workers ({exc}); "
                "use make_executor('process', ...)"
            ) from exc

    delivered = 0
    try:
        for i in range(n):
            submit(i)
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in sorted(done, key=pending.__getitem__):
                i = pending.pop(future)
                exc: BaseException | None = CancelledError() if future.cancelled() else future.exception()
                if exc is None:
                    results[i] = future.result()
                    if progress is not None:
                        progress()
                elif is_worker_lost(exc):
                    attempts[i] += 1
                    if attempts[i] > retries:
                        raise WorkerLostError(
                            f"item {i} of {n} lost its worker {attempts[i]} times (retries={retries}): {exc}"
                        ) from exc
                    logger.warning("item %d of %d lost its worker (%s): resubmitting (retry %d of %d)",
                                   i, n, exc, attempts[i], retries)
                    submit(i)
                else:
                    exc.add_note(f"raised by item {i} of {n}: {work[i]!r}")
                    raise exc
            while delivered < n and results[delivered] is not missing:
                if on_result is not None:
                    on_result(delivered, results[delivered])  # type: ignore[arg-type]
                delivered += 1
    finally:
        for future in pending:
            future.cancel()
    return results  # type: ignore[return-value]
