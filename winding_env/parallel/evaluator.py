"""Evaluate NMPC weight settings, one repetition each, on any executor (sensitivity runs, BO batches)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from winding_env.parallel.executors import ProcessExecutor, SerialExecutor, _check_workers
from winding_env.parallel.runner import DEFAULT_RETRIES, run_tasks
from winding_env.parallel.tasks import RepetitionTask, prepare_env, run_repetition_task, warm_up

Evaluation = tuple[NDArray[np.float32], dict[str, Any]]


class WeightEvaluator:
    """Evaluates batches of weight settings on workers that keep their environment between batches.

    Use it as a context manager when evaluating several batches (BO iterations), so that the
    workers' start-up (imports, environment, NMPC) is paid once. Without ``executor``, it starts
    its own: ``workers=1`` runs in this process, more a local process pool; the environments are
    built at once (in the background for the pool).

    Args:
        env_kwargs: Keyword arguments of ``gym.make("TetraWinding-v0", ...)`` (e.g. ``layers=1``).
        workers: Worker processes of its own executor; 1 evaluates serially in this process.
        executor: Run on this executor instead (e.g. ``make_executor("dask", ...)``); it is not
            shut down by :meth:`close`, and ``workers`` is then ignored.
        retries: Resubmissions per setting whose worker was lost (see :func:`run_tasks`).

    Raises:
        ValueError: If ``workers < 1`` or ``retries < 0``.
    """

    def __init__(
        self,
        env_kwargs: dict[str, Any] | None = None,
        workers: int = 2,
        *,
        executor: Executor | None = None,
        retries: int = DEFAULT_RETRIES,
    ) -> None:
        _check_workers(workers)
        if retries < 0:
            raise ValueError(f"retries must be >= 0, got {retries}")
        self.env_kwargs = dict(env_kwargs or {})
        self.workers = workers
        self.retries = retries
        self._owned = executor is None
        self._executor: Executor | None
        if executor is not None:
            self._executor = executor
        elif workers == 1:
            prepare_env(self.env_kwargs)
            self._executor = SerialExecutor()
        else:
            self._executor = ProcessExecutor(workers, initializer=warm_up, initargs=(self.env_kwargs,))

    def evaluate(
        self,
        weight_list: Sequence[tuple[ArrayLike, ArrayLike]],
        *,
        on_result: Callable[[int, Evaluation], object] | None = None,
    ) -> list[Evaluation]:
        """One repetition per ``(diag Q, diag R)``; ``(obs, info without "trajectory")`` in input order.

        Args:
            weight_list: Weight settings, each ``(diag Q (3,), diag R (6,))`` within the bounds.
            on_result: Called as ``on_result(index, (obs, info))`` once per setting, in input order,
                as the results come in.
        """
        if self._executor is None:
            raise RuntimeError("the evaluator is closed")
        tasks = [RepetitionTask.from_weights(self.env_kwargs, q, r) for q, r in weight_list]

        def convert(i: int, result: Any) -> None:
            if on_result is not None:
                on_result(i, _evaluation(result))

        results = run_tasks(self._executor, run_repetition_task, tasks, retries=self.retries, on_result=convert)
        return [_evaluation(r) for r in results]

    def close(self) -> None:
        """Stop its own workers and close their environments (idempotent)."""
        if self._executor is not None and self._owned:
            self._executor.shutdown()
        self._executor = None

    def __enter__(self) -> WeightEvaluator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _evaluation(result: Any) -> Evaluation:
    return np.asarray(result.obs, dtype=np.float32), result.info


def evaluate_weights(
    weight_list: Sequence[tuple[ArrayLike, ArrayLike]],
    env_kwargs: dict[str, Any] | None = None,
    workers: int = 2,
    *,
    executor: Executor | None = None,
    retries: int = DEFAULT_RETRIES,
) -> list[Evaluation]:
    """Run one repetition per ``(diag Q, diag R)`` and return ``(observation, info)`` in input order.

    A one-shot :class:`WeightEvaluator` (its own workers start and stop within the call).

    Args:
        weight_list: Weight settings, each ``(diag Q (3,), diag R (6,))`` within the bounds.
        env_kwargs: Keyword arguments of ``gym.make("TetraWinding-v0", ...)`` (e.g. ``layers=1``).
        workers: Worker processes; 1 runs serially in this process. More workers than settings
            or than CPU cores are not useful. Ignored with ``executor``.
        executor: Run on this executor (left running) instead of starting one.
        retries: Resubmissions per setting whose worker was lost.

    Returns:
        ``[(obs, info)]`` where ``info`` is the env's info without ``"trajectory"``.

    Raises:
        ValueError: If ``workers < 1`` or ``retries < 0``.
    """
    _check_workers(workers)
    if not weight_list:
        return []
    n = workers if executor is not None else min(workers, len(weight_list))
    with WeightEvaluator(env_kwargs, workers=n, executor=executor, retries=retries) as evaluator:
        return evaluator.evaluate(weight_list)
