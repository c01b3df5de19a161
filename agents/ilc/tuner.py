"""The iterative tuning law: the paper's (eq:ilc:closedform, Algorithm alg:ilc_nmpc) and the robust one.

**The robust law** (``ILCConfig()``, ``law="robust"``; the benchmark's ``ilc-robust``, ``make demo``, ``tune.py
--agent ilc``) keeps the paper's structure, the KPI errors ``e``, a sensitivity ``S`` and the regularised
Gauss-Newton step of eq:ilc:closedform on the hinge residual, and removes three ways the paper's law fails on the
winding task:

* *no redundant direction*: the NMPC's minimiser depends on Q/R only (scaling the whole cost changes no
  iterate), so the tied space's two probes measure the same thing on v0. The law has one parameter,
  ``x = log10(Q/R)``, with Q and R split evenly (``Q = 10^(x/2) I3``, ``R = 10^(-x/2) I6``, the ratio space at
  an identity base): every x in [0, 12] is inside both bounds, so no bound stops a step along x (the paper's
  tied law stalls at Q = 1 on v1, its probe of Q never repeated);
* *a sensitivity that costs no part*: ``S`` comes from a sweep of the nominal plant over x
  (:mod:`agents.ilc.sweep`, 25 settings, run once per task and cached like the plans; its repetitions are
  offline and reported, ``summary()["n_offline_repetitions"]``). Each step is the closed form iterated on the
  sweep, offset by the measured errors (:func:`agents.ilc.law.model_step`), inside a trust radius
  (``trust_radius``); the plant runs where it settled;
* *a safeguard for chaotic and aborted loops*: a repetition that was aborted or whose control-rate error is
  :data:`CHAOS_DU_ERROR` or more, or a setting where the sweep's own loop is so, backs out to the sweep's best
  setting (once an arming) instead of stepping on a meaningless local slope; a step whose repetition is worse
  than the best weights so far returns to them with the radius half that step (below :data:`MIN_RADIUS` the
  law stops, ``"stalled"``); the weights held are the best run whose worst error ``max_i e_i`` is no worse
  than the start's. Errors measured off the sweep's curve (a start of another split of Q and R, or another
  pose: on v1 another loop) are not set against the sweep: that step follows the sweep alone.

The stop rule, ``l_max``, ``eps`` and the error modes are the paper's, as below; the fields of the paper's law the
robust one does not use are refused (:class:`ILCConfig`).

*On a changing plant* (``monitor=True``; the benchmark's ``ilc-robust``, started at its sweep's nominal-best
setting) the held weights are watched by :class:`agents.ilc.drift.DriftLaw` (from the first repetition when the
start is one the sweep met at, else once the law above holds weights): a held miss re-arms one step of
``rearm_radius`` in the direction the sweep, offset by the measured errors, gives (not a direction measured worse);
a step that does worse than the weights it left (scrap where they were not, the unstable sign, or a larger
residual than theirs a repetition of drift ahead) is undone, with the safe law's back-off; every step stays
``rearm_radius`` below the loop's stability edge, the sweep's, lowered wherever a repetition was measured unstable
(a held one then returns to the weights held before, below the edge); and once a step has done worse, a held miss
past ``rearm_below`` re-arms nothing. docs/tuners.md says why each rule is there.

**The paper's law** (``ILCConfig(law="paper")``, :meth:`ILCConfig.paper`). After every repetition ``l`` with
weights ``W_l`` and KPI errors ``e_l`` the weights move by

    dW = -(S^T alpha S + beta)^{-1} S^T alpha e_l,        W_{l+1} = Proj(W_l + dW),

where ``S ~ de/dW`` is an empirical sensitivity matrix, ``alpha >= 0`` weighs the KPIs and
``beta > 0`` penalises large steps (:func:`norm_optimal_update`). ``Proj`` clips onto the
bounds ``Q in [1, 1e6]``, ``R in [1e-6, 1]``.

Choices made here (all are :class:`ILCConfig` fields):

* **Parameterisation** (:mod:`agents.space`): ``W`` is ``log10`` of the weights by default (a
  step is a relative change; the weights span 12 decades), the paper's raw weights with
  ``scale="raw"``. ``param="tied"`` (default) tunes one scale for all of ``diag Q`` and one
  for all of ``diag R`` as in the paper's Tables 2-3; ``param="diag"`` tunes all 9 (on
  ``TetraWinding-v1`` all 11, the pose weights too); ``tied`` and ``ratio`` hold v1's pose weights
  at the initial pose unless ``tune_pose`` (:mod:`agents.space`). On v1 e has 6 components.
* **Sensitivity** ``S`` (``n_e x n_w``): each parameter is perturbed by ``delta`` (log10 scale:
  ``delta`` decades; raw scale: a relative step ``delta * |W_j|``), the closed loop is rerun and
  ``S[:, j] = (e(W + delta_j) - e(W)) / delta_j`` (forward) or the central difference; a
  perturbation that would leave the bounds is taken backwards. Every perturbation run is an
  evaluation with purpose ``"sensitivity"``. Alternatively a stored ``S`` is reused
  (:func:`load_sensitivity`, an array argument) and no perturbation runs are made.
* **Refresh** of ``S``: ``"secant"`` (default) corrects ``S`` after every update repetition from
  the step just taken and the KPI change it produced (:func:`secant_update`, a projected
  rank-one Broyden update), so later iterations need no extra runs; ``"perturb"`` reruns the
  finite differences after every update (``n_w`` runs each time); ``"none"`` keeps ``S``.
* **Error modes**:

  - ``"signed"`` (the paper's): the law minimises ``||e||_alpha`` itself, so a KPI that is
    *better* than its target is pulled back toward it (an RMSE of 0.2 mm is driven up toward
    1 mm, a saturation ratio of 0 is driven up toward 0.01). It trades KPIs against each other
    around the targets.
  - ``"hinge"``: only a missed target is penalised. The residual is
    ``r_i = max(e_i + margin, 0)`` and its Jacobian is ``S_i`` where ``r_i > 0`` and zero
    elsewhere (Gauss-Newton on ``sum_i alpha_i max(e_i + margin, 0)^2``). Two treatments keep
    the update from stalling where the hinge has no gradient: (1) the ``margin`` aims the law at
    ``e = -margin`` rather than at the kink ``e = 0`` — with ``margin = 0`` the regularised
    Gauss-Newton steps approach the boundary from the failing side and shrink with the residual,
    so "all targets met" (``e <= 0``) could take arbitrarily many repetitions; KPIs within
    ``margin`` of their target stay in the model so the step does not push them over it;
    (2) if the step is below ``min_step`` after the projection while a target is still missed
    (the active rows of ``S`` are numerically zero, e.g. an insensitive KPI, or the bounds push
    the step back), ``S`` is re-measured by perturbation at the current weights instead of
    repeating the last repetition (both modes; once per point).

  ``make demo`` uses ``"hinge"`` (the default): the task asks for targets to be *met*, and the
  signed law's pull of the saturation ratio from 0 up to 0.01 and of ``rms_du`` up to its
  target points at the servo loop's stability limit (ratio ``Q/R`` ~ 10^4.7 on this task),
  where every KPI collapses. Measurements behind the defaults: ``agents/README.md``.

* **Stopping** (alg:ilc_nmpc): after a repetition with the law's own weights, stop when all
  targets are met (``stop_on_targets``), when ``||r|| <= eps`` (``r`` the residual of the mode),
  or after ``l_max`` such repetitions (initial + updates; the sensitivity runs are counted and
  reported separately); the weights are then held (:meth:`ILCTuner.final_weights`).

* **Monitoring** (``monitor=True``, for plants whose conditions change from repetition to
  repetition): the stop rule holds the weights, as the paper's, but every held repetition is
  still watched. When a held repetition misses a target, the law is re-armed from the held
  weights with the current ``S`` (kept up to date by the secant refresh), its ``l_max`` counted
  afresh; when one of its steps makes the residual worse than before the step, ``S`` is measured
  again by perturbation at the new weights. What each repetition is for: ``initial`` (the
  first), ``sensitivity`` (a perturbation probe of S), ``update`` (the law's step), ``hold`` (the
  held weights, applied and watched).

* **Safe monitoring** (``safe=True``, with ``monitor``; the benchmark's ``ilc-safe``): the monitoring
  law above spends real parts on its perturbation probes, whose stiff side can be far outside the
  targets, and re-arms after every miss even where no weights help. The safe law keeps the held
  weights unless a step of its own does better:

  - it never probes: ``S`` is given (measured offline, e.g. from the nominal-best sweep) and
    refreshed by the secant of the law's own steps; a null step holds instead of re-measuring;
  - every step is at most ``safe_step`` and stays within ``safe_step`` of the box of weights seen
    making no scrap (no error past twice its target, no abort, no collision; the start's weights
    included): it widens what is known to do no harm step by step;
  - a step whose repetition does not improve on the best of its arming (the held weights it left,
    or a better step since; met first, then the smallest residual) falls back to that best, and
    the next arming waits for 1, 3, 7, ... (``2^k - 1``) missed held repetitions after the k-th
    fallback in a row (an exponential back-off where nothing helps); a repetition that meets every
    target resets it. ``l_max`` or ``eps`` end an arming on its best, not its last, weights;
  - once a step has fallen back since the targets were last met (the window may be closing), a held miss whose
    worst error a repetition of drift ahead is past ``rearm_below`` (and no scrap) re-arms nothing: a step from
    weights near the scrap line that does worse scraps a part the held weights would not.

  ``stop_on_targets=True`` (the default, the paper's rule, used by ``make demo``) holds the first
  weights that meet the targets; they meet them with whatever margin that repetition happened to
  have (on the default task the max error is then 1.94 mm against its 2 mm target).
  ``stop_on_targets=False`` ("refine", ``scripts/tune.py --refine``; ``scripts/compare.py`` runs
  both) keeps applying the law after the targets are met, for the rest of the ``l_max``
  repetitions, so that the hinge law converges to its aim ``e = -margin`` instead of stopping on
  the boundary of the target set; the first repetition that met the targets is still reported
  (``converged_at_evaluation``).
"""

from __future__ import annotations

import logging
from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from agents.base import Evaluation, Tuner
from agents.ilc.config import DIFFERENCES, MODES, REFRESH, ILCConfig, load_sensitivity, save_sensitivity
from agents.ilc.drift import STEP, DriftLaw
from agents.ilc.law import model_step, norm_optimal_update, secant_update
from agents.ilc.safe import SafeLaw
from agents.ilc.sweep import NominalSweep, env_task, nominal_sweep
from agents.space import WeightSpace, action_map_of, initial_weights_of
from winding_env.envs import weights as wmap

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)

#: The robust law's sign of a loop past its stability limit: the control-rate error at or above 1 (the RMS
#: increment at twice its target or more: the chatter of an unstable loop; a sluggish loop is far below it).
CHAOS_DU_ERROR = 1.0

#: The robust law stops (``"stalled"``) once its trust radius is below this, in decades.
MIN_RADIUS = 0.05


class ILCTuner(Tuner):
    """Norm-optimal iterative tuning of the NMPC weights (Algorithm alg:ilc_nmpc).

    Args:
        config: Hyper-parameters (default ``ILCConfig()``: the robust law).
        S: The paper's law: a sensitivity matrix to reuse (``(n_e, n_w)``, n_e = 4 on v0, 6 on v1, in
            ``config``'s parameters); overrides ``config.sensitivity``. None: measure it by perturbation.
        sweep: The robust law: the nominal sweep to use (None: :func:`agents.ilc.sweep.nominal_sweep` of the
            env's task, from the cache or run once).

    Raises:
        ValueError: ``S`` given to the robust law, or ``sweep`` to the paper's.
    """

    name = "ilc"

    def __init__(self, config: ILCConfig | None = None, S: ArrayLike | None = None,
                 sweep: NominalSweep | None = None) -> None:
        super().__init__()
        self.config = config or ILCConfig()
        robust = self.config.law == "robust"
        if robust and S is not None:
            raise ValueError("law='robust' takes its sensitivity from the nominal sweep, not a given S: "
                             "use law='paper' to reuse an S")
        if not robust and sweep is not None:
            raise ValueError("a nominal sweep is the robust law's model: law='paper' measures or is given S")
        if S is None and self.config.sensitivity is not None:
            S = load_sensitivity(self.config.sensitivity)
        self._S_given = None if S is None else np.asarray(S, dtype=np.float64)
        self._sweep_given = sweep
        self._reset_state()

    def _reset_state(self) -> None:
        self.space: WeightSpace | None = None
        self.S: FloatArray | None = None if self._S_given is None else self._S_given.copy()
        self.theta: FloatArray | None = None  # current weights of the law
        self.e: FloatArray | None = None  # errors measured with them
        self.history: list[dict[str, Any]] = []  # one entry per repetition with the law's weights
        self._queue: list[tuple[FloatArray, int, float]] = []  # (theta, column, signed step)
        self._probes: dict[int, list[tuple[float, FloatArray]]] = {}
        self._pending: FloatArray | None = None
        self._steps: list[FloatArray] = []
        self._done = False
        self._rescued_at: FloatArray | None = None
        self._stop_reason: str | None = None
        self._holding = False  # monitor mode: the weights are held and watched
        self._armed_at = 0  # len(history) when the law was (re-)armed
        self._n_told = 0
        self.n_sensitivity = 0
        self.n_updates = 0
        self.n_sensitivity_rounds = 0
        self.n_holds = 0
        self.n_rearms = 0
        self._safe = (SafeLaw(self.config.safe_step, self._residual_norm, self.config.rearm_below)
                      if self.config.safe else None)
        self._drift: DriftLaw | None = None  # the robust law with monitor=True, once it holds weights
        # the robust law
        self._sweep: NominalSweep | None = self._sweep_given
        self._radius = self.config.trust_radius
        self._best: dict[str, Any] | None = None  # the best law entry of this arming (met first, then residual)
        self._chaotic = False  # the repetition at theta was aborted or chaotic
        self._on_curve = False  # the errors at theta were measured with weights of the sweep (its split and pose)
        self._backed_out = False  # this arming backed out once already
        self._start_worst = np.inf  # the start's worst error max(e): no held weights are worse
        self.n_backtracks = 0
        self.n_backouts = 0

    # ------------------------------------------------------------------ tuner hooks
    def setup(self, env: gym.Env[Any, Any], seed: int | None) -> None:
        """Start a fresh session on ``env`` (either version; the pose options need v1's action).

        Raises:
            ValueError: ``tune_pose`` or ``initial_pose`` on an env whose action has no pose weights.
        """
        self._reset_state()
        if not self.action_map.pose and (self.config.tune_pose or self.config.initial_pose is not None):
            raise ValueError("tune_pose and initial_pose need an env whose action carries the pose weights "
                             "(TetraWinding-v1); this env's action has none")
        if self.config.safe and self._S_given is None:
            raise ValueError("safe=True never probes on real parts: give S (measured offline, e.g. "
                             "agents.benchmark.offline.sweep_sensitivity) or config.sensitivity")
        if self.config.law == "robust" and self._sweep is None:
            self._sweep = nominal_sweep(*self.sweep_task(env))

    def sweep_task(self, env: gym.Env[Any, Any]) -> tuple[str, dict[str, Any], list[float] | None]:
        """The task of the nominal sweep the robust law models ``env`` with: ``(env id, its gym.make keywords,
        the pose held)``; the pose is the configured initial one, else the env's (None on v0).

        Raises:
            ValueError: If the env was not made by ``gym.make`` (:func:`agents.ilc.sweep.env_task`).
        """
        env_id, kwargs = env_task(env)
        pose = None
        if action_map_of(env).pose:
            start = self.config.initial_pose
            pose = list(start) if start is not None else (initial_weights_of(env) or {}).get("pose", [0.1, 1.0])
        return env_id, kwargs, pose

    def initial_weights(self) -> dict[str, list[float]] | None:
        """The configured initial weights, if any."""
        c = self.config
        if c.initial_q is None and c.initial_r is None and c.initial_pose is None:
            return None
        out: dict[str, list[float]] = {}
        if c.initial_q is not None:
            out["Q"] = list(c.initial_q)
        if c.initial_r is not None:
            out["R"] = list(c.initial_r)
        if c.initial_pose is not None:
            out["pose"] = list(c.initial_pose)
        return out

    @property
    def done(self) -> bool:
        """The stopping rule has fired (the weights are held)."""
        return self._done

    def is_candidate(self, ev: Evaluation) -> bool:
        """Only the law's own repetitions count; perturbation probes are never adopted."""
        return ev.purpose != "sensitivity"

    def final_weights(self) -> dict[str, list[float]] | None:
        """The held weights: those the last repetition with the law's weights actually used.

        When that repetition missed a target that an earlier law repetition met (possible only with
        ``stop_on_targets=False``, e.g. the signed law wandering after meeting the targets), the
        weights of the target-meeting law repetition with the smallest residual ``||r||_alpha`` are
        held instead: the law never ends on weights worse than ones it has already run.
        """
        if self._safe is not None and self._safe.held is not None:
            w = self._safe.held["weights"]
            return {k: [float(x) for x in w[k]] for k in wmap.WEIGHT_KEYS if k in w}
        if self._drift is not None and self._drift.anchor is not None:  # the weights held on a changing plant
            w = self._drift.anchor["weights"]
            return {k: [float(x) for x in w[k]] for k in wmap.WEIGHT_KEYS if k in w}
        if not self.history:
            return None
        if self.config.law == "robust":  # the best weights run, never worse than the start's worst error
            w = self._robust_best()["weights"]
            return {k: [float(x) for x in w[k]] for k in wmap.WEIGHT_KEYS if k in w}
        held = self.history[-1]
        met = [h for h in self.history if h["targets_met"]]
        if met and not held["targets_met"]:
            held = min(met, key=self._residual_cost)
        w = held["weights"]
        return {k: [float(x) for x in w[k]] for k in wmap.WEIGHT_KEYS if k in w}

    def _robust_best(self) -> dict[str, Any]:
        """The robust law's best entry: met first, then the smallest residual, among those whose worst error is no
        worse than the start's."""
        no_worse = [h for h in self.history if max(h["e"]) <= self._start_worst] or self.history[:1]
        return min(no_worse, key=self._key)

    def _residual_cost(self, entry: dict[str, Any]) -> float:
        e = np.asarray(entry["e"], dtype=np.float64)
        r, _ = self._residual(e, np.zeros((e.shape[0], 1)))
        return float(np.sum(self._alpha(e.shape[0]) * r**2))

    def summary(self) -> dict[str, Any]:
        """Counts of sensitivity and update runs, the stop reason, the final S and the per-repetition log."""
        met = [h["evaluation"] for h in self.history if h["targets_met"]]
        return {
            "n_sensitivity_runs": self.n_sensitivity,
            "n_sensitivity_rounds": self.n_sensitivity_rounds,
            "n_update_repetitions": self.n_updates,
            "converged_at_update": next((h["update"] for h in self.history if h["targets_met"]), None),
            "converged_at_evaluation": met[0] if met else None,
            "stop_reason": self._stop_reason,
            "n_hold_repetitions": self.n_holds,
            "n_rearms": self.n_rearms,
            "n_fallbacks": 0 if self._safe is None else self._safe.n_fallbacks,
            "law": self.config.law,
            "n_offline_repetitions": 0 if self._sweep is None else self._sweep.repetitions,
            "n_offline_run_here": 0 if self._sweep is None else self._sweep.computed,
            "sweep_key": None if self._sweep is None else self._sweep.key,
            "sweep_source": None if self._sweep is None else self._sweep.source,
            "n_backtracks": self.n_backtracks,
            "n_backouts": self.n_backouts,
            "n_guarded": (self._safe.n_guarded if self._safe is not None
                          else 0 if self._drift is None else self._drift.n_guarded),
            "n_returns": 0 if self._drift is None else self._drift.n_returns,
            "n_edge_moves": 0 if self._drift is None else self._drift.n_edge_moves,
            "stability_edge": None if self._drift is None else self._drift.edge,
            "trust_radius": self._radius,
            "parameter_names": None if self.space is None else self.space.names,
            "S": None if self.S is None else self.S.tolist(),
            "history": self.history,
        }

    # ------------------------------------------------------------------ internals
    def _residual(self, e: FloatArray, S: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The residual the law drives to zero and its Jacobian (mode-dependent)."""
        if self.config.mode == "signed":
            return e, S
        r = e + self.config.margin
        active = r > 0.0
        return np.where(active, r, 0.0), np.where(active[:, None], S, 0.0)

    def _queue_perturbations(self) -> None:
        assert self.space is not None and self.theta is not None
        lo, hi = self.space.bounds()
        self._queue = []
        self._probes = {}
        for j in range(self.space.dim):
            h = self.config.delta if self.space.scale == "log10" else self.config.delta * max(abs(self.theta[j]), 1e-12)
            signs = (1.0, -1.0) if self.config.differences == "central" else (1.0,)
            for sgn in signs:
                step = sgn * h
                if not lo[j] <= self.theta[j] + step <= hi[j]:
                    step = -step  # at a bound: take the difference the other way
                    if self.config.differences == "central":
                        continue
                t = self.theta.copy()
                t[j] += step
                self._queue.append((t, j, step))
        self.n_sensitivity_rounds += 1

    def _finish_sensitivity(self) -> None:
        assert self.space is not None and self.e is not None
        S = np.zeros((self.e.shape[0], self.space.dim))
        for j, probes in self._probes.items():
            if len(probes) == 2:
                (h1, e1), (h2, e2) = probes
                S[:, j] = (e1 - e2) / (h1 - h2)
            else:
                h, e1 = probes[0]
                S[:, j] = (e1 - self.e) / h
        self.S = S
        self._steps = []
        logger.info("sensitivity measured:\n%s", np.array2string(S, precision=3))

    def _check_stop(self, targets_met: bool) -> None:
        assert self.e is not None
        c = self.config
        r, _ = self._residual(self.e, np.zeros((self.e.shape[0], 1)))
        reason = None
        if c.stop_on_targets and targets_met:
            reason = "targets_met"
        elif np.linalg.norm(r) <= c.eps:
            reason = "eps"
        elif len(self.history) - self._armed_at >= c.l_max:
            reason = "l_max"
        elif c.law == "robust" and self._radius < MIN_RADIUS:
            reason = "stalled"
        if reason is not None:
            self._stop_reason = reason
            if self._safe is not None:  # an arming ends on its best weights (they meet the targets, if this one does)
                assert self._safe.arm_best is not None
                self._hold(self.history[-1] if reason == "targets_met" else self._safe.arm_best, reason)
            elif c.monitor:
                self._holding, self._queue = True, []
            else:
                self._done = True

    # ------------------------------------------------------------------ ask / tell
    def ask(self) -> FloatArray:
        """A sensitivity probe while ``S`` is being measured, else the law's next weights."""
        assert self.space is not None and self.theta is not None and self.e is not None
        if self._holding:  # the weights final_weights() names: the last law repetition's, or a better one met
            held = self.final_weights()
            assert held is not None
            self.purpose = "hold"
            return self.action_map.to_action(held) if "pose" in held else wmap.weights_to_action(held["Q"], held["R"])
        if self._queue:
            self.purpose = "sensitivity"
            return self.space.to_action(self._queue[0][0])
        if self.config.law == "robust":
            assert self._pending is not None
            self.purpose = "update"
            return self.space.to_action(self._pending)
        if self.S is None:
            raise RuntimeError("no sensitivity matrix")
        c = self.config
        r, J = self._residual(self.e, self.S)
        dtheta = norm_optimal_update(r, J, self._alpha(r.shape[0]), np.full(self.space.dim, c.beta))
        max_step = c.max_step
        if c.safe:
            max_step = c.safe_step if max_step is None else min(max_step, c.safe_step)
        if max_step is not None:
            n = float(np.max(np.abs(dtheta)))
            if n > max_step:
                dtheta *= max_step / n
        pending = self.space.project(self.theta + dtheta)
        if self._safe is not None:  # no further than safe_step past the weights seen making no scrap
            pending = self._safe.limit(self.space, pending)
            if float(np.max(np.abs(pending - self.theta))) < c.min_step:  # nothing to try: hold the best
                logger.info("safe ILC: null step at theta %s: holding the best weights", np.round(self.theta, 4))
                self._hold(self._safe.fall_back(), "fallback")
                return self.ask()
        if float(np.max(np.abs(pending - self.theta))) < c.min_step:
            # a null step (zero active gradient, or a step pushed back by the bounds) would only
            # repeat the last repetition: measure S afresh here, once per point
            if self._rescued_at is None or not np.array_equal(self._rescued_at, self.theta):
                logger.warning("null step %s at theta %s: re-measuring S", dtheta, self.theta)
                self._rescued_at = self.theta.copy()
                self._queue_perturbations()
                self.purpose = "sensitivity"
                return self.space.to_action(self._queue[0][0])
            logger.warning("null step again after re-measuring S at theta %s", self.theta)
        self._pending = pending
        logger.info("update: theta %s -> %s", np.round(self.theta, 4), np.round(self._pending, 4))
        self.purpose = "update"
        return self.space.to_action(self._pending)

    def ask_batch(self) -> list[FloatArray] | None:
        """The remaining sensitivity probes of the current round, together (independent repetitions)."""
        if self._holding or not self._queue or self.space is None:
            return None
        self.purpose = "sensitivity"
        return [self.space.to_action(theta) for theta, _, _ in self._queue]

    def tell(self, action: FloatArray, obs: FloatArray, reward: float, info: dict[str, Any]) -> None:
        """Record a probe or an update repetition; refresh ``S``; apply the stopping rule."""
        e = np.asarray(obs, dtype=np.float64)
        met = bool(info["targets_met"])
        self._n_told += 1
        if self.purpose == "hold":
            self.n_holds += 1
            if self._safe is not None:
                self._tell_safe_hold(e, met, info)
                return
            if self.config.law == "robust":
                self._tell_drift_hold(e, met, info)
                return
            if not met:  # the conditions moved: re-arm the law from the held weights, with the current S
                logger.info("held weights missed a target (e=%s): re-arming the law", np.round(e, 3))
                assert self.space is not None
                self.theta = self.space.from_weights(info["weights"]["Q"], info["weights"]["R"],
                                                     info["weights"].get("pose"))
                self.e, self._holding = e, False
                self._armed_at, self._stop_reason = len(self.history), None
                self.n_rearms += 1
            return
        if self.purpose == "initial":
            q, r = np.asarray(info["weights"]["Q"]), np.asarray(info["weights"]["R"])
            pose = info["weights"].get("pose") if self.action_map.pose else None
            self._alpha(e.shape[0])  # refuses an alpha that does not fit e
            if self.config.law == "robust":  # x = log10(Q/R), Q and R split evenly: the sweep's weights
                self.space = WeightSpace(structure="ratio", scale="log10")
            else:
                self.space = WeightSpace(
                    structure=str(self.config.param), scale=self.config.scale, base_q=tuple(q), base_r=tuple(r),
                )
            if pose is not None:
                self.space = replace(self.space, pose=True, base_pose=tuple(float(x) for x in pose),
                                     tune_pose=self.config.tune_pose)
            if self._S_given is not None and self._S_given.shape != (e.shape[0], self.space.dim):
                expected = (e.shape[0], self.space.dim)
                raise ValueError(f"the given S has shape {self._S_given.shape}, expected {expected}")
            self.theta = self.space.from_weights(q, r, pose)
            self.e = e
            self._log(e, met, reward, info, update=0)
            if self._safe is not None:  # the start is where the box of weights known to do no harm begins
                self._safe.start(self.theta, self.history[-1])
            if self.config.law == "robust":
                self._best, self._start_worst = self.history[-1], float(np.max(e))
                self._chaotic = self._is_chaotic(e, info)
                self._on_curve = self._on_sweep_curve(info["weights"])
                if self._commissioned():  # a start the sweep met at: the law for a changing plant from here
                    self._start_drift(info, first=(e, met))
                    return
                self._check_stop(met)
                self._plan_robust()
                self._start_drift(info)
                return
            self._check_stop(met)
            if not self._done and self.S is None:
                self._queue_perturbations()
            return
        if self.purpose == "sensitivity":
            _, j, step = self._queue.pop(0)
            self._probes.setdefault(j, []).append((step, e))
            self.n_sensitivity += 1
            if not self._queue:
                self._finish_sensitivity()
            return
        if self.config.law == "robust":
            if self._drift is not None:
                self._tell_drift_step(e, met, reward, info)
            else:
                self._tell_robust(e, met, reward, info)
                self._start_drift(info)
            return
        # an update repetition
        assert self._pending is not None and self.theta is not None and self.e is not None and self.S is not None
        dtheta = self._pending - self.theta
        if self.config.refresh == "secant" and np.any(dtheta != 0.0):
            prev = np.array(self._steps) if self._steps else None
            self.S = secant_update(self.S, dtheta, e - self.e, prev)
            self._steps = ([*self._steps, dtheta])[-(self.space.dim - 1) :] if self.space and self.space.dim > 1 else []
        worse = self._residual_norm(e) > self._residual_norm(self.e)
        self.theta, self.e, self._pending = self._pending, e, None
        self.n_updates += 1
        self._log(e, met, reward, info, update=self.n_updates)
        if self._safe is not None:
            if self._safe.after_update(self.history[-1], self.theta, e, met, info):
                self._hold(self._safe.fall_back(), "fallback")
            else:
                self._check_stop(met)
            return
        self._check_stop(met)
        if self._done or self._holding:
            return
        if self.config.refresh == "perturb" or (self.config.monitor and worse):
            if worse and self.config.refresh != "perturb":
                logger.info("the step made the residual worse: re-measuring S at theta %s", np.round(self.theta, 4))
            self._queue_perturbations()

    # ------------------------------------------------------------------ the robust law
    def _key(self, entry: dict[str, Any]) -> tuple[bool, float]:
        """How good a law repetition was: it met every target first, then the smaller residual."""
        return (not entry["targets_met"], self._residual_norm(np.asarray(entry["e"], dtype=np.float64)))

    @staticmethod
    def _is_chaotic(e: FloatArray, info: dict[str, Any]) -> bool:
        """The repetition was aborted, or its loop chattered past the stability limit (:data:`CHAOS_DU_ERROR`)."""
        return bool(info.get("aborted")) or (e.shape[0] > 1 and float(e[1]) >= CHAOS_DU_ERROR)

    def _on_sweep_curve(self, weights: dict[str, Any]) -> bool:
        """The weights are of the sweep's kind (Q and R of identity shape, split evenly, the sweep's pose): the
        errors measured with them may be set against the sweep's at the same x."""
        assert self._sweep is not None
        q, r = np.asarray(weights["Q"], dtype=np.float64), np.asarray(weights["R"], dtype=np.float64)
        x = float(np.mean(np.log10(q)) - np.mean(np.log10(r)))
        even = np.allclose(q, 10.0 ** (x / 2), rtol=1e-9) and np.allclose(r, 10.0 ** (-x / 2), rtol=1e-9)
        pose = weights.get("pose")
        same_pose = (pose is None) == (self._sweep.pose is None) and (
            pose is None or np.allclose(pose, self._sweep.pose, rtol=1e-9))  # type: ignore[arg-type]
        return bool(even and same_pose)

    def _sweep_unstable(self, x: float) -> bool:
        """The sweep's loop at x is past its stability limit (its control-rate error at :data:`CHAOS_DU_ERROR`
        or more, or its nearest setting aborted): the sweep says nothing there that a step could follow."""
        assert self._sweep is not None
        xs = np.asarray(self._sweep.xs, dtype=np.float64)
        nearest = int(np.argmin(np.abs(xs - x)))
        return bool(self._sweep.aborted[nearest]) or float(self._sweep.model(x)[1]) >= CHAOS_DU_ERROR

    def _sweep_best_x(self) -> float:
        """The sweep's setting with the smallest residual of the law among those that met every target (if any;
        else among those not aborted), ties broken by the smaller worst error."""
        assert self._sweep is not None
        rows = list(zip(self._sweep.xs, self._sweep.errors, self._sweep.met, self._sweep.aborted, strict=True))
        pool = [row for row in rows if row[2]] or [row for row in rows if not row[3]] or rows
        return float(min(pool, key=lambda row: (self._residual_norm(np.asarray(row[1], dtype=np.float64)),
                                                max(row[1])))[0])

    def _plan_robust(self) -> None:
        """The robust law's next weights (``_pending``), or its stop when there is no step to take."""
        if self._done or self._holding:
            return
        assert self.space is not None and self.theta is not None and self.e is not None and self._sweep is not None
        c = self.config
        lo, hi = (float(b[0]) for b in self.space.bounds())
        x = float(self.theta[0])
        x_best = self._sweep_best_x()
        if (self._chaotic or self._sweep_unstable(x)) and not self._backed_out and abs(x_best - x) >= c.min_step:
            # back out: the loop measured here is chaotic or aborted, or the sweep's is, and no local sensitivity
            # means anything; step to the sweep's best setting, with the sweep's secant from here to there (once
            # an arming: if that did no good, the model's steps from the best weights follow)
            dx, S = x_best - x, self._sweep.secant(x, x_best)
            self.n_backouts += 1
            self._backed_out = True
            logger.info("robust ILC: chaotic or aborted at x = %.3f: backing out to the sweep's best x = %.3f",
                        x, x_best)
        else:
            # errors measured with weights off the sweep's curve (a start of another split or pose) say nothing
            # about the sweep's offset at x: the step then follows the sweep alone
            dx, S = model_step(self.e, x, self._sweep.model, self._residual, self._alpha(self.e.shape[0]),
                               c.beta, self._radius, (lo, hi), starts=self._sweep.xs, use_offset=self._on_curve)
        self.S = S
        pending = self.space.project(np.array([x + dx]))
        if float(np.max(np.abs(pending - self.theta))) < c.min_step:
            logger.info("robust ILC: null step at x = %.3f: holding the best weights", x)
            self._stop("stalled")
            return
        self._pending = pending
        logger.info("robust ILC: x %.4f -> %.4f (radius %.3g)", x, float(pending[0]), self._radius)

    def _stop(self, reason: str) -> None:
        self._stop_reason = reason
        if self.config.monitor:
            self._holding, self._queue = True, []
        else:
            self._done = True

    def _tell_robust(self, e: FloatArray, met: bool, reward: float, info: dict[str, Any]) -> None:
        """An update repetition of the robust law: keep it if it is the best so far, else back to the best
        with half the trust radius; then the stop rule and the next step."""
        assert self._pending is not None and self._best is not None and self.space is not None
        self.theta, self.e, self._pending = self._pending, e, None
        self.n_updates += 1
        self._log(e, met, reward, info, update=self.n_updates)
        entry = self.history[-1]
        if self._key(entry) < self._key(self._best):
            self._best, self._chaotic = entry, self._is_chaotic(e, info)
            self._on_curve = True  # the law's own weights are the sweep's kind
        else:  # worse than the best weights of this arming: step again from them, more cautiously
            self.n_backtracks += 1
            step = float(np.max(np.abs(self.theta - np.asarray(self._best["theta"], dtype=np.float64))))
            self._radius = 0.5 * min(self._radius, step)  # never the same step again
            self.theta = np.asarray(self._best["theta"], dtype=np.float64)
            self.e = np.asarray(self._best["e"], dtype=np.float64)
            self._on_curve = self._on_sweep_curve(self._best["weights"])
            self._chaotic = False  # from the best the law takes the model's step (a back-out from it did not help)
            logger.info("robust ILC: the step did not improve: back to x = %.4f, radius %.3g",
                        float(self.theta[0]), self._radius)
        self._check_stop(met)
        self._plan_robust()

    # ------------------------------------------------------------------ the robust law on a changing plant
    def _commissioned(self) -> bool:
        """The robust law with ``monitor``: the start's weights are the sweep's kind and met every target there (a
        cell commissioned on the nominal plant, e.g. at the sweep's nominal-best setting)."""
        if not (self.config.monitor and self._on_curve) or self._sweep is None or self.theta is None:
            return False
        return bool(np.all(self._sweep.model(float(self.theta[0])) <= 0.0))

    def _start_drift(self, info: dict[str, Any], first: tuple[FloatArray, bool] | None = None) -> None:
        """The robust law with ``monitor``: once its first arming holds weights (or from a commissioned start,
        ``first`` its errors and whether it met), :class:`DriftLaw` watches them."""
        if not (self.config.monitor and (self._holding or first is not None) and self._drift is None):
            return
        assert self._sweep is not None and self.space is not None and self.e is not None
        lo, hi = (float(b[0]) for b in self.space.bounds())
        c = self.config
        self._drift = DriftLaw(self._sweep, c.rearm_radius, c.rearm_below, self._residual, self._residual_norm,
                               self._is_chaotic, self._alpha(self.e.shape[0]), c.beta, (lo, hi), c.min_step)
        entry = self._robust_best()
        self._drift.start(entry, info if entry is self.history[-1] else None)
        if first is not None:  # the start, watched as a held repetition: hold it, or step from it
            e, met = first
            self._stop_reason = "targets_met" if met else None
            self._holding = True
            self._tell_drift_hold(e, met, info)

    def _tell_drift_hold(self, e: FloatArray, met: bool, info: dict[str, Any]) -> None:
        """A held repetition of the robust law on a changing plant: hold on, step, or return (:class:`DriftLaw`)."""
        assert self._drift is not None and self._drift.anchor is not None
        decision = self._drift.after_hold(e, met, info, self._n_told, self._on_sweep_curve(info["weights"]))
        if decision == STEP:
            self._arm_drift_step()
            self.n_rearms += 1

    def _tell_drift_step(self, e: FloatArray, met: bool, reward: float, info: dict[str, Any]) -> None:
        """A step's repetition of the robust law on a changing plant: it did better (hold it, or step on from it)
        or it did worse (hold the weights it left)."""
        assert self._drift is not None and self._pending is not None
        self.theta, self.e, self._pending = self._pending, e, None
        self.n_updates += 1
        self._log(e, met, reward, info, update=self.n_updates)
        decision = self._drift.after_step(self.history[-1], e, info, self._n_told)
        assert self._drift.anchor is not None
        if self._drift.anchor["at"] != self._n_told:  # it did worse: back to the weights it left
            self.n_backtracks += 1
        if decision == STEP:
            self._arm_drift_step()
        else:
            self._holding = True

    def _arm_drift_step(self) -> None:
        assert self._drift is not None and self._drift.pending is not None and self.space is not None
        self._pending = self.space.project(np.asarray(self._drift.pending["theta"], dtype=np.float64))
        self._holding = False

    def _hold(self, entry: dict[str, Any], reason: str) -> None:
        """Safe law: hold the weights of ``entry`` (a law entry) and watch them."""
        assert self._safe is not None
        self._safe.held, self._stop_reason = entry, reason
        self._holding, self._queue = True, []

    def _tell_safe_hold(self, e: FloatArray, met: bool, info: dict[str, Any]) -> None:
        """Safe law: a held repetition widens the box of weights known to do no harm, and may re-arm the law."""
        assert self.space is not None and self._safe is not None
        w = info["weights"]
        theta = self.space.from_weights(w["Q"], w["R"], w.get("pose"))
        if self._safe.after_hold(theta, e, met, info, self._n_told):
            logger.info("held weights missed a target (e=%s): re-arming the safe law", np.round(e, 3))
            self.theta, self.e, self._holding = theta, e, False
            self._armed_at, self._stop_reason = len(self.history), None
            self.n_rearms += 1

    def _residual_norm(self, e: FloatArray) -> float:
        r, _ = self._residual(e, np.zeros((e.shape[0], 1)))
        return float(np.sqrt(np.sum(self._alpha(e.shape[0]) * r**2)))

    def _alpha(self, n_e: int) -> FloatArray:
        alpha: FloatArray = self.config.alpha_for(n_e)
        return alpha

    def _log(self, e: FloatArray, met: bool, reward: float, info: dict[str, Any], update: int) -> None:
        self.history.append({
            "update": update,
            "evaluation": self._n_told,
            "theta": None if self.theta is None else self.theta.tolist(),
            "weights": info["weights"],
            "e": e.tolist(),
            "targets_met": met,
            "cost": -reward,
        })


__all__ = [
    "DIFFERENCES", "MODES", "REFRESH", "ILCConfig", "ILCTuner", "load_sensitivity", "norm_optimal_update",
    "save_sensitivity", "secant_update",
]
