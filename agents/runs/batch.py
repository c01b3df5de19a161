"""Batches of independent repetitions for tuners that can propose several at once, on any executor.

A tuner that overrides :meth:`agents.base.Tuner.ask_batch` (BO with ``batch_size > 1``: a batch
of points by scikit-optimize's constant-liar strategy; the ILC: the sensitivity probes of one
round) gets them evaluated together when :meth:`~agents.base.Tuner.run` is given an evaluator:
an :class:`ExecutorEvaluator` runs each as ``reset(options={"Q", "R"})`` of a warm env on the
executor's workers (:mod:`winding_env.parallel`) and returns the outcomes in order. On a plant that
does not change between repetitions (the ``nominal`` scenario, no measurement noise) such a
repetition gives the same KPIs, bit for bit, as the same weights stepped in the tuner's own env,
so a batched run is the same whichever executor runs it (serial, a process pool, dask).

On ``TetraWinding-v1`` (``env_id``) each job's env is ``TetraWinding-v0``'s with v1's keywords
(:func:`winding_env.version_kwargs`: the same configuration ``gym.make("TetraWinding-v1", ...)``
builds). A repetition job resets with ``Q`` and ``R``, so pose weights other than the env's initial
ones travel as that job's ``axis_weight``/``posture_weight`` (the pose ``reset`` runs): a worker then
keeps a warm env per such pose, a cost for the ``diag`` spaces only (the tied ones hold the pose).
"""

from __future__ import annotations

from concurrent.futures import Executor
from typing import Any

#: What an evaluator returns per repetition: (obs, reward, info without trajectory, timing).
Outcome = tuple[list[float], float, dict[str, Any], dict[str, float]]


class ExecutorEvaluator:
    """Independent repetitions of one env configuration on an executor.

    Args:
        executor: Any ``concurrent.futures.Executor`` (:func:`winding_env.parallel.make_executor`).
        env_kwargs: The env's ``gym.make`` keyword arguments (the same as the tuner's env).
        seed: Seed of every repetition's ``reset`` (irrelevant for a deterministic plant).
        env_id: The registered env the tuner's env is (``TetraWinding-v0`` or ``-v1``).

    Raises:
        ValueError: If the configuration's plant changes between repetitions (a scenario other
            than ``nominal``, or measurement noise): its repetitions are not independent.
    """

    def __init__(self, executor: Executor, env_kwargs: dict[str, Any], seed: int | None = None,
                 env_id: str = "TetraWinding-v0") -> None:
        from winding_env import version_kwargs

        scenario = env_kwargs.get("scenario", "nominal")
        if scenario != "nominal" or float(env_kwargs.get("joint_noise_std") or 0.0) > 0.0:
            raise ValueError("batched repetitions need a plant that does not change between them: the 'nominal' "
                             f"scenario and no measurement noise (got scenario={scenario!r}, "
                             f"joint_noise_std={env_kwargs.get('joint_noise_std')})")
        self.executor = executor
        self.env_kwargs = dict(env_kwargs)
        self.seed = seed
        self.env_id = env_id
        self._job_kwargs = {**version_kwargs(env_id), **self.env_kwargs}

    def _kwargs(self, w: dict[str, list[float]]) -> dict[str, Any]:
        """The env keywords of the job of ``w``: the pose, if it has one other than the configured one."""
        if "pose" not in w:
            return self._job_kwargs
        pose = {"axis_weight": float(w["pose"][0]), "posture_weight": float(w["pose"][1])}
        configured = {k: self._job_kwargs.get(k) for k in pose}
        return self._job_kwargs if configured == pose else {**self._job_kwargs, **pose}

    def __call__(self, weights: list[dict[str, list[float]]]) -> list[Outcome]:
        """One repetition per ``{"Q": [...], "R": [...][, "pose": [...]]}``, outcomes in input order."""
        from winding_env.parallel import RepetitionJob, run_jobs, run_repetition_job

        jobs = [RepetitionJob.from_weights(self._kwargs(w), w["Q"], w["R"], seed=self.seed) for w in weights]
        results = run_jobs(self.executor, run_repetition_job, jobs)
        return [(res.obs, res.reward, res.info, res.timing) for res in results]
