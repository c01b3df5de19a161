"""The environment's configuration: one frozen :class:`EnvConfig`, built from ``gym.make`` keyword arguments.

Every keyword argument of ``TetraWinding-v0`` is validated before anything is planned, compiled or
simulated: a bad value raises ``ValueError`` naming the argument and what it accepts. There is one
validation path: each dataclass (:class:`EnvConfig` and its parts: ``Product``, ``Scenario``,
``Conditions``, ``KpiTargets``, ``WindingTargets``, ``ControllerConfig``...) validates itself when
it is built, and :func:`config_from_kwargs` only builds them, so a value refused as a keyword is
refused in a dataclass too.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from winding_env.conditions import Conditions
from winding_env.envs import weights as wmap
from winding_env.geometry import Nozzle
from winding_env.kpi import KpiTargets, WindingTargets, target_keywords
from winding_env.nmpc import ControllerConfig
from winding_env.planner import PlannerConfig
from winding_env.plant import PlantConfig
from winding_env.products import DEFAULT_PRODUCT, Product, get_product
from winding_env.reference import TaskConfig
from winding_env.rollout import ABORT_ERROR
from winding_env.scenarios import PRESETS, Scenario, get_scenario, preset_table

#: Default bound on the TCP error beyond which a repetition is aborted, mm: :data:`winding_env.rollout.ABORT_ERROR`.
ABORT_ERROR_MM = 1e3 * ABORT_ERROR


@dataclass(frozen=True)
class EnvConfig:
    """The complete, immutable configuration of a :class:`~winding_env.envs.TetraWindingEnv`.

    Attributes:
        product: The product of repetition 0 (a scenario may switch it later).
        layers: Override of every product's layers (None: each product's own).
        edges: Keep only the first ``edges`` edges of every product's pattern (short test tasks).
        scenario: The schedule of conditions (and products) over an episode.
        episode_length: Repetitions after ``reset`` before the episode is truncated (None: the
            scenario's; ``nominal``: 10, the paper's l_max).
        terminate_on_targets: End the episode when a repetition meets every target (None: only
            under ``nominal``, the paper's rule; under a changing scenario meeting the targets
            once does not end the job).
        reference: ``"planned"`` (the open-loop NMPC planner, cached on disk) or
            ``"interpolated"`` (the geometric path solved by IK).
        planner: Planner weights and constraints.
        controller: Tracking-NMPC structure and backend.
        plant: Simulator parameters.
        targets: KPI targets of the error vector.
        winding_errors: Append ``[e_tilt, e_align]`` to the error vector (default False: e is the
            paper's four).
        part_errors: Append ``[e_tilt, e_clear]`` instead (``TetraWinding-v1``): the nozzle's
            tilt and the core clearance of the links and the nozzle body enter e and the targets,
            and a repetition that collides (``info["collision"]``) never meets the spec.
        winding_targets: Targets of the extra components (tilt, alignment, clearance).
        initial_q: diag(Q) of the repetition run by ``reset`` (paper: identity).
        initial_r: diag(R) of the repetition run by ``reset`` (paper: identity).
        reward_weights: ``w`` of the reward ``-sum_i w_i e_i^2``, in the order of e.
        wall_clock_kpis: Also put the NMPC wall-time KPIs (``solve_time_ms_*``) in
            ``info["kpi"]`` (they are always in ``env.unwrapped.last_timing``). Off by default: they
            are the only output that is not a function of the seed and the actions.
        abort_error_mm: A repetition whose TCP error exceeds this is aborted, mm.
        axis_weight: ``w_axis`` of the pose-aware NMPC's nozzle-axis term in every repetition (needs
            ``controller.pose_aware``; 0: off); with ``pose_action``, of the repetition run by
            ``reset`` only, and within :data:`~winding_env.envs.weights.AXIS_BOUNDS`.
        posture_weight: ``w_posture`` of its posture term, every joint (needs ``controller.pose_aware``);
            with ``pose_action`` as ``axis_weight``, within :data:`~winding_env.envs.weights.POSTURE_BOUNDS`.
        plan_rate_target: The control-rate target is the larger of ``targets.rms_du`` and the
            RMS increment of the current product's planned path (``TetraWinding-v1``): the loop
            may be as rough as the path it follows, not rougher (``info["targets"]["rms_du"]``).
        pose_action: The action carries ``[w_axis, w_posture]`` too (11 elements,
            :class:`~winding_env.envs.weights.ActionMap`; ``TetraWinding-v1``). Needs
            ``controller.pose_aware``.
    """

    product: Product = field(default_factory=Product)
    layers: int | None = None
    edges: int | None = None
    scenario: Scenario = field(default_factory=lambda: PRESETS["nominal"])
    episode_length: int | None = None
    terminate_on_targets: bool | None = None
    reference: str = "planned"
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    plant: PlantConfig = field(default_factory=PlantConfig)
    targets: KpiTargets = field(default_factory=KpiTargets)
    winding_errors: bool = False
    winding_targets: WindingTargets = field(default_factory=WindingTargets)
    initial_q: tuple[float, ...] = (1.0, 1.0, 1.0)
    initial_r: tuple[float, ...] = (1.0,) * 6
    reward_weights: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)
    wall_clock_kpis: bool = False
    abort_error_mm: float = ABORT_ERROR_MM
    axis_weight: float = 0.0
    posture_weight: float = 0.0
    part_errors: bool = False
    pose_action: bool = False
    plan_rate_target: bool = False

    def __post_init__(self) -> None:
        """Validate the configuration as a whole (each part validated itself when it was built).

        Numbers are converted as they are checked: ``layers``, ``edges`` and ``episode_length`` to
        int, the weights to tuples of floats, the flags to bool, ``abort_error_mm`` to float.

        Raises:
            ValueError: Naming the field and what it accepts; also when the parts disagree (TCP
                offset, sampling time) or ``abort_error_mm`` does not exceed the max-error target.
        """
        for name, cls in (("product", Product), ("scenario", Scenario), ("planner", PlannerConfig),
                          ("controller", ControllerConfig), ("plant", PlantConfig), ("targets", KpiTargets),
                          ("winding_targets", WindingTargets)):
            if not isinstance(getattr(self, name), cls):
                raise ValueError(f"{name} must be a {cls.__module__}.{cls.__name__}, got {getattr(self, name)!r}")
        if not isinstance(self.reference, str) or self.reference not in ("planned", "interpolated"):
            raise ValueError(f"reference must be 'planned' or 'interpolated', got {self.reference!r}")
        set_ = object.__setattr__  # frozen: the converted values replace the given ones
        set_(self, "layers", _optional_int("layers", self.layers, 1, 20))
        set_(self, "edges", _optional_int("edges", self.edges, 1, 8 * 20))
        set_(self, "episode_length", _optional_int("episode_length", self.episode_length, 1, 10_000))
        for name in ("winding_errors", "wall_clock_kpis", "part_errors", "pose_action", "plan_rate_target"):
            set_(self, name, _flag(name, getattr(self, name)))
        if self.terminate_on_targets is not None:
            set_(self, "terminate_on_targets", _flag("terminate_on_targets", self.terminate_on_targets, "None, "))
        set_(self, "initial_q", _weights("initial_q", self.initial_q, wmap.N_Q, wmap.Q_BOUNDS))
        set_(self, "initial_r", _weights("initial_r", self.initial_r, wmap.N_R, wmap.R_BOUNDS))
        n_e = self.n_errors
        rw = _weights("reward_weights", self.reward_weights, n_e)
        if not all(math.isfinite(w) and w >= 0.0 for w in rw):
            raise ValueError(f"reward_weights must be {n_e} finite non-negative numbers (one per component of e), "
                             f"got {self.reward_weights}")
        set_(self, "reward_weights", rw)
        set_(self, "abort_error_mm", _number("abort_error_mm", self.abort_error_mm, 10.0, 4000.0, "mm"))
        if self.winding_errors and self.part_errors:
            raise ValueError("winding_errors and part_errors exclude each other (each appends two components to e)")
        w_axis, w_posture = _pose_weights(self.axis_weight, self.posture_weight, self.controller.pose_aware,
                                          self.pose_action)
        set_(self, "axis_weight", w_axis)
        set_(self, "posture_weight", w_posture)
        if self.abort_error_mm <= self.targets.max_error_mm:
            raise ValueError(f"abort_error_mm ({self.abort_error_mm:g} mm) must exceed the max-error target "
                             f"max_error_target_mm ({self.targets.max_error_mm:g} mm)")
        for name in self.scenario.products():
            self.task_of(get_product(name) if name != self.scenario.product else self.product)  # validates
        base = self.task_of(self.product)
        if not np.allclose(self.controller.tcp_offset, base.tcp_offset):
            raise ValueError(f"controller.tcp_offset {self.controller.tcp_offset} must be the task's tcp_offset "
                             f"{base.tcp_offset}")
        if not np.isclose(self.controller.dt, base.dt) or not np.isclose(self.plant.physics_dt * self.plant.substeps,
                                                                         base.dt):
            raise ValueError(f"controller.dt ({self.controller.dt:g} s) and plant.physics_dt * plant.substeps "
                             f"({self.plant.physics_dt * self.plant.substeps:g} s) must be the task's dt "
                             f"({base.dt:g} s): one sampling time")

    def task_of(self, product: Product) -> TaskConfig:
        """The task of ``product`` under this configuration's layer and edge overrides."""
        return product.task(edges=self.edges, layers=self.layers)

    @property
    def task(self) -> TaskConfig:
        """The task of the base product."""
        return self.task_of(self.product)

    @property
    def n_errors(self) -> int:
        """Length of the error vector e."""
        return 6 if self.winding_errors or self.part_errors else 4

    @property
    def action_map(self) -> wmap.ActionMap:
        """The action box and the weights it selects (9 weights, or 11 with ``pose_action``)."""
        return wmap.ActionMap(pose=self.pose_action)

    def initial_weights(self) -> dict[str, list[float]]:
        """The weights of the repetition run by ``reset``: ``"Q"``, ``"R"`` and, with ``pose_action``, ``"pose"``."""
        out = {"Q": list(self.initial_q), "R": list(self.initial_r)}
        if self.pose_action:
            out["pose"] = [self.axis_weight, self.posture_weight]
        return out

    @property
    def episode_steps(self) -> int:
        """Steps after ``reset`` before truncation."""
        return self.scenario.episode_length if self.episode_length is None else self.episode_length

    @property
    def terminates_on_targets(self) -> bool:
        """Whether meeting every target ends the episode."""
        if self.terminate_on_targets is None:
            return self.scenario.name == "nominal" and not self.scenario.changes
        return self.terminate_on_targets


def _number(name: str, value: Any, lo: float, hi: float, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value) \
            or not lo <= float(value) <= hi:
        raise ValueError(f"{name} must be a number in [{lo:g}, {hi:g}] {unit}, got {value!r}".rstrip())
    return float(value)


def _flag(name: str, value: Any, also: str = "") -> bool:
    if not isinstance(value, bool | np.bool_):
        raise ValueError(f"{name} must be {also}True or False, got {value!r}")
    return bool(value)


def _weights(name: str, value: Any, n: int, bounds: tuple[float, float] | None = None) -> tuple[float, ...]:
    """``value`` as ``n`` floats (a flat sequence or 1-D array of real numbers), within ``bounds`` if given."""
    try:
        arr = np.asarray(value)
        ok = arr.ndim == 1 and arr.dtype.kind in "iuf" and arr.shape == (n,) \
            and not any(isinstance(x, bool | np.bool_) for x in value)  # numpy turns [True, 0] into integers
    except (TypeError, ValueError):  # ragged nesting
        ok = False
    if not ok:
        raise ValueError(f"{name} must be {n} numbers (a flat sequence), got {value!r}")
    values = tuple(float(x) for x in arr)
    if bounds is not None and not all(math.isfinite(x) and bounds[0] * (1 - 1e-12) <= x <= bounds[1] * (1 + 1e-12)
                                      for x in values):
        raise ValueError(f"{name} must be {n} weights within the bounds [{bounds[0]:g}, {bounds[1]:g}], got {value!r}")
    return values


def checked_weights(q_diag: Any, r_diag: Any, q_name: str = "Q", r_name: str = "R"
                    ) -> tuple[wmap.FloatArray, wmap.FloatArray]:
    """``(diag Q, diag R)`` as float arrays, validated (shape, finiteness, the bounds of the action space).

    Raises:
        ValueError: Naming ``q_name`` or ``r_name`` and the accepted values.
    """
    q = _weights(q_name, q_diag, wmap.N_Q, wmap.Q_BOUNDS)
    r = _weights(r_name, r_diag, wmap.N_R, wmap.R_BOUNDS)
    return np.array(q), np.array(r)


def checked_pose(config: EnvConfig, value: Any) -> tuple[float, float]:
    """``reset(options={"pose": ...})``: ``[w_axis, w_posture]`` inside the action's bounds.

    Raises:
        ValueError: If the env's action carries no pose weights, or ``value`` is not two weights within the bounds.
    """
    if not config.pose_action:
        raise ValueError("reset option 'pose' needs an env whose action carries the pose weights "
                         "(pose_action=True, TetraWinding-v1)")
    try:
        pose = config.action_map.flat({"Q": config.initial_q, "R": config.initial_r, "pose": value})[wmap.N_WEIGHTS:]
    except ValueError as exc:
        raise ValueError(f"options['pose'] must be [w_axis, w_posture] within {wmap.AXIS_BOUNDS} and "
                         f"{wmap.POSTURE_BOUNDS}: {exc}") from exc
    return float(pose[0]), float(pose[1])


#: Bounds of the pose-aware NMPC's weights accepted from ``gym.make``.
POSE_WEIGHT_BOUNDS: tuple[float, float] = (0.0, 1e6)


def _pose_weights(axis_weight: Any, posture_weight: Any, pose_aware: bool, pose_action: bool) -> tuple[float, float]:
    """The pose-aware weights, validated: numbers in :data:`POSE_WEIGHT_BOUNDS`, non-zero only with ``pose_aware``;
    with ``pose_action`` (the initial weights of an 11-element action) inside the action's bounds."""
    if pose_action and not pose_aware:
        raise ValueError("pose_action (the pose-aware weights in the action) needs pose_aware=True")
    lo, hi = POSE_WEIGHT_BOUNDS
    if pose_action:
        (lo, hi), (plo, phi) = wmap.AXIS_BOUNDS, wmap.POSTURE_BOUNDS
    else:
        plo, phi = lo, hi
    w_axis = _number("axis_weight", axis_weight, lo, hi, "")
    w_posture = _number("posture_weight", posture_weight, plo, phi, "")
    if not pose_aware and (w_axis or w_posture):
        raise ValueError(f"axis_weight ({w_axis:g}) and posture_weight ({w_posture:g}) need pose_aware=True")
    return w_axis, w_posture


def _optional_int(name: str, value: Any, lo: int, hi: int) -> int | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not lo <= int(value) <= hi:
        raise ValueError(f"{name} must be None or an integer in [{lo}, {hi}], got {value!r}")
    return int(value)


def config_from_kwargs(
    *,
    product: str | Product = DEFAULT_PRODUCT,
    layers: int | None = None,
    edges: int | None = None,
    edge_length: float | None = None,
    core_center: ArrayLike | None = None,
    tcp_speed: float | None = None,
    scenario: str | Scenario | dict[str, Any] = "nominal",
    presets: str = "v0",
    episode_length: int | None = None,
    terminate_on_targets: bool | None = None,
    reference: str = "planned",
    rmse_target_mm: float = KpiTargets.rmse_mm,
    rms_du_target: float = KpiTargets.rms_du,
    sat_target: float = KpiTargets.sat_ratio,
    max_error_target_mm: float = KpiTargets.max_error_mm,
    winding_errors: bool = False,
    part_errors: bool = False,
    tilt_target_deg: float = WindingTargets.tilt_max_deg,
    alignment_target_deg: float = WindingTargets.alignment_rms_deg,
    clearance_target_mm: float = WindingTargets.core_clearance_mm,
    initial_q: ArrayLike = (1.0, 1.0, 1.0),
    initial_r: ArrayLike = (1.0,) * 6,
    reward_weights: ArrayLike | None = None,
    payload_mass: float | None = None,
    thread_tension: float | None = None,
    viscous_friction: float | ArrayLike | None = None,
    coulomb_friction: float | ArrayLike | None = None,
    servo_bandwidth: float | ArrayLike | None = None,
    joint_noise_std: float | None = None,
    solver: str = "rti",
    ipopt_compiled: bool = False,
    wall_clock_kpis: bool = False,
    abort_error_mm: float = ABORT_ERROR_MM,
    pose_aware: bool = False,
    axis_weight: float = 0.0,
    posture_weight: float = 0.0,
    pose_action: bool = False,
    nozzle_planner: bool = False,
    plan_rate_target: bool = False,
) -> EnvConfig:
    """An :class:`EnvConfig` from the env's keyword arguments (see the env's docstring).

    Product geometry keywords (``edge_length``, ``core_center``, ``tcp_speed``) modify the chosen
    product; plant keywords (one per field of :class:`~winding_env.conditions.Conditions`,
    ``payload_mass`` ... ``joint_noise_std``) replace the scenario's base conditions; target
    keywords set the fields of :class:`~winding_env.kpi.KpiTargets` and
    :class:`~winding_env.kpi.WindingTargets` (:func:`~winding_env.kpi.target_keywords`). Nothing
    is validated here: the dataclasses built from the keywords validate themselves.

    Raises:
        ValueError: On any invalid argument, naming it and the accepted values.
    """
    given = dict(locals())  # the keywords by name: the dataclasses' field names pick theirs
    geometry = {name: given[name] for name in ("edge_length", "core_center", "tcp_speed") if given[name] is not None}
    prod = get_product(product)
    if geometry:
        prod = replace(prod, **geometry)  # Product validates them
    try:
        preset_table(presets)
    except ValueError as exc:
        raise ValueError(f"presets: {exc}") from exc
    try:
        scen = get_scenario(scenario, presets)
    except ValueError as exc:
        raise ValueError(f"scenario: {exc}") from exc
    plant_values = {f.name: given[f.name] for f in fields(Conditions) if given[f.name] is not None}
    if plant_values:  # Conditions validates them (and names them): numbers, or six for a per-joint value
        scen = replace(scen, base=Conditions(**{**scen.base.to_dict(), **plant_values}))
    task = prod.task()  # its sampling time and TCP offset, which layers and edges do not change
    extended = _plain_bool(winding_errors) is True or _plain_bool(part_errors) is True
    n_e = 6 if extended else 4  # the default reward weights: one per component of e
    nozzle = _plain_bool(nozzle_planner)
    if not isinstance(nozzle, bool):
        raise ValueError(f"nozzle_planner must be True or False, got {nozzle_planner!r}")
    return EnvConfig(
        product=prod, layers=layers, edges=edges, scenario=scen, episode_length=episode_length,
        terminate_on_targets=terminate_on_targets, reference=reference,
        planner=PlannerConfig(nozzle=Nozzle()) if nozzle else PlannerConfig(),
        controller=ControllerConfig(tcp_offset=task.tcp_offset, dt=task.dt, solver=solver,
                                    ipopt_compiled=_plain_bool(ipopt_compiled), pose_aware=_plain_bool(pose_aware)),
        axis_weight=axis_weight,
        posture_weight=posture_weight,
        targets=KpiTargets(**{name: given[kw] for name, kw in target_keywords(KpiTargets).items()}),
        winding_errors=winding_errors,
        part_errors=part_errors,
        pose_action=pose_action,
        plan_rate_target=plan_rate_target,
        winding_targets=WindingTargets(**{name: given[kw] for name, kw in target_keywords(WindingTargets).items()}),
        initial_q=initial_q,  # type: ignore[arg-type]  # EnvConfig converts (and checks) any flat sequence
        initial_r=initial_r,  # type: ignore[arg-type]
        reward_weights=(1.0,) * n_e if reward_weights is None else reward_weights,  # type: ignore[arg-type]
        wall_clock_kpis=wall_clock_kpis,
        abort_error_mm=abort_error_mm,
    )


def _plain_bool(value: Any) -> Any:
    """A numpy bool as a Python bool (the keyword accepts both); anything else as it is, for its owner to check."""
    return bool(value) if isinstance(value, np.bool_) else value
