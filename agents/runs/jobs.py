"""A whole tuning run as a small, picklable job: independent runs (ILC variants, BO seeds) on any executor.

:func:`run_tuning_job` builds the tuner a :class:`TuningJob` names, runs it on the worker's warm
env for the job's configuration (:func:`winding_env.parallel.with_warm_env`), appends every
evaluation to the job's run log (created, and checked against an older one, by the caller with
:func:`agents.runs.log.open_run_log`; a log with records is replayed first) and saves the trajectories
the caller will draw to ``.npz`` files (``<trajectories>/<index>.npz``). It returns the result as
a dict (:meth:`agents.base.TuningResult.to_dict`), small enough to travel back from a worker.
"""

from __future__ import annotations

from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.records import Evaluation
from agents.runs.lock import hold_log
from agents.runs.log import RunLog

#: What a job may keep the trajectories of: every law repetition but probes ("candidates"), the
#: best evaluation ("best"), the last one but probes ("last_candidate").
KEEP = ("candidates", "best", "last_candidate")


@dataclass(frozen=True)
class TuningJob:
    """One tuning run.

    Attributes:
        name: Label of the run (results, file names).
        tuner: ``"ilc"`` or ``"bo"``.
        config: Keyword arguments of the tuner's config (``ILCConfig`` / ``BOConfig``).
        env_kwargs: ``gym.make`` keyword arguments of the env.
        seed: Seed of the run.
        budget: Evaluations (None: the tuner's own stopping rule).
        log_path: The run log (with ``log_header``), or None.
        log_header: The header the log was opened with.
        trajectories: Directory for the kept trajectories, or None.
        keep: Which trajectories to keep (:data:`KEEP`).
        env_id: The registered env (``TetraWinding-v0`` or ``-v1``): the worker's env is v0's with
            :func:`winding_env.version_kwargs` of it and ``env_kwargs`` (what ``gym.make(env_id)`` builds).
    """

    name: str
    tuner: str
    config: dict[str, Any]
    env_kwargs: dict[str, Any]
    seed: int
    budget: int | None = None
    log_path: str | None = None
    log_header: dict[str, Any] = field(default_factory=dict)
    trajectories: str | None = None
    keep: str = "candidates"
    env_id: str = "TetraWinding-v0"

    def __post_init__(self) -> None:
        if self.tuner not in ("ilc", "bo"):
            raise ValueError(f"tuner must be 'ilc' or 'bo', got {self.tuner!r}")
        if self.keep not in KEEP:
            raise ValueError(f"keep must be one of {KEEP}, got {self.keep!r}")
        from winding_env import version_kwargs

        version_kwargs(self.env_id)  # refuses an unknown id here, not on a worker


class _Keeper:
    """Saves the trajectories of the evaluations a run keeps (a replayed one's is already on disk)."""

    def __init__(self, keep: str, store: Path | None) -> None:
        self.keep, self.store = keep, store
        self.kept: dict[int, str] = {}
        self._best: tuple[int, float] | None = None
        if store is not None:
            store.mkdir(parents=True, exist_ok=True)

    def _save(self, ev: Evaluation, info: dict[str, Any]) -> None:
        if self.store is None:
            return
        path = self.store / f"{ev.index}.npz"
        if "trajectory" in info:
            np.savez_compressed(path, **info["trajectory"])
        self.kept[ev.index] = str(path)

    def __call__(self, ev: Evaluation, info: dict[str, Any]) -> bool:
        if self.keep == "best":
            key = (0 if ev.targets_met else 1, ev.cost)
            if self._best is None or key < self._best:
                self._best = key
                self.kept.clear()
                self._save(ev, info)
        elif ev.purpose != "sensitivity":
            if self.keep == "last_candidate":
                self.kept.clear()
            self._save(ev, info)
        return True


def run_tuning_job(job: TuningJob) -> dict[str, Any]:
    """Run ``job`` (module docstring); ``{"name", "result", "trajectories": {index: npz path}}``."""
    from agents.bo import BOConfig, BOTuner
    from agents.ilc import ILCConfig, ILCTuner
    from winding_env import version_kwargs
    from winding_env.parallel import with_warm_env

    tuner = ILCTuner(ILCConfig(**job.config)) if job.tuner == "ilc" else BOTuner(BOConfig(**job.config))
    keeper = _Keeper(job.keep, None if job.trajectories is None else Path(job.trajectories))
    with nullcontext() if job.log_path is None else hold_log(job.log_path, "tuning run"):  # one writer per log
        log = None if job.log_path is None else RunLog(job.log_path, job.log_header)
        env_kwargs = {**version_kwargs(job.env_id), **job.env_kwargs}
        result = with_warm_env(env_kwargs, lambda env: tuner.run(env, budget=job.budget, seed=job.seed, log=log,
                                                                 callback=keeper))
    return {"name": job.name, "result": result.to_dict(), "trajectories": dict(keeper.kept)}


def load_trajectory(path: str | Path) -> dict[str, np.ndarray]:
    """A trajectory saved by a job."""
    with np.load(path) as data:
        return {k: data[k] for k in data.files}
