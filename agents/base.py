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
  a tuner that learns something besides the weights (:attr:`Tuner.learns_while_holding`, e.g. the
  feedforward learner of :mod:`agents.feedforward`) is told the held repetitions too;
* a ``reset`` gets the weights, and whatever else :meth:`Tuner.reset_options` returns (e.g. the
  feedforward learner's ``"correction"``, which a reset would otherwise clear);
* with a :class:`~agents.runs.log.RunLog`, every evaluation is appended to the log (and flushed)
  as it completes, and a log left by a killed run is replayed first (see :mod:`agents.runs.log`);
* with an ``evaluator`` (:class:`agents.runs.batch.ExecutorEvaluator`), the proposals a tuner makes
  together (:meth:`Tuner.ask_batch`) run as independent repetitions on an executor's workers.

A third party adds a tuner by subclassing :class:`Tuner` and implementing :meth:`Tuner.ask`,
:meth:`Tuner.tell` and (optionally) :attr:`Tuner.done`; the env needs no change. Tuners only
use the Gymnasium API and the documented helpers (``weights_to_action``, ``action_to_weights``;
for either env version ``env.unwrapped.action_map``).

**Either env version.** An action has ``env.unwrapped.action_map.n`` elements: 9 on
``TetraWinding-v0``, 11 on ``TetraWinding-v1`` (the pose weights ``w_axis``, ``w_posture`` last).
On v1 a tuner may still propose 9 elements (a tuner written for v0): the loop then holds the pose
weights at the env's initial pose (``env.unwrapped.config.initial_weights()["pose"]``), and held
weights without ``"pose"`` are held with that pose too. A log written on one version is refused
on the other (:class:`~agents.runs.log.RunLogMismatch`).
"""

from __future__ import annotations

import logging
import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from agents.records import (
    ERROR_NAMES,
    KEPT_INFO,
    PURPOSES,
    TIMING_KPIS,
    TRAJECTORY_INFO,
    Callback,
    Evaluation,
    EvaluationRecorder,
    TuningResult,
    action_of,
    env_timing,
    is_timing_kpi,
    jsonable,
    split_timing,
    weights_of,
)
from agents.runs.log import RunLog, RunLogMismatch
from agents.space import action_map_of, initial_weights_of
from winding_env.envs import weights as wmap

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)

class Tuner(ABC):
    """Base class of all tuners: ask/tell plus the shared :meth:`run` loop.

    Subclasses set :attr:`name`, implement :meth:`ask` (which also sets :attr:`purpose`, the
    reason for the proposal) and :meth:`tell`, and may override :meth:`initial_weights`,
    :attr:`done`, :meth:`is_candidate`, :meth:`final_weights` and :meth:`summary`.
    """

    name: str = "tuner"

    #: Whether :meth:`tell` is still called for the held repetitions once :attr:`done` (``hold=True``): False
    #: for a weight tuner (its stopping rule has fired); True for one that keeps learning something else.
    learns_while_holding: bool = False

    def __init__(self) -> None:
        self.purpose: str = "initial"
        self._env_ref: gym.Env[Any, Any] | None = None
        self._action_map: wmap.ActionMap = wmap.V0_MAP
        self._held_pose: list[float] | None = None

    # ------------------------------------------------------------------ to implement
    @abstractmethod
    def ask(self) -> FloatArray:
        """The next action to run (float64, inside ``[-1, 1]^n``, ``n = env.unwrapped.action_map.n``: 9 on
        ``TetraWinding-v0``, 11 on v1, where 9 elements hold the env's initial pose); sets :attr:`purpose`."""

    @abstractmethod
    def tell(self, action: FloatArray, obs: FloatArray, reward: float, info: dict[str, Any]) -> None:
        """Learn from the repetition run with ``action`` (obs is the error vector e)."""

    # ------------------------------------------------------------------ optional hooks
    def setup(self, env: gym.Env[Any, Any], seed: int | None) -> None:  # noqa: B027  (an optional hook)
        """Called once at the start of :meth:`run`, before the first repetition."""

    def initial_weights(self) -> dict[str, list[float]] | None:
        """Weights of the first repetition (``reset`` options), None for the env's default."""
        return None

    def reset_options(self) -> dict[str, Any]:
        """Further ``reset`` options of the next episode's first repetition, beside its weights (default none).

        E.g. ``{"correction": ...}`` (:class:`agents.feedforward.FeedforwardTuner`): a ``reset`` clears what the
        previous episode set on the env, so a tuner that sets more than the weights hands it again here.
        """
        return {}

    @property
    def done(self) -> bool:
        """True when the tuner's own stopping rule says it has finished."""
        return False

    def ask_batch(self) -> list[FloatArray] | None:
        """Proposals that may run together as independent repetitions (all with :attr:`purpose`).

        Called instead of :meth:`ask` when :meth:`run` has an evaluator; None (the default)
        means "ask one at a time". Each proposal is then told back, in order.
        """
        return None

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

    # ------------------------------------------------------------------ either env version
    @property
    def action_map(self) -> wmap.ActionMap:
        """The action map of the env of the current (or last) :meth:`run`: v0's before any run."""
        return self._action_map

    def _bind_env(self, env: gym.Env[Any, Any]) -> None:
        """Note the env's action map and, on v1, the pose weights a 9-element proposal holds."""
        self._action_map = action_map_of(env)
        self._held_pose = None
        if self._action_map.pose:
            initial = initial_weights_of(env)
            pose = initial.get("pose") if initial else None
            self._held_pose = [float(x) for x in pose] if pose is not None else [0.1, 1.0]

    def full_action(self, action: Any) -> FloatArray:
        """``action`` (clipped into the box) as an action of the env's length; 9 elements on v1 get the held pose.

        Raises:
            ValueError: If the action has another length.
        """
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(-1), -1.0, 1.0)
        n = self._action_map.n
        if a.shape == (n,):
            return a
        if self._action_map.pose and a.shape == (wmap.N_WEIGHTS,):
            assert self._held_pose is not None
            pose = self._action_map.to_action({"Q": [1.0] * wmap.N_Q, "R": [1.0] * wmap.N_R, "pose": self._held_pose})
            return np.concatenate([a, pose[wmap.N_WEIGHTS:]])
        raise ValueError(f"{self.name} proposed an action of {a.size} elements; this env's action has {n}"
                         + (f" (or {wmap.N_WEIGHTS}: the pose held)" if self._action_map.pose else ""))

    def full_weights(self, weights: dict[str, Any]) -> dict[str, list[float]]:
        """A weights dict for the env: on v1 one without ``"pose"`` gets the held pose; ``"pose"`` on v0 is refused.

        Raises:
            ValueError: If ``weights`` has ``"pose"`` and the env's action has no pose weights.
        """
        out = {k: [float(x) for x in v] for k, v in weights.items()}
        if "pose" in out and not self._action_map.pose:
            raise ValueError("weights with 'pose' need an env whose action carries the pose weights "
                             "(TetraWinding-v1)")
        if self._action_map.pose and "pose" not in out:
            assert self._held_pose is not None
            out["pose"] = list(self._held_pose)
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

    def _record(self, env: gym.Env[Any, Any] | None, i: int, call: str, purpose: str, action: FloatArray | None,
                obs: Any, reward: float, terminated: bool, truncated: bool, info: dict[str, Any],
                timing: dict[str, float] | None) -> dict[str, Any]:
        """The log record of one repetition (everything a replay needs, the env's snapshot included).

        A record of an env other than ``TetraWinding-v0`` names it (``env_id``); v0's records are as before.
        """
        snapshot = None if env is None else getattr(env.unwrapped, "snapshot", None)
        spec = None if self._env_ref is None else getattr(self._env_ref, "spec", None)
        env_id = getattr(spec, "id", None)
        return jsonable({
            "type": "evaluation", "index": i + 1, "call": call, "purpose": purpose,
            **({"env_id": env_id} if env_id is not None and env_id != "TetraWinding-v0" else {}),
            "action": None if action is None else [float(x) for x in action],
            "obs": [float(x) for x in np.asarray(obs, dtype=np.float64)], "reward": reward,
            "terminated": bool(terminated), "truncated": bool(truncated),
            "info": {k: v for k, v in info.items() if k not in TRAJECTORY_INFO}, "timing": timing,
            "snapshot": snapshot() if callable(snapshot) else None,
        })

    @staticmethod
    def _check_log_env(replay: list[dict[str, Any]], env: gym.Env[Any, Any], amap: wmap.ActionMap) -> None:
        """Refuse a log written on another env version (its ``env_id``, else its action length and weights)."""
        spec = getattr(env, "spec", None)
        here = getattr(spec, "id", None)
        for r in replay:
            logged_id = r.get("env_id", "TetraWinding-v0" if here is not None else None)
            action = r.get("action")
            weights = (r.get("info") or {}).get("weights") or {}
            logged_n = len(action) if action is not None else (wmap.V1_MAP.n if "pose" in weights else
                                                               wmap.V0_MAP.n)
            if (here is not None and logged_id != here) or logged_n != amap.n:
                raise RunLogMismatch(
                    f"evaluation {r.get('index')} of the log was run on {logged_id or 'an env'} (an action of "
                    f"{logged_n} elements), this env is {here or type(env.unwrapped).__name__} ({amap.n}): resume "
                    "a run on the env it was started on (--env), or write this run to another directory"
                )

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

    def _run_batch(self, batch: list[FloatArray], evaluator: Callable[[list[dict[str, list[float]]]], list[Any]],
                   rec: EvaluationRecorder, replay: list[dict[str, Any]], log: RunLog | None, budget: int | None,
                   callback: Callback | None) -> bool:
        """Evaluate (or replay) one batch, record and tell each in order; True if the callback said stop."""
        purpose = self.purpose
        actions = [self.full_action(a) for a in batch]
        if budget is not None:
            actions = actions[: budget - len(rec.evaluations)]
        i0 = len(rec.evaluations)
        n_logged = max(0, min(len(actions), len(replay) - i0))
        outcomes: list[tuple[Any, float, dict[str, Any], dict[str, float] | None]] = []
        for j in range(n_logged):
            obs, reward, _, _, info, timing = self._replayed(replay[i0 + j], i0 + j, "batch", purpose, actions[j])
            outcomes.append((obs, reward, info, timing))
        if n_logged < len(actions):
            fresh = evaluator([weights_of(a) for a in actions[n_logged:]])
            for j, (obs, reward, info, timing) in enumerate(fresh, start=n_logged):
                if log is not None:
                    record = self._record(None, i0 + j, "batch", purpose, actions[j], obs, reward, False, False,
                                          info, timing)
                    log.append(record)
                outcomes.append((obs, reward, info, timing))
        for obs, reward, info, timing in outcomes:
            ev = rec.record(purpose, obs, reward, info, timing)
            self.purpose = purpose
            with self._own_compute():
                self.tell(np.asarray(ev.action), np.asarray(obs, dtype=np.float64), float(reward), info)
            if callback is not None and callback(ev, info) is False:
                return True
        return False

    @contextmanager
    def _own_compute(self) -> Iterator[None]:
        """Count the wall time of the block as the tuner's own compute (:attr:`TuningResult.tuner_time_s`)."""
        t = time.perf_counter()
        try:
            yield
        finally:
            self._tuner_time_s = getattr(self, "_tuner_time_s", 0.0) + time.perf_counter() - t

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
        evaluator: Callable[[list[dict[str, list[float]]]], list[Any]] | None = None,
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
            evaluator: Runs a batch of weights as independent repetitions and returns
                ``(obs, reward, info, timing)`` per item (:class:`agents.runs.batch.ExecutorEvaluator`);
                used for the proposals of :meth:`ask_batch`.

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
        self._tuner_time_s = 0.0
        rec = EvaluationRecorder()
        self._env_ref = env
        self._bind_env(env)
        self.setup(env, seed)
        replay = log.evaluations() if log is not None else []
        if replay and not callable(getattr(env.unwrapped, "snapshot", None)):
            raise ValueError("this env cannot resume a run: it has no snapshot()")
        if replay:
            self._check_log_env(replay, env, self._action_map)
        stopped_by = "done"
        need_reset = True
        first = True
        while True:
            if budget is not None and len(rec.evaluations) >= budget:
                stopped_by = "budget"
                break
            action: FloatArray | None = None
            if not first and evaluator is not None and not self.done:
                with self._own_compute():
                    batch = self.ask_batch()
                if batch:
                    stop = self._run_batch(batch, evaluator, rec, replay, log, budget, callback)
                    if stop:
                        stopped_by = "callback"
                        break
                    continue
            if first:
                purpose, call, options = "initial", "reset", self.initial_weights()
                with self._own_compute():
                    extra = self.reset_options()
                if extra:
                    options = {**(options or {}), **extra}
            else:
                if self.done and not hold:
                    break
                if self.done:
                    with self._own_compute():
                        held = self.full_weights(self.hold_weights(rec.evaluations))
                    action, purpose = action_of(held), "hold"
                else:
                    with self._own_compute():
                        action = self.full_action(self.ask())
                    purpose = self.purpose
                call = "reset" if need_reset else "step"
                options = weights_of(action) if call == "reset" else None
                if options is not None:
                    with self._own_compute():
                        options.update(self.reset_options())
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
            if purpose != "hold" or not self.done or self.learns_while_holding:
                with self._own_compute():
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
            tuner_time_s=self._tuner_time_s,
            config=self.config_dict(), summary=jsonable(self.summary()),
        )
        logger.info("%s: %d evaluations, converged at %s, stopped by %s", self.name, len(evs), conv, stopped_by)
        return result


__all__ = [
    "Callback",
    "ERROR_NAMES",
    "Evaluation",
    "EvaluationRecorder",
    "KEPT_INFO",
    "PURPOSES",
    "TIMING_KPIS",
    "Tuner",
    "TuningResult",
    "action_of",
    "env_timing",
    "is_timing_kpi",
    "jsonable",
    "split_timing",
    "weights_of",
]
