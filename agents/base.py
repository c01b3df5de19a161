"""One interface for every tuner: ask/tell plus a shared evaluation loop.

A tuner proposes NMPC weights (``ask() -> action``, an element of the env's action box) and
learns from the repetition they produced (``tell(action, obs, reward, info)``). The loop in
:meth:`Tuner.run` is the same for every tuner and is the only place that touches the env:

* the first repetition is ``env.reset(seed=seed, options=...)`` (purpose ``"initial"``, the
  env's initial weights unless the tuner asks for others), later ones are ``env.step(action)``;
* when an episode ends (``terminated``, or ``truncated`` after the env's ``episode_length``) the next
  proposal is run with ``env.reset(options={"Q": ..., "R": ...})`` so that the env is never
  stepped past the end of an episode; that repetition is an evaluation like any other;
* every repetition, whatever it was for, is an :class:`Evaluation` with a 1-based ``index``
  and a ``purpose`` in :data:`PURPOSES`; nothing a tuner runs is left out of the record;
* with ``hold=True`` a tuner whose stopping rule has fired keeps its final weights until the
  budget is spent (purpose ``"hold"``): every part wound counts, also after tuning stops;
* with a :class:`~agents.runlog.RunLog`, every evaluation is appended to the log (and flushed)
  as it completes, and a log left by a killed run is replayed first (see :mod:`agents.runlog`).

A third party adds a tuner by subclassing :class:`Tuner` and implementing :meth:`Tuner.ask`,
:meth:`Tuner.tell` and (optionally) :attr:`Tuner.done`; the env needs no change. Tuners only
use the Gymnasium API and the documented helpers (``weights_to_action``, ``action_to_weights``).
"""

from __future__ import annotations

import logging
import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.runlog import RunLog, RunLogMismatch
from winding_env.envs import weights as wmap
from winding_env.kpi import WALL_CLOCK_KPIS

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)

#: The reasons a tuner may run a repetition (``hold``: the tuner's weights, kept after it stopped tuning;
#: ``fixed``: a baseline that never tunes).
PURPOSES: frozenset[str] = frozenset({"initial", "sensitivity", "update", "bo", "rl", "hold", "fixed"})

#: Names of the error-vector components, in the order of the observation.
ERROR_NAMES: tuple[str, str, str, str] = ("e_rmse", "e_du", "e_sat", "e_max")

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
        weights: ``{"Q": [3 floats], "R": [6 floats]}`` actually used (from ``info["weights"]``).
        action: The normalised action of those weights (float64).
        kpi: ``info["kpi"]`` (scalars only; the trajectory is not kept).
        e: The error vector ``[e_rmse, e_du, e_sat, e_max]``.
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
            "weights": {"Q": list(self.weights["Q"]), "R": list(self.weights["R"])},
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
            weights={"Q": [float(x) for x in d["weights"]["Q"]], "R": [float(x) for x in d["weights"]["R"]]},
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
            "n_evaluations": len(self.evaluations),
            "config": self.config,
            "summary": self.summary,
        }


#: Signature of the callback of :meth:`Tuner.run`: called after every evaluation with the
#: evaluation and the full ``info`` of its repetition (trajectory included); returning ``False``
#: stops the run.
Callback = Callable[[Evaluation, dict[str, Any]], "bool | None"]


def jsonable(x: Any) -> Any:
    """Recursively convert numpy scalars/arrays and tuples so that ``json.dumps`` accepts them."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating):
        return float(x)
    return x


def weights_of(action: ArrayLike) -> dict[str, list[float]]:
    """``{"Q": [...], "R": [...]}`` selected by an action (clipped into the box)."""
    q, r = wmap.action_to_weights(np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0))
    return {"Q": q.tolist(), "R": r.tolist()}


#: Keys of a repetition's ``info`` that an :class:`Evaluation` keeps besides KPIs, e and weights.
KEPT_INFO: tuple[str, ...] = ("conditions", "product", "abrupt_change", "aborted", "repetition")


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
        w = {"Q": [float(x) for x in info["weights"]["Q"]], "R": [float(x) for x in info["weights"]["R"]]}
        kpi, timing = split_timing(info["kpi"], timing)
        ev = Evaluation(
            index=len(self.evaluations) + 1,
            purpose=purpose,
            weights=w,
            action=wmap.weights_to_action(w["Q"], w["R"]).tolist(),
            kpi=kpi,
            e=[float(x) for x in np.asarray(obs, dtype=np.float64)],
            targets_met=bool(info["targets_met"]),
            reward=float(reward),
            episode=max(self.episode, 0),
            timing=timing,
            info=jsonable({k: info[k] for k in KEPT_INFO if k in info}),
        )
        self.evaluations.append(ev)
        logger.debug("evaluation %d (%s): e=%s", ev.index, purpose, np.round(ev.e, 3))
        return ev


class Tuner(ABC):
    """Base class of all tuners: ask/tell plus the shared :meth:`run` loop.

    Subclasses set :attr:`name`, implement :meth:`ask` (which also sets :attr:`purpose`, the
    reason for the proposal) and :meth:`tell`, and may override :meth:`initial_weights`,
    :attr:`done`, :meth:`is_candidate`, :meth:`final_weights` and :meth:`summary`.
    """

    name: str = "tuner"

    def __init__(self) -> None:
        self.purpose: str = "initial"
        self._env_ref: gym.Env[Any, Any] | None = None

    # ------------------------------------------------------------------ to implement
    @abstractmethod
    def ask(self) -> FloatArray:
        """The next action to run (float64, inside ``[-1, 1]^9``); sets :attr:`purpose`."""

    @abstractmethod
    def tell(self, action: FloatArray, obs: FloatArray, reward: float, info: dict[str, Any]) -> None:
        """Learn from the repetition run with ``action`` (obs is the error vector e)."""

    # ------------------------------------------------------------------ optional hooks
    def setup(self, env: gym.Env[Any, Any], seed: int | None) -> None:  # noqa: B027  (an optional hook)
        """Called once at the start of :meth:`run`, before the first repetition."""

    def initial_weights(self) -> dict[str, list[float]] | None:
        """Weights of the first repetition (``reset`` options), None for the env's default."""
        return None

    @property
    def done(self) -> bool:
        """True when the tuner's own stopping rule says it has finished."""
        return False

    def is_candidate(self, ev: Evaluation) -> bool:
        """Whether the weights of ``ev`` are ones the tuner would adopt (default: all)."""
        return True

    def final_weights(self) -> dict[str, list[float]] | None:
        """The weights the tuner would keep using; default: those of :meth:`best`."""
        return None

    def summary(self) -> dict[str, Any]:
        """Tuner-specific summary for :attr:`TuningResult.summary`."""
        return {}

    def config_dict(self) -> dict[str, Any]:
        """The tuner's hyper-parameters, JSON-ready (default: a ``config`` dataclass attribute)."""
        cfg = getattr(self, "config", None)
        if cfg is None:
            return {}
        from dataclasses import asdict, is_dataclass

        if not is_dataclass(cfg) or isinstance(cfg, type):
            return {}
        out: dict[str, Any] = jsonable(asdict(cfg))
        return out

    # ------------------------------------------------------------------ the loop
    def best(self, evaluations: list[Evaluation] | tuple[Evaluation, ...]) -> Evaluation | None:
        """Lowest-cost candidate meeting all targets, else the lowest-cost candidate."""
        cands = [ev for ev in evaluations if self.is_candidate(ev)]
        if not cands:
            return None
        met = [ev for ev in cands if ev.targets_met]
        pool = met or cands
        return min(pool, key=lambda ev: (ev.cost, ev.index))

    @staticmethod
    def _record(env: gym.Env[Any, Any], i: int, call: str, purpose: str, action: FloatArray | None, obs: Any,
                reward: float, terminated: bool, truncated: bool, info: dict[str, Any],
                timing: dict[str, float] | None) -> dict[str, Any]:
        """The log record of one repetition (everything a replay needs, the env's snapshot included)."""
        snapshot = getattr(env.unwrapped, "snapshot", None)
        return jsonable({
            "type": "evaluation", "index": i + 1, "call": call, "purpose": purpose,
            "action": None if action is None else [float(x) for x in action],
            "obs": [float(x) for x in np.asarray(obs, dtype=np.float64)], "reward": reward,
            "terminated": bool(terminated), "truncated": bool(truncated),
            "info": {k: v for k, v in info.items() if k != "trajectory"}, "timing": timing,
            "snapshot": snapshot() if callable(snapshot) else None,
        })

    @staticmethod
    def _replayed(r: dict[str, Any], i: int, call: str, purpose: str, action: FloatArray | None
                  ) -> tuple[Any, float, bool, bool, dict[str, Any], dict[str, float] | None]:
        """The outcome of logged repetition ``i``, after checking it is the one the tuner asks for now."""
        asked = None if action is None else [float(x) for x in action]
        logged = r.get("action")
        same_action = asked is None or (logged is not None and len(logged) == len(asked)
                                        and all(a == b or (math.isnan(a) and math.isnan(b))
                                                for a, b in zip(asked, logged, strict=True)))
        if r.get("call") != call or r.get("purpose") != purpose or not same_action:
            raise RunLogMismatch(
                f"evaluation {i + 1} of the log ({r.get('call')}, {r.get('purpose')}) is not what the tuner asks "
                f"now ({call}, {purpose}{'' if same_action else ', other weights'}): the code or the configuration "
                "changed since the log was written"
            )
        info = dict(r["info"])
        info["replayed"] = True
        obs = np.asarray(r["obs"], dtype=np.float32)
        return obs, float(r["reward"]), bool(r["terminated"]), bool(r["truncated"]), info, r.get("timing")

    def hold_weights(self, evaluations: list[Evaluation] | tuple[Evaluation, ...]) -> dict[str, list[float]]:
        """The weights a stopped tuner keeps applying (``hold=True``): :meth:`final_weights`, else the best."""
        held = self.final_weights()
        if held is not None:
            return held
        best = self.best(evaluations)
        return best.weights if best is not None else evaluations[-1].weights

    def run(
        self,
        env: gym.Env[Any, Any],
        budget: int | None = None,
        callback: Callback | None = None,
        seed: int | None = None,
        log: RunLog | None = None,
        hold: bool = False,
    ) -> TuningResult:
        """Tune on ``env`` until :attr:`done`, ``budget`` evaluations, or the callback says stop.

        Args:
            env: A ``TetraWinding-v0`` env (any wrapper of it that keeps the API).
            budget: Maximum number of repetitions (evaluations) of all purposes; None: no limit
                other than the tuner's own stopping rule (a tuner without one needs a budget).
            callback: Called after every evaluation; returning ``False`` stops the run. For an
                evaluation replayed from ``log`` the info has no ``"trajectory"`` and
                ``info["replayed"]`` is True.
            seed: Seed of the first ``reset``; also handed to :meth:`setup`.
            log: Where every evaluation is appended as it completes; its records, if any (a run
                killed earlier), are replayed first instead of simulated.
            hold: Once the tuner's stopping rule fires, keep running its held weights
                (:meth:`hold_weights`, purpose ``"hold"``) until the budget is spent.

        Returns:
            The :class:`TuningResult` with every evaluation.

        Raises:
            RunLogMismatch: If the log does not match what the tuner does now.
        """
        if budget is not None and (isinstance(budget, bool) or not isinstance(budget, int) or budget < 1):
            raise ValueError(f"budget must be a positive integer or None, got {budget!r}")
        if hold and budget is None:
            raise ValueError("hold=True needs a budget (it keeps the weights until the budget is spent)")
        t0 = time.perf_counter()
        rec = EvaluationRecorder()
        self._env_ref = env
        self.setup(env, seed)
        replay = log.evaluations() if log is not None else []
        if replay and not callable(getattr(env.unwrapped, "snapshot", None)):
            raise ValueError("this env cannot resume a run: it has no snapshot()")
        stopped_by = "done"
        need_reset = True
        first = True
        while True:
            if budget is not None and len(rec.evaluations) >= budget:
                stopped_by = "budget"
                break
            action: FloatArray | None = None
            if first:
                purpose, call, options = "initial", "reset", self.initial_weights()
            else:
                if self.done and not hold:
                    break
                if self.done:
                    held = self.hold_weights(rec.evaluations)
                    action, purpose = wmap.weights_to_action(held["Q"], held["R"]), "hold"
                else:
                    action = np.clip(np.asarray(self.ask(), dtype=np.float64), -1.0, 1.0)
                    purpose = self.purpose
                call = "reset" if need_reset else "step"
                options = weights_of(action) if call == "reset" else None
            i = len(rec.evaluations)
            if i < len(replay):
                obs, reward, terminated, truncated, info, timing = self._replayed(replay[i], i, call, purpose, action)
                if i == len(replay) - 1:
                    env.reset(options={"snapshot": replay[i]["snapshot"]})
            else:
                if call == "reset":
                    obs, info = env.reset(seed=seed if first else None, options=options)
                    reward = float(sum(info["reward_terms"].values()))
                    terminated = truncated = False
                else:
                    assert action is not None
                    # float64 on purpose: the env uses actions in float64, so the weights are exactly those asked
                    obs, r_step, terminated, truncated, info = env.step(action)
                    reward = float(r_step)
                timing = env_timing(env)
                if log is not None:
                    log.append(self._record(env, i, call, purpose, action, obs, reward, terminated, truncated, info,
                                            timing))
            if call == "reset":
                rec.episode += 1
            first = False
            self.purpose = purpose
            ev = rec.record(purpose, obs, reward, info, timing)
            need_reset = bool(terminated or truncated)
            if purpose != "hold" or not self.done:
                self.tell(np.asarray(ev.action), np.asarray(obs, dtype=np.float64), float(reward), info)
            if callback is not None and callback(ev, info) is False:
                stopped_by = "callback"
                break
        evs = tuple(rec.evaluations)
        best = self.best(evs)
        conv = next((ev.index for ev in evs if ev.targets_met and self.is_candidate(ev)), None)
        final = self.final_weights() or (best.weights if best is not None else evs[-1].weights)
        result = TuningResult(
            agent=self.name, seed=seed, evaluations=evs, converged_at_evaluation=conv, best=best,
            final_weights=final, stopped_by=stopped_by, wall_time_s=time.perf_counter() - t0,
            config=self.config_dict(), summary=jsonable(self.summary()),
        )
        logger.info("%s: %d evaluations, converged at %s, stopped by %s", self.name, len(evs), conv, stopped_by)
        return result
