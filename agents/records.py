"""The records of a tuning run: one :class:`Evaluation` per repetition, a :class:`TuningResult` per run.

Shared by every tuner (:mod:`agents.base` re-exports these names): the run loop records each
repetition with an :class:`EvaluationRecorder`, the scripts write them out (:mod:`agents.runs.report`).
Wall-clock figures (``solve_time_ms_*``) are kept apart (``Evaluation.timing``) so that records
compare exactly run to run. The error-vector names (:data:`ERROR_NAMES`, owned by
:mod:`winding_env.kpi`) and :func:`jsonable` (owned by :mod:`winding_env.cache_paths`) are
re-exported here for the tuners.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from winding_env.cache_paths import jsonable
from winding_env.envs import weights as wmap
from winding_env.kpi import ERROR_NAMES, WALL_CLOCK_KPIS

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)


#: The reasons a tuner may run a repetition (``hold``: the tuner's weights, kept after it stopped tuning;
#: ``fixed``: a baseline that never tunes; ``oracle``: the benchmark's oracle bound, a grid's best weights chosen
#: knowing the conditions, :mod:`agents.benchmark.oracle`).
PURPOSES: frozenset[str] = frozenset({"initial", "sensitivity", "update", "bo", "rl", "hold", "fixed", "oracle"})

#: KPIs measured in wall-clock time (not reproducible run to run); any ``solve_time_ms_*`` key counts.
TIMING_KPIS: frozenset[str] = frozenset(WALL_CLOCK_KPIS)


def is_timing_kpi(name: str) -> bool:
    """True for a wall-clock KPI (machine-dependent, excluded from exact comparisons)."""
    return name in TIMING_KPIS or name.startswith("solve_time_ms")


@dataclass(frozen=True)
class Evaluation:
    """One closed-loop repetition caused by a tuner.

    Attributes:
        index: 1-based position in the tuner's record (so ``index`` is also the number of
            repetitions spent up to and including this one).
        purpose: Why it was run, one of :data:`PURPOSES`.
        weights: ``{"Q": [3 floats], "R": [6 floats]}`` actually used (from ``info["weights"]``);
            on ``TetraWinding-v1`` also ``"pose": [w_axis, w_posture]``.
        action: The normalised action of those weights (float64; 9 elements, 11 with ``"pose"``).
        kpi: ``info["kpi"]`` (scalars only; the trajectory is not kept).
        e: The error vector ``[e_rmse, e_du, e_sat, e_max]`` (v1: ``[..., e_tilt, e_clear]``; the
            names of a vector other than v0's are kept in ``info["error_names"]``).
        targets_met: Every KPI at or better than its target.
        reward: The env's reward ``-sum_i w_i e_i^2`` (for a reset, the sum of
            ``info["reward_terms"]``, which is the same quantity).
        episode: Index of the env episode (0-based) the repetition belongs to.
        timing: The NMPC's wall-time KPIs of the repetition (``solve_time_ms_*``, machine-dependent:
            kept apart from ``kpi`` so that records compare exactly run to run).
        info: The rest of the repetition's info that a record keeps (conditions, product, abort).
    """

    index: int
    purpose: str
    weights: dict[str, list[float]]
    action: list[float]
    kpi: dict[str, float]
    e: list[float]
    targets_met: bool
    reward: float
    episode: int = 0
    timing: dict[str, float] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.purpose not in PURPOSES:
            raise ValueError(f"purpose must be one of {sorted(PURPOSES)}, got {self.purpose!r}")

    @property
    def cost(self) -> float:
        """``-reward``: the scalar cost every tuner reports."""
        return -self.reward

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (the keys of the result files)."""
        return {
            "index": self.index,
            "purpose": self.purpose,
            "episode": self.episode,
            "weights": {k: list(v) for k, v in self.weights.items()},
            "action": list(self.action),
            "kpi": dict(self.kpi),
            "e": list(self.e),
            "targets_met": self.targets_met,
            "reward": self.reward,
            "cost": self.cost,
            "timing": dict(self.timing),
            "info": dict(self.info),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Evaluation:
        """Inverse of :meth:`to_dict` (extra keys such as ``cost`` are ignored)."""
        return cls(
            index=int(d["index"]), purpose=str(d["purpose"]),
            weights=_weights_dict(d["weights"]),
            action=[float(x) for x in d["action"]], kpi=dict(d["kpi"]), e=[float(x) for x in d["e"]],
            targets_met=bool(d["targets_met"]), reward=float(d["reward"]), episode=int(d.get("episode", 0)),
            timing=dict(d.get("timing", {})), info=dict(d.get("info", {})),
        )

    def without_timing(self) -> dict[str, Any]:
        """:meth:`to_dict` without the wall-clock figures, for exact run-to-run comparisons."""
        d = self.to_dict()
        d["kpi"] = {k: v for k, v in d["kpi"].items() if not is_timing_kpi(k)}
        del d["timing"]
        return d


@dataclass(frozen=True)
class TuningResult:
    """Outcome of :meth:`Tuner.run`.

    Attributes:
        agent: Tuner name (``"ilc"``, ``"bo"``, ``"rl"`` or a third party's).
        seed: Seed given to the first ``reset`` (and to the tuner's own random numbers).
        evaluations: Every repetition run, in order.
        converged_at_evaluation: ``index`` of the first evaluation that met all targets and whose
            weights the tuner could adopt (sensitivity probes are excluded for ILC, see
            :meth:`Tuner.is_candidate`), or None.
        best: The candidate evaluation the tuner recommends: lowest cost among those meeting all
            targets, else lowest cost overall (see :meth:`Tuner.best`).
        final_weights: The weights the tuner would keep using (ILC: the held weights).
        stopped_by: ``"done"`` (the tuner's own stopping rule), ``"budget"`` or ``"callback"``.
        wall_time_s: Wall time of the whole run, s.
        tuner_time_s: The part of it the tuner itself computed (its ``ask``, ``ask_batch``, ``tell`` and
            held-weights calls, replayed repetitions included), s: its overhead beside the repetitions.
        config: The tuner's hyper-parameters (JSON-ready).
        summary: Tuner-specific counts and notes (e.g. ILC's sensitivity and update runs).
    """

    agent: str
    seed: int | None
    evaluations: tuple[Evaluation, ...]
    converged_at_evaluation: int | None
    best: Evaluation | None
    final_weights: dict[str, list[float]]
    stopped_by: str
    wall_time_s: float
    config: dict[str, Any] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)
    tuner_time_s: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict with the keys of ``scripts/tune.py``'s result file."""
        return {
            "agent": self.agent,
            "seed": self.seed,
            "evaluations": [ev.to_dict() for ev in self.evaluations],
            "converged_at_evaluation": self.converged_at_evaluation,
            "best": None if self.best is None else self.best.to_dict(),
            "final_weights": self.final_weights,
            "stopped_by": self.stopped_by,
            "wall_time_s": self.wall_time_s,
            "tuner_time_s": self.tuner_time_s,
            "n_evaluations": len(self.evaluations),
            "config": self.config,
            "summary": self.summary,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TuningResult:
        """Inverse of :meth:`to_dict` (the best evaluation is the one of ``evaluations`` with its index)."""
        evaluations = tuple(Evaluation.from_dict(ev) for ev in d["evaluations"])
        best = None if d.get("best") is None else next(ev for ev in evaluations if ev.index == d["best"]["index"])
        return cls(agent=str(d["agent"]), seed=d.get("seed"), evaluations=evaluations,
                   converged_at_evaluation=d.get("converged_at_evaluation"), best=best,
                   final_weights=d["final_weights"], stopped_by=str(d["stopped_by"]),
                   wall_time_s=float(d["wall_time_s"]), config=dict(d.get("config", {})),
                   summary=dict(d.get("summary", {})), tuner_time_s=float(d.get("tuner_time_s", 0.0)))


#: Signature of the callback of :meth:`Tuner.run`: called after every evaluation with the
#: evaluation and the full ``info`` of its repetition (trajectory included); returning ``False``
#: stops the run.
Callback = Callable[[Evaluation, dict[str, Any]], "bool | None"]


def _weights_dict(w: Any) -> dict[str, list[float]]:
    """A weights dict as lists of floats: ``"Q"``, ``"R"`` and, if present, ``"pose"``."""
    return {k: [float(x) for x in w[k]] for k in wmap.WEIGHT_KEYS if k in w}


def weights_of(action: ArrayLike) -> dict[str, list[float]]:
    """``{"Q": [...], "R": [...]}`` selected by an action (clipped into the box); an action of 11
    elements (``TetraWinding-v1``) also selects ``"pose": [w_axis, w_posture]``.

    Raises:
        ValueError: If the action has neither 9 nor 11 elements.
    """
    a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    if a.size == wmap.V1_MAP.n:
        return {k: v.tolist() for k, v in wmap.V1_MAP.to_weights(a).items()}
    q, r = wmap.action_to_weights(a)
    return {"Q": q.tolist(), "R": r.tolist()}


def action_of(weights: dict[str, Any]) -> FloatArray:
    """The normalised action of a weights dict (v0's 9 elements; with ``"pose"`` v1's 11), validated."""
    if "pose" in weights:
        return wmap.V1_MAP.to_action(weights)
    return wmap.weights_to_action(weights["Q"], weights["R"])


#: Keys of a repetition's ``info`` that an :class:`Evaluation` keeps besides KPIs, e and weights.
KEPT_INFO: tuple[str, ...] = ("conditions", "product", "abrupt_change", "aborted", "repetition")

#: The per-sample arrays of ``info`` that no record or run log keeps (a tuner reads them in ``tell``).
TRAJECTORY_INFO: tuple[str, ...] = ("trajectory", "tracking_error")

#: What a record keeps besides, when the env's e is not v0's (``TetraWinding-v1``).
V1_KEPT_INFO: tuple[str, ...] = ("collision", "clearance", "joint_deviation_rad", "targets")


def split_timing(
    kpi: dict[str, Any], timing: dict[str, float] | None = None
) -> tuple[dict[str, Any], dict[str, float]]:
    """``(kpi without wall-clock keys, timing)``: ``timing`` if given, else the wall-clock keys of ``kpi``."""
    clean = {k: (int(v) if isinstance(v, int | np.integer) else float(v))
             for k, v in kpi.items() if not is_timing_kpi(k)}
    if timing is None:
        timing = {k: float(v) for k, v in kpi.items() if is_timing_kpi(k)}
    return clean, {k: float(v) for k, v in timing.items()}


def env_timing(env: gym.Env[Any, Any]) -> dict[str, float] | None:
    """The env's wall-time KPIs of its last repetition (``env.unwrapped.last_timing``), if it has them."""
    timing = getattr(env.unwrapped, "last_timing", None)
    return dict(timing) if isinstance(timing, dict) else None


class EvaluationRecorder:
    """Turns repetitions into :class:`Evaluation` records (shared by the loop and the RL wrapper)."""

    def __init__(self) -> None:
        self.evaluations: list[Evaluation] = []
        self.episode = -1

    def record(self, purpose: str, obs: ArrayLike, reward: float | None, info: dict[str, Any],
               timing: dict[str, float] | None = None) -> Evaluation:
        """Append the repetition whose ``info`` is given; ``reward=None`` (a reset) uses ``reward_terms``."""
        if reward is None:
            reward = float(sum(info["reward_terms"].values()))
        w = _weights_dict(info["weights"])
        kpi, timing = split_timing(info["kpi"], timing)
        kept = {k: info[k] for k in KEPT_INFO if k in info}
        names = list(info["e"]) if isinstance(info.get("e"), dict) else None
        if names is not None and tuple(names) != ERROR_NAMES:  # v0's records stay as they were
            kept["error_names"] = names
            # what makes a v1 part good or scrap beyond the KPIs: the collision, the clearances (the
            # planned path's too), the joint deviation from the plan, the repetition's targets
            kept.update({k: info[k] for k in V1_KEPT_INFO if k in info})
        if info.get("correction") is not None:  # the size of a feedforward correction (none: not kept)
            kept["correction"] = info["correction"]
        ev = Evaluation(
            index=len(self.evaluations) + 1,
            purpose=purpose,
            weights=w,
            action=action_of(w).tolist(),
            kpi=kpi,
            e=[float(x) for x in np.asarray(obs, dtype=np.float64)],
            targets_met=bool(info["targets_met"]),
            reward=float(reward),
            episode=max(self.episode, 0),
            timing=timing,
            info=jsonable(kept),
        )
        self.evaluations.append(ev)
        logger.debug("evaluation %d (%s): e=%s", ev.index, purpose, np.round(ev.e, 3))
        return ev


__all__ = [
    "ERROR_NAMES",
    "KEPT_INFO",
    "TRAJECTORY_INFO",
    "PURPOSES",
    "TIMING_KPIS",
    "Callback",
    "Evaluation",
    "EvaluationRecorder",
    "TuningResult",
    "action_of",
    "env_timing",
    "is_timing_kpi",
    "jsonable",
    "split_timing",
    "weights_of",
]
