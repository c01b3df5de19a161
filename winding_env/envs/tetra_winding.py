"""``TetraWinding-v0`` and ``TetraWinding-v1``: one Gymnasium step is one full winding repetition."""

from __future__ import annotations

import contextlib
import dataclasses
import logging
from collections.abc import Iterator, Mapping
from typing import Any

import gymnasium as gym
import numpy as np
import pybullet as pb
from numpy.typing import ArrayLike, NDArray

from winding_env import geometry
from winding_env.clearance import ClearanceReport, ClearanceScene
from winding_env.conditions import Conditions
from winding_env.envs import weights as wmap
from winding_env.envs.config import EnvConfig, checked_pose, checked_weights, config_from_kwargs
from winding_env.envs.correction import ReferenceCorrection, as_correction
from winding_env.envs.score import repetition_targets, score
from winding_env.envs.snapshot import EpisodeState, decode
from winding_env.envs.task import TaskData, task_data
from winding_env.kpi import (
    WALL_CLOCK_KPIS,
    clearance_kpis,
    compute_kpis,
    error_upper_bounds,
    joint_deviation,
    winding_kpis,
)
from winding_env.nmpc import TrackingNMPC
from winding_env.plant import PlantError, PybulletPlant
from winding_env.products import PRODUCTS, get_product
from winding_env.reference import Reference
from winding_env.rollout import Abort, StepHook, TimingProfile, run_repetition
from winding_env.trajectory import RepetitionLog

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)


def _error_upper_bounds(config: EnvConfig) -> NDArray[np.float64]:
    """:func:`winding_env.kpi.error_upper_bounds` of ``config`` (the bounds of the observation space)."""
    from winding_env import robot

    extended = config.winding_errors or config.part_errors
    return error_upper_bounds(config.targets, float(np.max(robot.joint_limits().qd_max)),
                              config.winding_targets if extended else None, config.part_errors)


class TetraWindingEnv(gym.Env[NDArray[np.float32], NDArray[np.float32]]):
    """Carbon-fibre winding of a tetrahedral core by a UR10e under a tracking NMPC.

    ## Description

    A PyBullet UR10e winds thread around a regular tetrahedral core (80 mm edge) by following a
    reference TCP path (planned once by the open-loop NMPC planner of eq:pp:nmpc) under a
    closed-loop CasADi NMPC (horizon 10, 8 ms sampling). One ``step`` runs one complete
    repetition of the task with the NMPC weights given by the action and returns the normalised
    KPI errors of that repetition (eq:ek:definition of the paper "Iterative Tuning of Nonlinear
    Model Predictive Control for Robotic Manufacturing Tasks"). An episode is a run of
    repetitions under a *scenario*: a seeded schedule of plant conditions (payload, thread
    tension, joint friction, servo bandwidth, measurement noise) and products that the controller
    never sees (:mod:`winding_env.scenarios`). The default scenario, ``nominal``, is the paper's
    unchanging plant over up to 10 repetitions (the paper's l_max).

    ## Action Space

    ``Box(-1, 1, (9,), float32)``: normalised log10-weights. Elements 0-2 map to ``diag(Q)`` in
    ``[1, 1e6]`` (TCP position tracking, m^-2), elements 3-8 to ``diag(R)`` in ``[1e-6, 1]``
    (control increments ``u_k - u_{k-1}``, (rad/s)^-2); -1 is the lower bound, +1 the upper.
    Use :meth:`weights_to_action` and :meth:`action_to_weights` to convert. ``TetraWinding-v1``:
    ``Box(-1, 1, (11,), float32)``, elements 9-10 map to the pose-aware NMPC's ``w_axis`` in
    ``[1e-4, 1e2]`` and ``w_posture`` in ``[1e-3, 1e3]`` (log10 scale; 0 is ``(0.1, 1)``, its
    initial pose); convert with :attr:`action_map` (``to_action``, ``to_weights``). Actions are used in
    float64; a finite action outside the box is clipped and ``info["action_clipped"]`` is True;
    an action of the wrong shape or with non-finite elements raises ``ValueError``.

    ## Observation Space

    ``Box(-1, high, (4,), float32)``: ``e = [e_rmse, e_du, e_sat, e_max]`` with
    ``e_i = (KPI_i - target_i) / target_i`` for the tracking RMSE (mm), the RMS of the control
    increments (rad/s), the saturation ratio and the maximum tracking error (mm). Negative is
    better than the target. ``high`` is the largest value each component can physically take
    (errors below 4 m, increments below twice the velocity limit, ratios below 1). With
    ``winding_errors=True``, ``(6,)``: ``e_tilt`` (max nozzle tilt) and ``e_align`` (RMS thread
    misalignment) are appended. ``TetraWinding-v1``: ``(6,)``, ``e_tilt`` (max nozzle tilt, target
    5 degrees) and ``e_clear`` (core clearance of the links and the nozzle body, target at least
    1 mm: ``(1 - min(c, 2)) / 1`` for ``c`` in mm, :func:`winding_env.kpi.clearance_error`) appended;
    a repetition that collides (core or self) never meets the targets.

    ## Rewards

    ``-sum_i w_i e_i^2`` with ``w = reward_weights`` (default all ones): the paper's signed
    objective, largest when every KPI sits exactly at its target. The terms are in
    ``info["reward_terms"]``. An aborted repetition (below) gets ``-(sum_i w_i max(h_i^2, 1) + 1)``
    for its observation ``h`` (its terms, plus ``"abort": -1``): below every repetition that ran
    to the end, whatever the targets and reward weights (each ``e_i`` of those lies in ``[-1, h_i]``).

    ## Starting State

    ``reset`` draws the episode's schedule of conditions from the seeded generator and runs
    repetition 0 with the initial weights (``Q = I3``, ``R = I6`` as in the paper unless
    overridden by ``initial_q`` / ``initial_r`` or ``options={"Q": ..., "R": ...}``), so the first
    observation is a real measurement. Every repetition starts with the robot at rest on the first
    reference sample. Same seed and same actions give bit-identical observations and infos.
    ``options={"snapshot": s}`` instead restores a state taken by :meth:`snapshot` (for resuming
    a run) without simulating anything and returns that state's observation.
    ``options={"correction": c}`` runs the episode on ``reference + c`` (:meth:`set_correction`); a ``reset``
    without it clears any correction.

    ## Episode End

    ``truncated`` after ``episode_length`` steps (the scenario's: 10 under ``nominal``, 20 under
    the changing presets). ``terminated`` when all KPIs meet their targets (every ``e_i <= 0``)
    under ``nominal`` only (the paper's rule; ``terminate_on_targets`` overrides). A repetition
    whose TCP error exceeds ``abort_error_mm`` (500 mm) or whose simulated state turns
    non-finite stops early: ``info["aborted"]`` gives the reason, the observation is the error
    vector at the bound (``rmse`` and ``max`` at the bound, ``rms_du`` and ``sat`` at their
    largest values) and the env is ready for the next step.

    ## Arguments

    ``gym.make("TetraWinding-v0", **kwargs)`` with keyword arguments:

    * task: ``product`` (``"tetra80"``, the paper's; see :data:`winding_env.products.PRODUCTS`,
      or a :class:`~winding_env.products.Product`), ``edge_length``, ``core_center``,
      ``tcp_speed`` (modify the product), ``layers`` (None: the product's, 4; 1 gives a short task
      of about 600 control steps), ``edges`` (keep only the first n edges, for quick tests),
      ``reference`` (``"planned"`` or ``"interpolated"``);
    * conditions: ``scenario`` (``"nominal"``; a preset name, a
      :class:`~winding_env.scenarios.Scenario` or its dict form), ``presets`` (the table a preset
      name is read from, :data:`winding_env.scenarios.PRESET_TABLES`: ``"v0"``, v1's ``"v1"``),
      ``episode_length``, ``terminate_on_targets``; ``payload_mass``,
      ``thread_tension``, ``viscous_friction``, ``coulomb_friction``, ``servo_bandwidth``,
      ``joint_noise_std`` replace the scenario's base conditions;
    * targets: ``rmse_target_mm`` (1.0), ``rms_du_target`` (0.025), ``sat_target`` (0.01),
      ``max_error_target_mm`` (2.0), ``winding_errors`` (False), ``tilt_target_deg`` (15.0),
      ``alignment_target_deg`` (12.0);
    * weights and reward: ``initial_q``, ``initial_r``, ``reward_weights``;
    * solver and outputs: ``solver`` (``"rti"``, the fast Gauss-Newton real-time iteration;
      ``"ipopt"``, the paper's solver), ``ipopt_compiled`` (False; with ``"ipopt"``, evaluate its
      NLP functions in compiled C instead of CasADi's virtual machine), ``wall_clock_kpis``
      (False), ``abort_error_mm`` (500); ``pose_aware`` (False; True adds the NMPC's nozzle-axis
      and posture terms toward the planned joints, with the fixed weights ``axis_weight`` and
      ``posture_weight``, each in [0, 1e6], 0 by default);
    * or a complete ``config`` (:class:`EnvConfig`), which excludes the others.

    ``info`` of every repetition: ``kpi`` (the KPIs of :mod:`winding_env.kpi`, the winding KPIs
    included), ``e``, ``weights``, ``targets_met``, ``reward_terms``, ``repetition`` (1-based in
    the episode), ``conditions`` (the hidden conditions of the repetition, for analysis: a tuner
    that reads them cheats), ``product``, ``abrupt_change`` (a step, jump or product switch of the
    scenario took effect at this repetition; hidden too), ``aborted`` (None or ``{"reason", "step", "error_mm"}``),
    ``action_clipped``, ``collision``, ``clearance``, ``trajectory``, ``tracking_error`` (``{"tcp": (K, 3) m,
    "joints": (K, 6) rad}``: the measured TCP path and joints minus the true reference, what a learner of the
    reference reads) and ``correction`` (None, or the size of the correction of the reference the repetition
    ran with: :meth:`set_correction`; the KPIs are always the true path's). The NMPC's wall times are in
    :attr:`last_timing`; :meth:`timing_hook` times every control step (plant, NMPC, loop).

    Clearances come from the physics engine (:mod:`winding_env.clearance`: the core and the
    nozzle as PyBullet collision bodies, the logged joint path replayed in a kinematic client):
    ``info["kpi"]`` has ``core_clearance_min_mm`` (any link or the nozzle body to the core) and
    ``self_clearance_min_mm`` (checked link pairs), negative for a penetration depth; they are
    reported only, not in e or the targets. ``info["collision"]`` is None, or
    ``{"first": ..., "worst": ...}``, each ``{"sample", "link", "with", "depth_mm"}``: the first
    sample at which a link or the nozzle body penetrates the core (``"with": "core"``) or two
    checked links overlap, and the deepest penetration. ``info["clearance"]`` details the
    minima (``core_mm``, ``core_link``, ``core_sample``, ``tip_core_mm`` of the thread-contact
    tip, which works next to the core by design, ``self_mm``, ``self_pair``, ``self_sample``)
    and the same for the planned joint path under ``"planned"``. ``info["joint_deviation_rad"]``:
    the largest ``|q - q*|`` of each joint from the planned joints (their maximum is the KPI
    ``joint_deviation_max_rad``).

    ## Version History

    * v1: the winding-complete task (``winding_env.ENV_VERSIONS``): the pose-aware NMPC with its
      two weights in the action, the nozzle-aware planner (the nozzle body clears the core on the
      planned path), tilt and clearance in e and the targets, a collision never meets the spec.
      Every keyword of v0 is accepted and overrides v1's defaults. Its preset names read the
      table ``"v1"``: the same physical stories as v0's, with magnitudes calibrated on v1's
      1-layer task so that adaptation has something to gain (docs/results/v1_presets.md).
    * v0: initial version (planned reference, tracking NMPC); conditions, scenarios and products
      added with ``nominal`` as the default, which keeps v0's results bit-identical; the physics
      engine's clearances and collisions added to ``info`` (reported only: observation, reward
      and ``targets_met`` unchanged); a correction of the reference
      (:meth:`set_correction`, ``reset(options={"correction": ...})``) and ``info["tracking_error"]`` added, without
      a correction every result bit-identical (both versions).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, render_mode: str | None = None, *, config: EnvConfig | None = None, **kwargs: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        if config is not None and kwargs:
            raise ValueError(f"pass either config or keyword arguments, not both (got {sorted(kwargs)})")
        if config is None:
            try:
                config = config_from_kwargs(**kwargs)
            except TypeError as exc:  # an unknown keyword
                raise ValueError(f"TetraWinding: {exc}") from exc
        self.config = config
        self.render_mode = render_mode
        self.action_map = config.action_map
        self.action_space = gym.spaces.Box(-1.0, 1.0, (self.action_map.n,), np.float32)
        self._high = _error_upper_bounds(config)
        self.observation_space = gym.spaces.Box(-1.0, self._high.astype(np.float32), (config.n_errors,), np.float32)
        # every product the scenario can use, planned (or loaded) now rather than in the middle of an episode
        self._tasks: dict[str, TaskData] = {}
        self._labels: dict[str, str] = {}  # schedule name -> the product's name in info
        for name in config.scenario.products():
            product = config.product if name == config.scenario.product else get_product(name)
            self._tasks[name] = task_data(config.task_of(product), config.reference, config.planner)
            self._labels[name] = next((n for n, p in PRODUCTS.items() if p == product), "custom")
        self._controller = TrackingNMPC(config.controller)
        self._plant = PybulletPlant(config.plant, np.array(config.task.tcp_offset))
        self._clearance = ClearanceScene(config.planner.nozzle or geometry.Nozzle(), tuple(config.task.tcp_offset))
        self._planned_clearance: dict[str, ClearanceReport] = {}
        self._last_log: RepetitionLog | None = None
        self._last_obs: NDArray[np.float32] | None = None
        self._last_timing: dict[str, float] = {}
        self._on_step: StepHook | None = None
        self._repetition = 0
        self._steps = 0
        self._schedule: list[tuple[Conditions, str]] = []
        self._abrupt: list[bool] = []
        self._current = config.scenario.product
        self._correction: ReferenceCorrection | None = None

    # ------------------------------------------------------------------ weights
    @staticmethod
    def weights_to_action(q_diag: ArrayLike, r_diag: ArrayLike) -> FloatArray:
        """The 9-element action (float64, inside the box) that selects ``diag(Q)``, ``diag(R)``: v0's map
        (any version: :attr:`action_map`, ``to_action`` and ``to_weights``)."""
        return wmap.weights_to_action(q_diag, r_diag)

    @staticmethod
    def action_to_weights(action: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """``(diag Q, diag R)`` selected by a 9-element action (v0's map: see :meth:`weights_to_action`)."""
        return wmap.action_to_weights(action)

    # ------------------------------------------------------------------ accessors
    @property
    def task_data(self) -> TaskData:
        """Reference and winding geometry of the current product."""
        return self._tasks[self._current]

    @property
    def reference(self) -> Reference:
        """The reference (t, p, q, u) of the current product."""
        return self.task_data.reference

    @property
    def core(self) -> geometry.TetrahedralCore:
        """The winding core of the current product (``vertices``: (4, 3), robot base frame)."""
        return self.task_data.task.core

    @property
    def last_log(self) -> RepetitionLog | None:
        """Log of the last repetition (solve times included), or None before the first."""
        return self._last_log

    @property
    def last_timing(self) -> dict[str, float]:
        """The NMPC's wall-time KPIs (``solve_time_ms_*``) of the last repetition, ms.

        Wall-clock figures depend on the machine and its load, so they are kept out of ``info``
        (whose every other value is a function of the seed and the actions) unless
        ``wall_clock_kpis=True``.
        """
        return dict(self._last_timing)

    @contextlib.contextmanager
    def timing_hook(self, hook: StepHook | None = None) -> Iterator[StepHook]:
        """In the ``with`` block, call ``hook`` after every control step with its
        :class:`~winding_env.rollout.StepTiming` (None: a new :class:`~winding_env.rollout.TimingProfile`, which
        sums them); yields it. Observations and infos stay bit-identical (the same calls in the same order)."""
        used: StepHook = TimingProfile() if hook is None else hook
        saved, self._on_step = self._on_step, used
        try:
            yield used
        finally:
            self._on_step = saved

    def physics_floor_s(self, steps: int) -> float:
        """Seconds that PyBullet's own calls of ``steps`` control steps take on this machine, with none of the
        plant's Python around them (:meth:`~winding_env.plant.PybulletPlant.time_physics_calls`): the floor of a
        repetition of ``steps`` steps with this plant. It moves the simulated robot; the next ``reset`` starts
        from the task's initial state as always.

        Raises:
            ValueError: If ``steps`` is not a positive integer.
        """
        return self._plant.time_physics_calls(steps)

    @property
    def last_solver_stats(self) -> dict[str, Any]:
        """CasADi's ``Function.stats()`` of the NMPC's last solve (IPOPT: ``iter_count``, ``t_wall_nlp_*``, ...)."""
        with contextlib.suppress(RuntimeError):  # rti, called through Function.buffer, has none: {}
            return dict(self._controller.solver_function.stats())
        return {}

    @property
    def episode_length(self) -> int:
        """Steps after ``reset`` before the episode is truncated."""
        return self.config.episode_steps

    @property
    def schedule(self) -> list[tuple[Conditions, str]]:
        """The current episode's ``(conditions, product)`` per repetition (hidden from tuners)."""
        return list(self._schedule)

    # ------------------------------------------------------------------ feedforward correction
    @property
    def correction(self) -> ReferenceCorrection | None:
        """The correction of the reference the next repetitions run with (None: the true reference)."""
        return self._correction

    def set_correction(self, correction: ReferenceCorrection | dict[str, Any] | None) -> None:
        """Track ``reference + correction`` from the next repetition on, until replaced (None: none) or ``reset``.

        The NMPC is handed the corrected TCP path (and, with ``joints``, the corrected planned joints); the
        KPIs, the error vector, ``info["trajectory"]`` (``p_ref``, ``q_ref``) and ``info["tracking_error"]``
        stay those of the true reference. A correction with another number of samples than the current
        product's reference (after a product change) is not applied: ``info["correction"]`` is None then.

        Raises:
            ValueError: If ``correction`` is not None, a :class:`~winding_env.envs.correction.ReferenceCorrection`
                or its dict form ``{"tcp": (K, 3), "joints": (K, 6)}``, or its arrays are invalid.
        """
        self._correction = as_correction(correction)

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Start an episode: draw its schedule, run repetition 0 with the initial weights."""
        super().reset(seed=seed)
        q_diag = np.array(self.config.initial_q)
        r_diag = np.array(self.config.initial_r)
        pose = (self.config.axis_weight, self.config.posture_weight)
        keys = [*self.action_map.keys, "correction", "snapshot"]
        if options is not None and not isinstance(options, Mapping):
            raise ValueError(f"options must be None or a dict with keys {keys}, got {options!r}")
        if options:
            unknown = set(options) - set(keys)
            if unknown:
                raise ValueError(f"unknown reset options {sorted(unknown)}; accepted: {keys}")
            if "snapshot" in options:
                if set(options) != {"snapshot"}:
                    raise ValueError(f"reset option 'snapshot' excludes {keys[:-1]}")
                return self._restore(options["snapshot"])
            q_diag, r_diag = checked_weights(options.get("Q", q_diag), options.get("R", r_diag),
                                             "options['Q']", "options['R']")
            if "pose" in options:
                pose = checked_pose(self.config, options["pose"])
        self._correction = as_correction(options.get("correction")) if options else None
        self._schedule, self._abrupt = self.config.scenario.draw(self.np_random, self.episode_length + 1)
        self._repetition = 0
        self._steps = 0
        e, info, _ = self._run(q_diag, r_diag, pose)
        info["action_clipped"] = False
        return e.astype(np.float32), info

    def step(
        self, action: ArrayLike
    ) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        """Run one repetition with the weights selected by ``action``."""
        if not self._schedule:
            raise RuntimeError("call reset() before step()")
        try:
            kind = np.asarray(action).dtype.kind
        except ValueError:  # ragged nesting
            kind = "O"
        n = self.action_map.n
        if kind not in "iuf":
            raise ValueError(f"action must be {n} real numbers in [-1, 1], got {action!r}")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (n,):
            raise ValueError(f"action must have shape ({n},), got {a.shape}")
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            raise ValueError(f"action has non-finite elements at indices {bad.tolist()}: {a.tolist()}")
        clipped = bool(np.any(np.abs(a) > 1.0))
        if clipped:
            logger.debug("action %s outside [-1, 1]: clipped", a)
            a = np.clip(a, -1.0, 1.0)
        w = self.action_map.to_weights(a)
        pose = (float(w["pose"][0]), float(w["pose"][1])) if "pose" in w else \
            (self.config.axis_weight, self.config.posture_weight)
        self._steps += 1
        e, info, reward = self._run(w["Q"], w["R"], pose)
        info["action_clipped"] = clipped
        terminated = self.config.terminates_on_targets and bool(info["targets_met"])
        truncated = self._steps >= self.episode_length
        return e.astype(np.float32), float(reward), terminated, truncated, info

    # ------------------------------------------------------------------ one repetition
    def _simulate(self, task: TaskData, cond: Conditions, q_diag: FloatArray, r_diag: FloatArray,
                  pose: tuple[float, float], reference: Reference) -> tuple[RepetitionLog, Abort | None]:
        log, abort = run_repetition(
            reference, self._controller, self._plant, q_diag, r_diag, rng=self.np_random,
            conditions=cond, anchors=task.anchor if cond.thread_tension > 0.0 else None,
            abort_error=1e-3 * self.config.abort_error_mm, on_step=self._on_step, axis_weight=pose[0],
            posture_weight=pose[1], tool_axis_ref=task.tool_axis,
        )
        if reference is not task.reference:  # the log of the true path: the KPIs never see the correction
            n = log.t.shape[0]
            log = dataclasses.replace(log, p_ref=np.array(task.reference.p[:n]), q_ref=np.array(task.reference.q[:n]))
        return log, abort

    def _run(self, q_diag: FloatArray, r_diag: FloatArray, pose: tuple[float, float]
             ) -> tuple[FloatArray, dict[str, Any], float]:
        if self._plant.client_id is None:
            raise RuntimeError("the environment is closed")
        index = min(self._repetition, len(self._schedule) - 1)
        cond, product = self._schedule[index]
        abrupt = self._abrupt[index] if index == self._repetition else False
        self._current = product
        task = self._tasks[product]
        rng_state = self.np_random.bit_generator.state
        reference, corrected = task.reference, None
        if self._correction is not None:
            if self._correction.n_samples == task.reference.n_samples:
                reference, corrected = self._correction.apply(task.reference), self._correction.summary()
            else:
                logger.info("correction of %d samples not applied to the reference of %d (product %s)",
                            self._correction.n_samples, task.reference.n_samples, product)
        try:
            log, abort = self._simulate(task, cond, q_diag, r_diag, pose, reference)
        except pb.error as exc:  # the physics server died mid-repetition: restart it, rerun from the same state
            logger.warning("PyBullet failed during a repetition (%s): restarting it and running the repetition again",
                           exc)
            self.np_random.bit_generator.state = rng_state
            if not self._plant.ensure_connected():
                raise PlantError(f"PyBullet failed during a repetition, its client still connected: {exc}") from exc
            log, abort = self._simulate(task, cond, q_diag, r_diag, pose, reference)
        self._last_log = log
        self._repetition += 1
        kpi = compute_kpis(log)
        kpi.update(winding_kpis(log, task.tool_axis, task.anchor, task.tangent, task.alignment_weight))
        clearance = self._clearance.check(log.q, task.task.core.vertices)
        kpi.update(clearance_kpis(clearance.core, clearance.self_clearance))
        deviation = joint_deviation(log)
        kpi["joint_deviation_max_rad"] = float(np.max(deviation))
        if product not in self._planned_clearance:
            self._planned_clearance[product] = self._clearance.check(task.reference.q, task.task.core.vertices)
        self._last_timing = {k: kpi[k] for k in WALL_CLOCK_KPIS}
        trajectory = log.as_dict()
        if not self.config.wall_clock_kpis:
            kpi = {k: v for k, v in kpi.items() if k not in WALL_CLOCK_KPIS}
            del trajectory["solve_time_s"]
        cfg = self.config
        targets = repetition_targets(cfg, task.planned_rms_du)
        result = score(cfg, self._high, kpi, abort is not None, clearance.first_collision is not None, targets)
        e = result.e
        if abort is not None:
            logger.info("repetition %d aborted (%s at step %d)", self._repetition, abort.reason, abort.step)
        weights: dict[str, list[float]] = {"Q": q_diag.tolist(), "R": r_diag.tolist()}
        if cfg.pose_action:
            weights["pose"] = [float(pose[0]), float(pose[1])]
        info: dict[str, Any] = {
            "kpi": kpi,
            "e": result.named(cfg),
            "weights": weights,
            "targets_met": result.met,
            "targets": {"rms_du": targets.rms_du},
            "reward_terms": result.terms,
            "repetition": self._repetition,
            "conditions": cond.to_dict(),
            "product": self._labels[product],
            "abrupt_change": abrupt,
            "aborted": None if abort is None else {"reason": abort.reason, "step": abort.step,
                                                   "error_mm": 1e3 * abort.value},
            "collision": None if clearance.first_collision is None or clearance.worst_collision is None else
            {"first": clearance.first_collision.to_dict(), "worst": clearance.worst_collision.to_dict()},
            "clearance": {**clearance.to_info(), "planned": self._planned_clearance[product].to_info()},
            "joint_deviation_rad": deviation.tolist(),
            "trajectory": trajectory,
            "tracking_error": {"tcp": log.p_meas - log.p_ref, "joints": log.q - log.q_ref},
            "correction": corrected,
        }
        self._last_obs = e.astype(np.float32)
        return e, info, result.reward

    # ------------------------------------------------------------------ snapshots (resumable runs)
    def snapshot(self) -> dict[str, Any]:
        """The env's episode state after the last repetition, JSON-ready.

        ``reset(options={"snapshot": s})`` restores it in a new env of the same configuration: the
        generator state, the episode's schedule and counters, and the last observation.
        """
        if not self._schedule or self._last_obs is None:
            raise RuntimeError("no state to snapshot before the first reset")
        return EpisodeState(
            np_random=self.np_random.bit_generator.state, np_random_seed=self._np_random_seed,
            repetition=self._repetition, steps=self._steps, product=self._current, schedule=self._schedule,
            abrupt=self._abrupt, obs=self._last_obs,
        ).encode()

    def _restore(self, snap: Any) -> tuple[NDArray[np.float32], dict[str, Any]]:
        state = decode(snap, set(self._tasks), (self.config.n_errors,))
        try:
            self.np_random.bit_generator.state = state.np_random
        except (TypeError, ValueError, KeyError) as exc:
            raise ValueError(f"invalid snapshot: its np_random state is not this env's generator's: {exc}") from exc
        self._np_random_seed = state.np_random_seed
        self._schedule, self._repetition, self._steps = state.schedule, state.repetition, state.steps
        self._current, self._abrupt, self._last_obs = state.product, state.abrupt, state.obs
        self._correction = None
        return state.obs, {"restored": True, "repetition": state.repetition}

    # ------------------------------------------------------------------ rendering and lifetime
    def render(self) -> NDArray[np.uint8] | None:  # type: ignore[override]
        """An RGB image of the robot, the core and the executed vs reference path."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        from winding_env.render import render_scene

        return render_scene(self.core, self.reference, self._last_log, self.task_data.task.tcp_offset)

    def close(self) -> None:
        """Release the physics client."""
        for part in (getattr(self, "_plant", None), getattr(self, "_clearance", None)):
            if part is not None:
                part.close()
        super().close()

    # ------------------------------------------------------------------ pickling
    def __getstate__(self) -> dict[str, Any]:
        return {
            "config": self.config,
            "render_mode": self.render_mode,
            "np_random": self._np_random,
            "np_random_seed": self._np_random_seed,
            "repetition": self._repetition,
            "steps": self._steps,
            "schedule": self._schedule,
            "abrupt": self._abrupt,
            "current": self._current,
            "last_log": self._last_log,
            "last_obs": self._last_obs,
            "correction": self._correction,
        }

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(render_mode=state["render_mode"], config=state["config"])  # type: ignore[misc]
        self._np_random = state["np_random"]
        self._np_random_seed = state["np_random_seed"]
        self._repetition = state["repetition"]
        self._steps = state["steps"]
        self._schedule = state["schedule"]
        self._abrupt = state["abrupt"]
        self._current = state["current"]
        self._last_log = state["last_log"]
        self._last_obs = state["last_obs"]
        self._correction = state.get("correction")
