"""The benchmark protocol: tuners x scenarios x held-out seeds, one equal repetition budget per episode.

An *episode* is one env episode of ``TetraWinding-v0`` under a scenario, reset with a held-out
seed, ``episode_length + 1`` repetitions long (the reset's and every step's: the budget). The
tuner runs it with ``hold=True``: once its own stopping rule fires it keeps its weights, and every
repetition counts, whatever it was for. An episode is an importable, picklable task
(:class:`EpisodeTask`, :func:`run_episode`), so episodes run on any executor of
:mod:`winding_env.parallel`; each writes its evaluations to its own :class:`~agents.runlog.RunLog`
as they complete (on a cluster, the run directory must be on a filesystem the workers share), and
an episode whose log holds evaluations already is replayed and continued (a killed run resumes, a
finished episode is not simulated again).

Tuners (:data:`BUILTIN`): ``fixed-identity`` and ``fixed-nominal-best`` (baselines), ``bo-offline``
and ``bo-offline-tied`` (BO on the nominal plant before the episodes, then fixed: the paper's
Controller 1, in the 9-D diag and the 2-D tied space), ``bo-online`` and ``bo-online-tied`` (BO
in the episode, every repetition one evaluation), ``ilc`` (the paper's law with its stop rule:
hold once met, forever), ``ilc-monitor`` (re-armed whenever a held repetition misses a target),
``ilc-monitor-ratio`` (the same law on log10(Q/R) alone: one sensitivity probe instead of two),
``ilc-monitor-warm`` (the monitoring law started from the nominal-best weights instead of identity:
commissioned offline, then kept inside the targets as the plant changes), ``rl`` (an SB3 policy
trained offline with domain randomisation on training seeds), and any third-party
:class:`agents.base.Tuner` subclass given as ``"package.module:ClassName"``.

*Offline* work (the nominal-best sweep, offline BO, RL training) runs once, on seeds disjoint from
the held-out ones, and its repetitions are reported separately for each tuner that uses it.
"""

from __future__ import annotations

import importlib
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.base import Tuner, TuningResult
from agents.benchmark.metrics import episode_metrics
from agents.runlock import hold_log
from agents.runlog import RunLog

#: The built-in tuners (see the module docstring), in table order.
BUILTIN: tuple[str, ...] = (
    "fixed-identity", "fixed-nominal-best", "bo-offline", "bo-offline-tied", "bo-online", "bo-online-tied",
    "ilc", "ilc-monitor", "ilc-monitor-ratio", "ilc-monitor-warm", "rl",
)

#: What each built-in tuner needs from the offline phase.
NEEDS_OFFLINE: dict[str, str] = {
    "fixed-nominal-best": "nominal-best", "ilc-monitor-warm": "nominal-best", "bo-offline": "bo-offline",
    "bo-offline-tied": "bo-offline-tied", "rl": "rl",
}

#: Held-out seeds of the episodes by default; offline work uses seeds from :data:`OFFLINE_SEED` on.
DEFAULT_SEEDS: tuple[int, ...] = (0, 1, 2, 3, 4)
OFFLINE_SEED = 1000

#: x = log10(Q/R) of the nominal-best sweep (tied weights, Q = 10^(x/2), R = 10^(-x/2)).
NOMINAL_BEST_GRID: tuple[float, ...] = tuple(float(x) for x in np.arange(1.5, 4.51, 0.25))


def load_plugin(spec: str) -> type[Tuner]:
    """The :class:`Tuner` subclass named ``"package.module:ClassName"``.

    Raises:
        ValueError: If the spec is malformed, the module or class is missing, or it is no Tuner.
    """
    if not isinstance(spec, str) or spec.count(":") != 1 or not all(spec.split(":")):
        raise ValueError(f"a tuner plug-in is 'package.module:ClassName', got {spec!r}")
    module_name, class_name = spec.split(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ValueError(f"cannot import tuner module {module_name!r}: {exc}") from exc
    cls = getattr(module, class_name, None)
    if not (isinstance(cls, type) and issubclass(cls, Tuner)):
        raise ValueError(f"{spec!r} is not a subclass of agents.base.Tuner")
    return cls


def make_tuner(name: str, offline: dict[str, Any] | None = None) -> Tuner:
    """A fresh tuner for one episode.

    Args:
        name: A name of :data:`BUILTIN`, or a plug-in ``"package.module:ClassName"`` (built with no
            arguments).
        offline: The offline results the tuner needs (:data:`NEEDS_OFFLINE`): ``{"weights": {"Q",
            "R"}}`` for the fixed ones and ``ilc-monitor-warm`` (its first weights), ``{"model": path}``
            for RL.

    Raises:
        ValueError: On an unknown name or a missing offline result.
    """
    from agents.fixed import FixedWeightsTuner

    need = NEEDS_OFFLINE.get(name)
    if need is not None and not offline:
        raise ValueError(f"tuner {name!r} needs the offline result {need!r}")
    if name == "fixed-identity":
        return FixedWeightsTuner(name=name)
    if name in ("fixed-nominal-best", "bo-offline", "bo-offline-tied"):
        assert offline is not None
        return FixedWeightsTuner(offline["weights"]["Q"], offline["weights"]["R"], name=name)
    if name in ("bo-online", "bo-online-tied"):
        from agents.bo import BOConfig, BOTuner

        tuner: Tuner = BOTuner(BOConfig(param="tied" if name.endswith("tied") else "diag"))
    elif name in ("ilc", "ilc-monitor", "ilc-monitor-ratio", "ilc-monitor-warm"):
        from agents.ilc import ILCConfig, ILCTuner

        start: dict[str, Any] = {}
        if name == "ilc-monitor-warm":
            assert offline is not None
            start = {"initial_q": tuple(offline["weights"]["Q"]), "initial_r": tuple(offline["weights"]["R"])}
        cfg = ILCConfig(monitor=name != "ilc", param="ratio" if name.endswith("ratio") else "tied", **start)
        tuner = ILCTuner(cfg)
    elif name == "rl":
        from dataclasses import replace

        from agents.rl import RLConfig, RLTuner, read_model_metadata

        assert offline is not None
        meta = read_model_metadata(offline["model"])
        saved = RLConfig.from_dict(meta["config"]) if meta is not None else RLConfig()
        # in an episode the policy acts at every repetition: under a changing plant, meeting the targets once
        # does not end the job (the RL tuner refuses the model's training seeds)
        tuner = RLTuner.load(offline["model"], replace(saved, stop_on_targets=False))
    elif ":" in name:
        tuner = load_plugin(name)()
    else:
        raise ValueError(f"unknown tuner {name!r}; built-in: {', '.join(BUILTIN)} (or 'package.module:ClassName')")
    tuner.name = name
    return tuner


@dataclass(frozen=True)
class EpisodeTask:
    """One episode: small, picklable data.

    Attributes:
        tuner: Tuner name (built-in or plug-in).
        scenario: Scenario preset name or its dict form.
        seed: Held-out seed of the episode's ``reset``.
        env_kwargs: The rest of ``gym.make`` 's keyword arguments (task size, targets, ...).
        budget: Repetitions of the episode (``episode_length + 1``).
        log_path: The episode's run log.
        offline: The tuner's offline result (weights, model path), or None.
        label: The tuner's name in results (default ``tuner``; e.g. ``"rl-model"`` for a given policy).
    """

    tuner: str
    scenario: Any
    seed: int
    env_kwargs: dict[str, Any]
    budget: int
    log_path: str
    offline: dict[str, Any] | None = None
    label: str | None = None

    @property
    def name(self) -> str:
        """The tuner's name in results."""
        return self.label or self.tuner

    @property
    def header(self) -> dict[str, Any]:
        """What the episode's log must match to be resumed."""
        return {"kind": "benchmark-episode", "tuner": self.tuner, "scenario": self.scenario, "seed": self.seed,
                "env": self.env_kwargs, "budget": self.budget, "offline": self.offline}


@dataclass
class EpisodeResult:
    """What an episode returns (small: no trajectories).

    Attributes:
        task: The task.
        evaluations: ``Evaluation.to_dict()`` of every repetition.
        metrics: :func:`agents.benchmark.metrics.episode_metrics`.
        summary: The tuner's own summary.
        wall_time_s: Wall time of the episode (replayed evaluations cost none).
        replayed: Evaluations taken from the log instead of simulated.
    """

    task: EpisodeTask
    evaluations: list[dict[str, Any]]
    metrics: dict[str, Any]
    summary: dict[str, Any] = field(default_factory=dict)
    wall_time_s: float = 0.0
    replayed: int = 0


def _episode_env_kwargs(task: EpisodeTask) -> dict[str, Any]:
    return {**task.env_kwargs, "scenario": task.scenario, "episode_length": task.budget - 1}


def run_episode(task: EpisodeTask) -> EpisodeResult:
    """Run (or resume, or replay) one episode on this process's warm env for its configuration."""
    from winding_env.parallel import with_warm_env

    with hold_log(task.log_path, "benchmark episode"):  # a worker its client outlived, or a lost one, may still run it
        log = RunLog(task.log_path, task.header)
        replayed = len(log.evaluations())
        tuner = make_tuner(task.tuner, task.offline)
        start = time.perf_counter()
        result: TuningResult = with_warm_env(
            _episode_env_kwargs(task), lambda env: tuner.run(env, budget=task.budget, seed=task.seed, log=log,
                                                             hold=True)
        )
    evaluations = [ev.to_dict() for ev in result.evaluations]
    targets = task.env_kwargs
    metrics = episode_metrics(evaluations, float(targets.get("rmse_target_mm", 1.0)),
                              float(targets.get("max_error_target_mm", 2.0)))
    return EpisodeResult(task=task, evaluations=evaluations, metrics=metrics, summary=result.summary,
                         wall_time_s=time.perf_counter() - start, replayed=min(replayed, len(evaluations)))


def episode_log_path(out: Path, tuner: str, scenario: str, seed: int) -> Path:
    """Where an episode's log lives in a run directory."""
    safe = tuner.replace(":", "_").replace("/", "_")
    return out / "episodes" / f"{safe}__{scenario}__s{seed}.jsonl"
