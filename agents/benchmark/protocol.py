"""The benchmark protocol: tuners x scenarios x held-out seeds, one equal repetition budget per episode.

An *episode* is one env episode of a registered env (``TetraWinding-v0`` by default, or
``TetraWinding-v1``: :attr:`EpisodeJob.env_id`) under a scenario, reset with a held-out seed,
``episode_length + 1`` repetitions long (the reset's and every step's: the budget). The tuner runs it
with ``hold=True``: once its own stopping rule fires it keeps its weights, and every repetition counts,
whatever it was for. An episode is an importable, picklable job (:class:`EpisodeJob`,
:func:`run_episode`), so episodes run on any executor of :mod:`winding_env.parallel`; each writes its
evaluations to its own :class:`~agents.runs.log.RunLog` as they complete (on a cluster, the run directory
must be on a filesystem the workers share), and an episode whose log holds evaluations already is
replayed and continued (a killed run resumes, a finished episode is not simulated again).

Tuners (:data:`TUNERS`, one row each: name, factory, offline need; :data:`BUILTIN` their names):
``fixed-identity`` and ``fixed-nominal-best`` (baselines), ``fixed-robust`` (the tied weights of a grid
with the highest in-spec rate over the scenarios' schedules on training seeds:
:func:`agents.benchmark.offline.fixed_robust`), ``bo-offline``
and ``bo-offline-tied`` (BO on the nominal plant before the episodes, then fixed: the paper's
Controller 1, in the 9-D diag and the 2-D tied space), ``bo-online`` and ``bo-online-tied`` (BO
in the episode, every repetition one evaluation), ``ilc`` (the paper's law, ``ILCConfig(law="paper")``, with
its stop rule: hold once met, forever), ``ilc-monitor`` (re-armed whenever a held repetition misses a target),
``ilc-monitor-ratio`` (the same law on log10(Q/R) alone: one sensitivity probe instead of two),
``ilc-monitor-warm`` (the monitoring law started from the nominal-best weights instead of identity:
commissioned offline, then kept inside the targets as the plant changes), ``ilc-safe`` (the same start, the
safe monitoring law of :class:`agents.ilc.ILCConfig` ``safe=True`` in the ratio space: no probes on real parts,
the sweep's sensitivity, steps inside the known-good weights, a fallback to the best weights), ``ilc-robust``
(the robust law for a changing plant, ``ILCConfig(monitor=True)``: its nominal sweep of log10(Q/R), cached per
task, is its offline work, ``"ilc-sweep"``, 25 repetitions counted whether run or found in the cache; it starts at
the sweep's nominal-best setting, :func:`robust_start_x`, and watches the weights it holds, docs/tuners.md; the
convergence map runs its law from its own starts, :attr:`TunerEntry.from_start`), ``rl`` (an SB3 policy
trained offline with domain randomisation on training seeds), ``bo-safe``, ``bo-et`` and ``bo-tv``
(adaptive BO on BoTorch, :mod:`agents.bo.adaptive`: safe, event-triggered reset, forgetting kernel; each
warm-started from the nominal-best sweep and offline tied BO, both on training seeds), ``ff-fixed``
(``fixed-nominal-best`` with the feedforward learner of :mod:`agents.feedforward` beside it: the weights held,
the reference corrected across repetitions; :func:`feedforward_entry` pairs any other row with it), ``ff-robust``
(``ilc-robust`` with the learner, the same offline work), and any third-party :class:`agents.base.Tuner`
subclass given as ``"package.module:ClassName"``. ``oracle`` is no tuner but a bound the benchmark computes
(:data:`COMPUTED`, :mod:`agents.benchmark.oracle`): a grid's best tied weights at every repetition, chosen knowing
its conditions; its evaluations are hypothetical.

*Offline* work (the nominal-best sweep, offline BO, the fixed-robust grid, the robust ILC law's sweep, RL training)
runs once, on seeds disjoint from the held-out ones, and its repetitions are reported separately for each tuner
that uses it.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from agents.base import Tuner, TuningResult
from agents.benchmark.metrics import episode_metrics
from agents.runs.lock import hold_log
from agents.runs.log import RunLog
from winding_env.parallel.jobs import DEFAULT_ENV_ID, check_env_id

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


Offline = dict[str, Any] | None


def _fixed(offline: Offline) -> Tuner:
    from agents.fixed import FixedWeightsTuner

    if offline is None:  # fixed-identity (on v1: identity Q and R, the env's initial pose)
        return FixedWeightsTuner()
    weights = offline["weights"]
    if weights.get("pose") is None:
        return FixedWeightsTuner(weights["Q"], weights["R"])
    return FixedWeightsTuner(weights["Q"], weights["R"], pose=weights["pose"])  # found on v1


def _bo_online(param: str) -> Callable[[Offline], Tuner]:
    def build(offline: Offline) -> Tuner:
        from agents.bo import BOConfig, BOTuner

        return BOTuner(BOConfig(param=param))

    return build


def _ilc(monitor: bool, param: str = "tied", warm: bool = False) -> Callable[[Offline], Tuner]:
    def build(offline: Offline) -> Tuner:
        from agents.ilc import ILCConfig, ILCTuner

        start: dict[str, Any] = {}
        if warm:
            assert offline is not None
            start = {"initial_q": tuple(offline["weights"]["Q"]), "initial_r": tuple(offline["weights"]["R"])}
        return ILCTuner(ILCConfig.paper(monitor=monitor, param=param, **start))

    return build


def robust_start_x(sweep: Any) -> float:
    """The first weights of ``ilc-robust``: the nominal-best rule (:func:`~agents.benchmark.calibration.nominal_best_x`:
    the smallest RMSE among the settings that met every target) on its own nominal sweep (an
    :class:`agents.ilc.sweep.NominalSweep`); the lowest RMSE overall if none met. The sweep's plant and seed are the
    nominal-best sweep's, so on a setting both grids hold it is ``fixed-nominal-best``'s x (3.75 on 1-layer v1)."""
    from agents.benchmark.calibration import nominal_best_x

    rows = [(float(x), bool(m), float(e[0])) for x, e, m in zip(sweep.xs, sweep.errors, sweep.met, strict=True)]
    x = nominal_best_x(rows)  # e_rmse orders the settings as the RMSE does
    return float(x) if x is not None else min(rows, key=lambda r: (r[2], r[0]))[0]


def _ilc_robust(offline: Offline) -> Tuner:
    from agents.ilc import ILCConfig, ILCTuner
    from agents.ilc.sweep import NominalSweep

    assert offline is not None
    sweep = NominalSweep.from_dict(offline["sweep"])
    x = robust_start_x(sweep)
    config = ILCConfig(monitor=True, initial_q=(10.0 ** (x / 2),) * 3, initial_r=(10.0 ** (-x / 2),) * 6)
    return ILCTuner(config, sweep=sweep)


def _ilc_robust_from_start() -> Tuner:
    from agents.ilc import ILCConfig, ILCTuner

    return ILCTuner(ILCConfig())  # the law from the env's weights; its sweep from the cache or run once


def _ilc_safe(offline: Offline) -> Tuner:
    from agents.ilc import ILCConfig, ILCTuner

    assert offline is not None
    w = offline["weights"]
    config = ILCConfig.paper(monitor=True, safe=True, param="ratio", initial_q=tuple(w["Q"]),
                             initial_r=tuple(w["R"]))
    return ILCTuner(config, S=offline["sensitivity"])


#: The tuners that need BoTorch (the ``safebo`` extra).
NEEDS_BOTORCH: tuple[str, ...] = ("bo-safe", "bo-et", "bo-tv")


def _bo_adaptive(variant: str) -> Callable[[Offline], Tuner]:
    def build(offline: Offline) -> Tuner:
        from agents.bo.adaptive import ETBOTuner, SafeBOTuner, TVBOTuner

        cls = {"bo-tv": TVBOTuner, "bo-et": ETBOTuner, "bo-safe": SafeBOTuner}[variant]
        return cls(warm=offline)

    return build


def adaptive_config(variant: str, overrides: Mapping[str, Any]) -> Any:
    """The config of the adaptive BO tuner ``variant`` (:data:`NEEDS_BOTORCH`): its defaults with ``overrides``.

    Raises:
        ValueError: On an unknown variant, an unknown field or a bad value (the config's own check).
    """
    from agents.bo.adaptive.config import ETConfig, SafeConfig, TVConfig

    classes: dict[str, type] = {"bo-tv": TVConfig, "bo-et": ETConfig, "bo-safe": SafeConfig}
    if variant not in classes:
        raise ValueError(f"only the adaptive BO tuners {', '.join(classes)} take a config, got {variant!r}")
    cls = classes[variant]
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(f"{variant}: unknown config field(s) {unknown}; {cls.__name__} has {sorted(known)}")
    return cls(**dict(overrides))


def _bo_adaptive_configured(variant: str) -> Callable[[Offline, Mapping[str, Any]], Tuner]:
    def build(offline: Offline, overrides: Mapping[str, Any]) -> Tuner:
        from agents.bo.adaptive import ETBOTuner, SafeBOTuner, TVBOTuner

        cls: Any = {"bo-tv": TVBOTuner, "bo-et": ETBOTuner, "bo-safe": SafeBOTuner}[variant]
        return cls(adaptive_config(variant, overrides), warm=offline)  # type: ignore[no-any-return]

    return build


def _feedforward(base: str) -> Callable[[Offline], Tuner]:
    """The row ``base`` of :data:`TUNERS` with the feedforward learner beside it (its offline need is the base's)."""
    def build(offline: Offline) -> Tuner:
        from agents.feedforward import FeedforwardTuner

        return FeedforwardTuner(TUNERS[base].build(offline))

    return build


def feedforward_entry(name: str, base: str) -> TunerEntry:
    """A row of :data:`TUNERS`: the row ``base`` (built as the table builds it, with the same offline need) and
    the feedforward learner of :mod:`agents.feedforward` beside it. ``TUNERS`` holds ``ff-fixed``
    (``fixed-nominal-best`` with the learner) and ``ff-robust`` (the robust ILC law with it); any other weight
    tuner is one more such row."""
    return TunerEntry(name, _feedforward(base), offline=TUNERS[base].offline)


def _oracle(offline: Offline) -> Tuner:
    raise ValueError("'oracle' is no tuner: the benchmark computes its episodes from a grid "
                     "(agents.benchmark.oracle.oracle_episodes)")


def _rl(offline: Offline) -> Tuner:
    from dataclasses import replace

    from agents.rl import RLConfig, RLTuner, read_model_metadata

    assert offline is not None
    meta = read_model_metadata(offline["model"])
    saved = RLConfig.from_dict(meta["config"]) if meta is not None else RLConfig()
    # in an episode the policy acts at every repetition: under a changing plant, meeting the targets once
    # does not end the job (the RL tuner refuses the model's training seeds)
    return RLTuner.load(offline["model"], replace(saved, stop_on_targets=False))


@dataclass(frozen=True)
class TunerEntry:
    """One built-in tuner of the benchmark.

    Attributes:
        name: Its name (in results, on the command line).
        build: ``build(offline)`` -> a fresh tuner; ``offline`` is the result of the offline work
            it needs (None when it needs none).
        offline: The offline work it needs (``"nominal-best"``, ``"bo-offline"``,
            ``"bo-offline-tied"``, ``"bo-warm"`` (the sweep and tied BO with their evaluations), ``"fixed-robust"``,
            ``"ilc-sweep"`` (the robust ILC law's nominal sweep), ``"rl"``: :mod:`agents.benchmark.offline`), or None.
        computed: Not a tuner that runs episodes but a bound the benchmark computes (the oracle,
            :mod:`agents.benchmark.oracle`); ``build`` refuses.
        configure: ``configure(offline, overrides)`` -> a fresh tuner whose config is its defaults with
            ``overrides`` (a dict of config fields), for the tuners that take one (the adaptive BO ones: the
            selection study of :mod:`agents.benchmark.hyper`); None: the tuner takes no config.
        from_start: For a tuner with offline work: ``from_start()`` -> its law started from the env's own weights
            without that work (what the convergence map of :mod:`agents.readings.convergence` starts at each of
            its starts); None: the tuner has no such law.
    """

    name: str
    build: Callable[[Offline], Tuner]
    offline: str | None = None
    computed: bool = False
    configure: Callable[[Offline, Mapping[str, Any]], Tuner] | None = None
    from_start: Callable[[], Tuner] | None = None


#: The built-in tuners (see the module docstring), in table order: a new tuner is one row.
TUNERS: dict[str, TunerEntry] = {entry.name: entry for entry in (
    TunerEntry("fixed-identity", _fixed),
    TunerEntry("fixed-nominal-best", _fixed, offline="nominal-best"),
    TunerEntry("fixed-robust", _fixed, offline="fixed-robust"),
    TunerEntry("bo-offline", _fixed, offline="bo-offline"),
    TunerEntry("bo-offline-tied", _fixed, offline="bo-offline-tied"),
    TunerEntry("bo-online", _bo_online("diag")),
    TunerEntry("bo-online-tied", _bo_online("tied")),
    TunerEntry("ilc", _ilc(monitor=False)),
    TunerEntry("ilc-monitor", _ilc(monitor=True)),
    TunerEntry("ilc-monitor-ratio", _ilc(monitor=True, param="ratio")),
    TunerEntry("ilc-monitor-warm", _ilc(monitor=True, warm=True), offline="nominal-best"),
    TunerEntry("ilc-safe", _ilc_safe, offline="nominal-best"),
    TunerEntry("ilc-robust", _ilc_robust, offline="ilc-sweep", from_start=_ilc_robust_from_start),
    TunerEntry("rl", _rl, offline="rl"),
    TunerEntry("bo-safe", _bo_adaptive("bo-safe"), offline="bo-warm", configure=_bo_adaptive_configured("bo-safe")),
    TunerEntry("bo-et", _bo_adaptive("bo-et"), offline="bo-warm", configure=_bo_adaptive_configured("bo-et")),
    TunerEntry("bo-tv", _bo_adaptive("bo-tv"), offline="bo-warm", configure=_bo_adaptive_configured("bo-tv")),
    TunerEntry("oracle", _oracle, computed=True),
)}
TUNERS.update({entry.name: entry for entry in (
    feedforward_entry("ff-fixed", "fixed-nominal-best"),
    feedforward_entry("ff-robust", "ilc-robust"),
)})

def configurable() -> tuple[str, ...]:
    """The built-in tuners that take a config (:attr:`TunerEntry.configure`), in table order."""
    return tuple(name for name, e in TUNERS.items() if e.configure is not None)


#: The built-in tuners' names, in table order.
BUILTIN: tuple[str, ...] = tuple(TUNERS)

#: What each built-in tuner needs from the offline phase (the tuners that need something).
NEEDS_OFFLINE: dict[str, str] = {name: e.offline for name, e in TUNERS.items() if e.offline is not None}

#: The names whose episodes the benchmark computes instead of running a tuner (the oracle).
COMPUTED: frozenset[str] = frozenset(name for name, e in TUNERS.items() if e.computed)


def make_tuner(name: str, offline: dict[str, Any] | None = None, config: Mapping[str, Any] | None = None) -> Tuner:
    """A fresh tuner for one episode.

    Args:
        name: A name of :data:`TUNERS`, or a plug-in ``"package.module:ClassName"`` (built with no
            arguments).
        offline: The offline results the tuner needs (:data:`NEEDS_OFFLINE`): ``{"weights": {"Q",
            "R"}}`` for the fixed ones and ``ilc-monitor-warm`` (its first weights), ``{"model": path}``
            for RL.
        config: Overrides of the tuner's config fields (only for the tuners with
            :attr:`TunerEntry.configure`); None: its defaults, as the benchmark runs it.

    Raises:
        ValueError: On an unknown name, a missing offline result, or a config the tuner does not take.
    """
    entry = TUNERS.get(name)
    if config is not None and (entry is None or entry.configure is None):
        raise ValueError(f"tuner {name!r} takes no config (only {', '.join(configurable())} do)")
    if entry is not None:
        if entry.offline is not None and not offline:
            raise ValueError(f"tuner {name!r} needs the offline result {entry.offline!r}")
        given = offline if entry.offline is not None else None
        tuner = entry.build(given) if config is None else entry.configure(given, config)  # type: ignore[misc]
    elif ":" in name:
        tuner = load_plugin(name)()
    else:
        raise ValueError(f"unknown tuner {name!r}; built-in: {', '.join(BUILTIN)} (or 'package.module:ClassName')")
    tuner.name = name
    return tuner


@dataclass(frozen=True)
class EpisodeJob:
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
        env_id: The registered env (default ``TetraWinding-v0``); in the log's header unless it is v0's, so
            that the logs of v0 runs made before the id existed still resume.
        config: Overrides of the tuner's config fields (:func:`make_tuner`), or None (its defaults, what the
            benchmark runs); in the log's header only when given.
    """

    tuner: str
    scenario: Any
    seed: int
    env_kwargs: dict[str, Any]
    budget: int
    log_path: str
    offline: dict[str, Any] | None = None
    label: str | None = None
    env_id: str = DEFAULT_ENV_ID
    config: dict[str, Any] | None = None

    def __post_init__(self) -> None:
        check_env_id(self.env_id)

    @property
    def name(self) -> str:
        """The tuner's name in results."""
        return self.label or self.tuner

    @property
    def header(self) -> dict[str, Any]:
        """What the episode's log must match to be resumed."""
        header = {"kind": "benchmark-episode", "tuner": self.tuner, "scenario": self.scenario, "seed": self.seed,
                  "env": self.env_kwargs, "budget": self.budget, "offline": self.offline}
        if self.env_id != DEFAULT_ENV_ID:
            header["env_id"] = self.env_id
        return header if self.config is None else {**header, "config": self.config}


@dataclass
class EpisodeResult:
    """What an episode returns (small: no trajectories).

    Attributes:
        job: The episode's job.
        evaluations: ``Evaluation.to_dict()`` of every repetition.
        metrics: :func:`agents.benchmark.metrics.episode_metrics`.
        summary: The tuner's own summary.
        wall_time_s: Wall time of the episode (replayed evaluations cost none).
        replayed: Evaluations taken from the log instead of simulated.
        tuner_time_s: The tuner's own compute in it (:attr:`agents.base.TuningResult.tuner_time_s`; replayed
            evaluations cost it too: the tuner asks and is told again).
    """

    job: EpisodeJob
    evaluations: list[dict[str, Any]]
    metrics: dict[str, Any]
    summary: dict[str, Any] = field(default_factory=dict)
    wall_time_s: float = 0.0
    replayed: int = 0
    tuner_time_s: float = 0.0

def _episode_env_kwargs(job: EpisodeJob) -> dict[str, Any]:
    return {**job.env_kwargs, "scenario": job.scenario, "episode_length": job.budget - 1}


def run_episode(job: EpisodeJob) -> EpisodeResult:
    """Run (or resume, or replay) one episode on this process's warm env for its configuration."""
    from winding_env.parallel import with_warm_env

    with hold_log(job.log_path, "benchmark episode"):  # a worker its client outlived, or a lost one, may still run it
        log = RunLog(job.log_path, job.header)
        replayed = len(log.evaluations())
        tuner = make_tuner(job.tuner, job.offline, job.config)
        start = time.perf_counter()
        result: TuningResult = with_warm_env(
            _episode_env_kwargs(job), lambda env: tuner.run(env, budget=job.budget, seed=job.seed, log=log,
                                                            hold=True), env_id=job.env_id
        )
    evaluations = [ev.to_dict() for ev in result.evaluations]
    targets = job.env_kwargs
    metrics = episode_metrics(evaluations, float(targets.get("rmse_target_mm", 1.0)),
                              float(targets.get("max_error_target_mm", 2.0)))
    return EpisodeResult(job=job, evaluations=evaluations, metrics=metrics, summary=result.summary,
                         wall_time_s=time.perf_counter() - start, replayed=min(replayed, len(evaluations)),
                         tuner_time_s=result.tuner_time_s)


def episode_log_path(out: Path, tuner: str, scenario: str, seed: int) -> Path:
    """Where an episode's log lives in a run directory."""
    safe = tuner.replace(":", "_").replace("/", "_")
    return out / "episodes" / f"{safe}__{scenario}__s{seed}.jsonl"

