"""``TetraWinding-v0``: one Gymnasium step is one full winding repetition."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from winding_env import geometry
from winding_env.envs import weights as wmap
from winding_env.kpi import (
    ERROR_NAMES,
    WALL_CLOCK_KPIS,
    KpiTargets,
    compute_kpis,
    error_vector,
    targets_met,
    weighted_cost,
)
from winding_env.nmpc import ControllerConfig, TrackingNMPC
from winding_env.planner import PlannerConfig, plan_reference
from winding_env.plant import PlantConfig, PybulletPlant
from winding_env.reference import Reference, TaskConfig, build_reference
from winding_env.rollout import run_repetition
from winding_env.trajectory import RepetitionLog

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class EnvConfig:
    """The complete, immutable configuration of a :class:`TetraWindingEnv`.

    Attributes:
        task: Core, pattern and reference parameters.
        reference: ``"planned"`` (the open-loop NMPC planner of eq:pp:nmpc, cached on disk) or
            ``"interpolated"`` (the geometric path solved by IK, the planner's input).
        planner: Planner weights and constraints (used when ``reference == "planned"``).
        controller: Tracking-NMPC structure (horizon, sampling time, solver).
        plant: Simulator and servo parameters.
        targets: KPI targets of the error vector.
        initial_q: diag(Q) of the repetition run by ``reset`` (paper: identity).
        initial_r: diag(R) of the repetition run by ``reset`` (paper: identity).
        reward_weights: ``w`` of the reward ``-sum_i w_i e_i^2``, in the order of e.
        wall_clock_kpis: Put the NMPC wall-time KPIs (``solve_time_ms_*``) in ``info["kpi"]``.
            They are the only output that is not a deterministic function of the seed and the
            actions; switch them off to compare infos bit for bit.
    """

    task: TaskConfig = field(default_factory=TaskConfig)
    reference: str = "planned"
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    targets: KpiTargets = field(default_factory=KpiTargets)
    initial_q: tuple[float, ...] = (1.0, 1.0, 1.0)
    initial_r: tuple[float, ...] = (1.0,) * 6
    reward_weights: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    wall_clock_kpis: bool = True

    def __post_init__(self) -> None:
        if self.reference not in ("planned", "interpolated"):
            raise ValueError(f"reference must be 'planned' or 'interpolated', got {self.reference!r}")
        wmap.weights_to_action(self.initial_q, self.initial_r)  # validates shapes and bounds
        rw = np.asarray(self.reward_weights, dtype=float)
        if rw.shape != (4,) or not np.all(np.isfinite(rw)) or np.any(rw < 0.0):
            raise ValueError(f"reward_weights must be 4 finite non-negative numbers, got {self.reward_weights}")
        if not np.allclose(self.controller.tcp_offset, self.task.tcp_offset):
            raise ValueError("the controller and the task must use the same TCP offset")
        if not np.isclose(self.controller.dt, self.task.dt) or not np.isclose(self.plant.control_dt, self.task.dt):
            raise ValueError("the reference, the controller and the plant must share one sampling time")


#: No TCP of a UR10e (reach 1.3 m) can be further than this from a reference inside its workspace, mm.
_MAX_DISTANCE_MM = 4000.0


def _error_upper_bounds(targets: KpiTargets) -> NDArray[np.float32]:
    """Largest value each component of e can take (so that the observation space is bounded).

    Errors are below :data:`_MAX_DISTANCE_MM`; an increment ``u_k - u_{k-1}`` of a joint is at
    most twice its velocity limit; a ratio is at most 1.
    """
    from winding_env import robot

    du_max = 2.0 * float(np.max(robot.joint_limits().qd_max))
    kpi_max = np.array([_MAX_DISTANCE_MM, du_max, 1.0, _MAX_DISTANCE_MM])
    return ((kpi_max - targets.as_array()) / targets.as_array()).astype(np.float32)


class TetraWindingEnv(gym.Env[NDArray[np.float32], NDArray[np.float32]]):
    """Carbon-fibre winding of a tetrahedral core by a UR10e under a tracking NMPC.

    ## Description

    A PyBullet UR10e winds thread around a regular tetrahedral core (80 mm edge) by following a
    reference TCP path (planned once by the open-loop NMPC planner of eq:pp:nmpc) under a
    closed-loop CasADi NMPC (horizon 10, 8 ms sampling). One
    ``step`` runs one complete repetition of the task with the NMPC weights given by the action
    and returns the normalised KPI errors of that repetition (eq:ek:definition of the paper
    "Iterative Tuning of Nonlinear Model Predictive Control for Robotic Manufacturing Tasks").
    An episode is a tuning session of up to 10 repetitions (the paper's l_max).

    ## Action Space

    ``Box(-1, 1, (9,), float32)``: normalised log10-weights. Elements 0-2 map to ``diag(Q)`` in
    ``[1, 1e6]`` (TCP position tracking, m^-2), elements 3-8 to ``diag(R)`` in ``[1e-6, 1]``
    (control increments ``u_k - u_{k-1}``, (rad/s)^-2); -1 is the lower bound, +1 the upper.
    Use :meth:`weights_to_action` and :meth:`action_to_weights` to convert. Actions are used in
    float64; a finite action outside the box is clipped and ``info["action_clipped"]`` is True;
    an action of the wrong shape or with non-finite elements raises ``ValueError``.

    ## Observation Space

    ``Box(-1, high, (4,), float32)``: ``e = [e_rmse, e_du, e_sat, e_max]`` with
    ``e_i = (KPI_i - target_i) / target_i`` for the tracking RMSE (mm), the RMS of the control
    increments (rad/s), the saturation ratio and the maximum tracking error (mm). Negative is
    better than the target. ``high`` is the largest value each component can physically take
    (errors below 4 m, increments below twice the velocity limit, ratios below 1).

    ## Rewards

    ``-sum_i w_i e_i^2`` with ``w = reward_weights`` (default all ones): the paper's signed
    objective, largest when every KPI sits exactly at its target. The terms are in
    ``info["reward_terms"]``.

    ## Starting State

    ``reset`` runs one repetition with the initial weights (``Q = I3``, ``R = I6`` as in the paper
    unless overridden by ``initial_q`` / ``initial_r`` or ``options={"Q": ..., "R": ...}``) and
    returns its error vector, so the first observation is a real measurement. Every repetition
    starts with the robot at rest on the first reference sample; the simulation is deterministic,
    and the seed only matters when ``joint_noise_std > 0``.

    ## Episode End

    ``terminated`` when all four KPIs meet their targets (every ``e_i <= 0``); truncated after 10
    repetitions by the registered ``TimeLimit``.

    ## Arguments

    ``gym.make("TetraWinding-v0", **kwargs)`` with keyword arguments ``render_mode``
    (``None`` or ``"rgb_array"``), ``layers`` (4; 1 gives a short task of about 600 control
    steps), ``edges`` (None; keep only the first n edges of the pattern, for quick tests),
    ``edge_length`` (0.08 m), ``core_center``, ``tcp_speed`` (0.2 m/s), ``reference``
    (``"planned"``: the open-loop NMPC planner's output, planned once and cached on disk;
    ``"interpolated"``: the geometric path solved by IK),
    ``rmse_target_mm`` (1.0), ``rms_du_target`` (0.025), ``sat_target`` (0.01),
    ``max_error_target_mm`` (2.0), ``initial_q``, ``initial_r``, ``reward_weights``,
    ``servo_bandwidth`` (250 rad/s), ``payload_mass`` (1.0 kg), ``joint_noise_std`` (0 rad),
    ``solver`` (``"rti"``, the fast Gauss-Newton real-time iteration; ``"ipopt"`` is the
    paper's solver), ``ipopt_compiled`` (False; with ``"ipopt"``, evaluate its NLP functions in
    compiled C instead of CasADi's virtual machine), ``wall_clock_kpis`` (True), or a complete ``config``
    (:class:`EnvConfig`), which excludes the others.

    ## Version History

    * v0: initial version (planned reference, tracking NMPC).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        render_mode: str | None = None,
        *,
        layers: int = 4,
        edges: int | None = None,
        edge_length: float = 0.08,
        core_center: tuple[float, float, float] = geometry.TetrahedralCore.center,
        tcp_speed: float = 0.20,
        reference: str = "planned",
        rmse_target_mm: float = 1.0,
        rms_du_target: float = 0.025,
        sat_target: float = 0.01,
        max_error_target_mm: float = 2.0,
        initial_q: ArrayLike = (1.0, 1.0, 1.0),
        initial_r: ArrayLike = (1.0,) * 6,
        reward_weights: ArrayLike = (1.0, 1.0, 1.0, 1.0),
        servo_bandwidth: float = PlantConfig.servo_bandwidth,
        payload_mass: float = PlantConfig.payload_mass,
        joint_noise_std: float = 0.0,
        solver: str = "rti",
        ipopt_compiled: bool = False,
        wall_clock_kpis: bool = True,
        config: EnvConfig | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        if config is None:
            cx, cy, cz = (float(c) for c in core_center)
            task = TaskConfig(
                core=geometry.TetrahedralCore(edge_length=float(edge_length), center=(cx, cy, cz)),
                layers=int(layers),
                edges=None if edges is None else int(edges),
                tcp_speed=float(tcp_speed),
            )
            config = EnvConfig(
                task=task,
                reference=reference,
                controller=ControllerConfig(
                    tcp_offset=task.tcp_offset, dt=task.dt, solver=solver, ipopt_compiled=ipopt_compiled
                ),
                plant=PlantConfig(
                    servo_bandwidth=float(servo_bandwidth),
                    payload_mass=float(payload_mass),
                    joint_noise_std=float(joint_noise_std),
                ),
                targets=KpiTargets(
                    rmse_mm=float(rmse_target_mm),
                    rms_du=float(rms_du_target),
                    sat_ratio=float(sat_target),
                    max_error_mm=float(max_error_target_mm),
                ),
                initial_q=tuple(float(x) for x in np.asarray(initial_q).reshape(-1)),
                initial_r=tuple(float(x) for x in np.asarray(initial_r).reshape(-1)),
                reward_weights=tuple(float(x) for x in np.asarray(reward_weights).reshape(-1)),  # type: ignore[arg-type]
                wall_clock_kpis=bool(wall_clock_kpis),
            )
        self.config = config
        self.render_mode = render_mode
        self.action_space = gym.spaces.Box(-1.0, 1.0, (wmap.N_WEIGHTS,), np.float32)
        self.observation_space = gym.spaces.Box(-1.0, _error_upper_bounds(config.targets), (4,), np.float32)
        if config.reference == "planned":
            self.reference: Reference = plan_reference(config.task, config.planner)
        else:
            self.reference = build_reference(config.task)
        self._controller = TrackingNMPC(config.controller)
        self._plant = PybulletPlant(config.plant, np.array(config.task.tcp_offset))
        self._last_log: RepetitionLog | None = None
        self._repetition = 0

    # ------------------------------------------------------------------ weights
    @staticmethod
    def weights_to_action(q_diag: ArrayLike, r_diag: ArrayLike) -> FloatArray:
        """Action (float64, inside the box) that selects ``diag(Q)``, ``diag(R)``."""
        return wmap.weights_to_action(q_diag, r_diag)

    @staticmethod
    def action_to_weights(action: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """``(diag Q, diag R)`` selected by an action inside the box."""
        return wmap.action_to_weights(action)

    @property
    def core(self) -> geometry.TetrahedralCore:
        """The winding core (``vertices`` is a (4, 3) array in the robot base frame)."""
        return self.config.task.core

    @property
    def last_log(self) -> RepetitionLog | None:
        """Log of the last repetition, or None before the first."""
        return self._last_log

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        """Start a tuning session: run one repetition with the initial weights."""
        super().reset(seed=seed)
        q_diag = np.array(self.config.initial_q)
        r_diag = np.array(self.config.initial_r)
        if options:
            unknown = set(options) - {"Q", "R"}
            if unknown:
                raise ValueError(f"unknown reset options {sorted(unknown)}; accepted: 'Q', 'R'")
            q_diag = np.asarray(options.get("Q", q_diag), dtype=float)
            r_diag = np.asarray(options.get("R", r_diag), dtype=float)
            wmap.weights_to_action(q_diag, r_diag)  # validates
        self._repetition = 0
        e, info = self._run(q_diag, r_diag)
        info["action_clipped"] = False
        return e.astype(np.float32), info

    def step(
        self, action: ArrayLike
    ) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        """Run one repetition with the weights selected by ``action``."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (wmap.N_WEIGHTS,):
            raise ValueError(f"action must have shape ({wmap.N_WEIGHTS},), got {a.shape}")
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            raise ValueError(f"action has non-finite elements at indices {bad.tolist()}: {a.tolist()}")
        clipped = bool(np.any(np.abs(a) > 1.0))
        if clipped:
            logger.debug("action %s outside [-1, 1]: clipped", a)
            a = np.clip(a, -1.0, 1.0)
        q_diag, r_diag = wmap.action_to_weights(a)
        e, info = self._run(q_diag, r_diag)
        info["action_clipped"] = clipped
        reward = -weighted_cost(e, np.array(self.config.reward_weights))
        return e.astype(np.float32), float(reward), targets_met(e), False, info

    def _run(self, q_diag: FloatArray, r_diag: FloatArray) -> tuple[FloatArray, dict[str, Any]]:
        if self._plant.client_id is None:
            raise RuntimeError("the environment is closed")
        log = run_repetition(
            self.reference, self._controller, self._plant, q_diag, r_diag,
            rng=self.np_random, joint_noise_std=self.config.plant.joint_noise_std,
        )
        self._last_log = log
        self._repetition += 1
        kpi = compute_kpis(log)
        trajectory = log.as_dict()
        if not self.config.wall_clock_kpis:
            kpi = {k: v for k, v in kpi.items() if k not in WALL_CLOCK_KPIS}
            del trajectory["solve_time_s"]
        e = error_vector(kpi, self.config.targets)
        w = np.array(self.config.reward_weights)
        info: dict[str, Any] = {
            "kpi": kpi,
            "e": {name: float(v) for name, v in zip(ERROR_NAMES, e, strict=True)},
            "weights": {"Q": q_diag.tolist(), "R": r_diag.tolist()},
            "targets_met": targets_met(e),
            "reward_terms": {name: float(-wi * v**2) for name, wi, v in zip(ERROR_NAMES, w, e, strict=True)},
            "repetition": self._repetition,
            "trajectory": trajectory,
        }
        return e, info

    def render(self) -> NDArray[np.uint8] | None:  # type: ignore[override]
        """An RGB image of the robot, the core and the executed vs reference path."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        from winding_env.render import render_scene

        return render_scene(self.core, self.reference, self._last_log, self.config.task.tcp_offset)

    def close(self) -> None:
        """Release the physics client."""
        plant = getattr(self, "_plant", None)
        if plant is not None:
            plant.close()
        super().close()

    # ------------------------------------------------------------------ pickling
    def __getstate__(self) -> dict[str, Any]:
        return {
            "config": self.config,
            "render_mode": self.render_mode,
            "np_random": self._np_random,
            "np_random_seed": self._np_random_seed,
            "repetition": self._repetition,
            "last_log": self._last_log,
        }

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(render_mode=state["render_mode"], config=state["config"])  # type: ignore[misc]
        self._np_random = state["np_random"]
        self._np_random_seed = state["np_random_seed"]
        self._repetition = state["repetition"]
        self._last_log = state["last_log"]
