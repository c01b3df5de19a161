"""Task-level KPIs of one repetition and the normalised error vector of eq:ek:definition.

Pure functions of a :class:`~winding_env.trajectory.RepetitionLog`; nothing here touches a
simulator or a solver. Definitions (k runs over the control steps of the repetition):

* tracking error ``d_k = ||p_meas_k - p_ref_k||`` (TCP position, every control sample including
  the first); ``rmse_mm = sqrt(mean d_k^2)``, ``max_error_mm = max d_k``,
  ``mean_error_mm = mean d_k``, all in mm;
* ``rms_du``: RMS over all steps and all six joints of ``u_k - u_{k-1}`` (rad/s), with
  ``u_{-1}`` the command held before the repetition (zero: the robot starts at rest);
* ``sat_ratio``: fraction of control steps in which any joint was at its velocity or torque
  limit (see the plant for the exact test);
* ``control_effort``: sum over steps and joints of ``|u_k|`` (rad/s), the paper's unit;
* ``solve_time_ms_mean`` / ``_median`` / ``_p99`` / ``_max``: NMPC wall time per
  control step, ms; ``solver_failures``: steps whose solve failed and used the fallback.

The error vector (the observation of the environment) is owned here as a whole: its component
names (:data:`ERROR_NAMES`, and :data:`WINDING_ERROR_NAMES` appended with ``winding_errors=True``
or ``TetraWinding-v1``'s :data:`PART_ERROR_NAMES` with ``part_errors=True``), its targets
(:class:`KpiTargets`, :class:`WindingTargets`), its values ``e = (KPI - target) / target``
(:func:`error_vector`, for ``[rmse, rms_du, sat_ratio, max_error]`` in that order, then
``[tilt_max, alignment_rms]`` or ``[tilt_max, core_clearance_min]``, the last by
:func:`clearance_error`, since a clearance is a lower bound), the largest value each component can take
(:func:`error_upper_bounds`, the bounds of the observation space) and the vector reported for an
aborted repetition (:func:`abort_error_vector`).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from winding_env.trajectory import RepetitionLog

#: Order of the components of the error vector e.
ERROR_NAMES: tuple[str, str, str, str] = ("e_rmse", "e_du", "e_sat", "e_max")

#: Names of the two optional winding components of e (``winding_errors=True``), after :data:`ERROR_NAMES`.
WINDING_ERROR_NAMES: tuple[str, str] = ("e_tilt", "e_align")

#: Names of ``TetraWinding-v1``'s two part components of e (``part_errors=True``), after :data:`ERROR_NAMES`.
PART_ERROR_NAMES: tuple[str, str] = ("e_tilt", "e_clear")

#: ``TetraWinding-v1``'s tilt target, degrees. The nozzle body ends 15 mm above the TCP
#: (:class:`winding_env.geometry.Nozzle`); a tilt of 5 degrees moves that end 15 mm * sin(5 deg) =
#: 1.3 mm sideways, toward the core on an inner edge: below the 2 mm max-error target, so the tilt
#: costs less clearance than the tracking error the spec already allows.
V1_TILT_TARGET_DEG = 5.0

#: Clearance target of the nozzle body and the links to the core, mm (``TetraWinding-v1``): the
#: margin the nozzle-aware planner plans for (``PlannerConfig.d_min_nozzle``, 1 mm). A part is
#: wound in up to 4 layers of a tow a few tenths of a millimetre thick, so a body that comes within
#: 1 mm of the bare core touches the fibre already laid.
CLEARANCE_TARGET_MM = 1.0

#: No TCP of a UR10e (reach 1.3 m) can be further than this from a reference inside its workspace, mm.
MAX_DISTANCE_MM = 4000.0

#: KPIs measured in wall-clock time: they depend on the machine, not only on the repetition.
WALL_CLOCK_KPIS: frozenset[str] = frozenset(
    {"solve_time_ms_mean", "solve_time_ms_median", "solve_time_ms_p99", "solve_time_ms_max"}
)


def _target(default: float, keyword: str, lo: float, hi: float, unit: str) -> Any:
    """A target field: its default, the env keyword that sets it, and the range both accept."""
    return field(default=default, metadata={"keyword": keyword, "range": (lo, hi), "unit": unit})


def _check_targets(obj: Any) -> None:
    """Validate and convert (to float) every target field of ``obj``, a :class:`KpiTargets` or :class:`WindingTargets`.

    The message names the env keyword first (what ``gym.make`` users typed), then the field.
    """
    for f in fields(obj):
        value = getattr(obj, f.name)
        lo, hi = f.metadata["range"]
        if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value) \
                or not lo <= float(value) <= hi:
            unit = f" {f.metadata['unit']}" if f.metadata["unit"] else ""
            raise ValueError(f"{f.metadata['keyword']} ({type(obj).__name__}.{f.name}) must be a number in "
                             f"[{lo:g}, {hi:g}]{unit}, got {value!r}")
        object.__setattr__(obj, f.name, float(value))


def target_keywords(cls: type[KpiTargets] | type[WindingTargets]) -> dict[str, str]:
    """Field name -> the ``gym.make`` keyword that sets it, for :class:`KpiTargets` or :class:`WindingTargets`."""
    return {f.name: f.metadata["keyword"] for f in fields(cls)}


@dataclass(frozen=True)
class KpiTargets:
    """Target values of the KPIs (the paper's defaults).

    Each field is set by a keyword of the env (``rmse_target_mm`` ...: :func:`target_keywords`)
    and accepts the same range whichever way it is given.

    Attributes:
        rmse_mm: Tracking RMSE target, mm (paper: 1 mm), in [1e-3, 1e3].
        rms_du: RMS of the control increments target, rad/s (paper: 0.025 rad/s), in [1e-5, 10].
        sat_ratio: Saturation ratio target (ours: 0.01, i.e. at most 1 % of the steps at a limit;
            the paper gives no value and a target of zero would make e undefined), in [1e-4, 1].
        max_error_mm: Maximum tracking error target, mm (paper: 2 mm), in [1e-3, 1e3].

    Raises:
        ValueError: If a target is not a finite number in its range, naming its env keyword and field.
    """

    rmse_mm: float = _target(1.0, "rmse_target_mm", 1e-3, 1e3, "mm")
    rms_du: float = _target(0.025, "rms_du_target", 1e-5, 10.0, "rad/s")
    sat_ratio: float = _target(0.01, "sat_target", 1e-4, 1.0, "")
    max_error_mm: float = _target(2.0, "max_error_target_mm", 1e-3, 1e3, "mm")

    def __post_init__(self) -> None:
        _check_targets(self)

    def as_array(self) -> NDArray[np.float64]:
        """Targets in the order of the error vector."""
        return np.array([self.rmse_mm, self.rms_du, self.sat_ratio, self.max_error_mm])


@dataclass(frozen=True)
class WindingTargets:
    """Targets of the winding KPIs when they enter the error vector (``winding_errors=True``).

    Ours (the paper has no such KPIs). The alignment target sits above what the planned path itself
    gives (9 degrees RMS on the default task). The tilt target is a requirement, not a measurement:
    the position-only NMPC lets the nozzle drift within the arm's redundancy, 12 degrees at most on
    the short task but 50-78 on the default task whatever the tied weights (docs/conditions.md), so
    on the default task no tied weights meet it: with ``winding_errors=True`` that is what e says.

    ``TetraWinding-v1`` uses ``tilt_max_deg`` and ``core_clearance_mm`` (its error components
    ``[e_tilt, e_clear]``, :data:`PART_ERROR_NAMES`), with a tilt target of 5 degrees: see
    :data:`V1_TILT_TARGET_DEG` and :data:`CLEARANCE_TARGET_MM` for the reasoning.

    Attributes:
        tilt_max_deg: Largest nozzle tilt from the reference orientation, degrees, in [1e-3, 90]
            (env keyword ``tilt_target_deg``).
        alignment_rms_deg: RMS thread misalignment angle, degrees, in [1e-3, 90] (env keyword
            ``alignment_target_deg``).
        core_clearance_mm: Smallest clearance of every robot link and the nozzle body to the
            core, mm, in [0.01, 100] (env keyword ``clearance_target_mm``; v1 only).

    Raises:
        ValueError: If a target is not a finite number in its range, naming its env keyword and field.
    """

    tilt_max_deg: float = _target(15.0, "tilt_target_deg", 1e-3, 90.0, "deg")
    alignment_rms_deg: float = _target(12.0, "alignment_target_deg", 1e-3, 90.0, "deg")
    core_clearance_mm: float = _target(CLEARANCE_TARGET_MM, "clearance_target_mm", 1e-2, 100.0, "mm")

    def __post_init__(self) -> None:
        _check_targets(self)

    def as_array(self) -> NDArray[np.float64]:
        """Targets in the order of the extra error components ``[e_tilt, e_align]``."""
        return np.array([self.tilt_max_deg, self.alignment_rms_deg])


def tracking_errors_mm(log: RepetitionLog) -> NDArray[np.float64]:
    """Per-sample TCP position error, mm."""
    return 1e3 * np.linalg.norm(log.p_meas - log.p_ref, axis=1)


def control_increments(log: RepetitionLog) -> NDArray[np.float64]:
    """``u_k - u_{k-1}`` for every control step, (K, 6) rad/s."""
    return np.diff(np.vstack([log.u_initial[None, :], log.u]), axis=0)


def compute_kpis(log: RepetitionLog) -> dict[str, float]:
    """All KPIs of one repetition (see the module docstring for the definitions)."""
    err = tracking_errors_mm(log)
    du = control_increments(log)
    solve_ms = 1e3 * log.solve_time_s
    return {
        "rmse_mm": float(np.sqrt(np.mean(err**2))),
        "max_error_mm": float(np.max(err)),
        "mean_error_mm": float(np.mean(err)),
        "rms_du": float(np.sqrt(np.mean(du**2))) if du.size else 0.0,
        "sat_ratio": float(np.mean(log.saturated)) if log.saturated.size else 0.0,
        "control_effort": float(np.sum(np.abs(log.u))),
        "solve_time_ms_mean": float(np.mean(solve_ms)) if solve_ms.size else 0.0,
        "solve_time_ms_median": float(np.median(solve_ms)) if solve_ms.size else 0.0,
        "solve_time_ms_p99": float(np.percentile(solve_ms, 99)) if solve_ms.size else 0.0,
        "solve_time_ms_max": float(np.max(solve_ms)) if solve_ms.size else 0.0,
        "solver_failures": int(np.sum(log.solver_failed)),
        "n_steps": int(log.u.shape[0]),
    }


#: The winding KPIs of :func:`winding_kpis` (reported in ``info["kpi"]``; not in e unless asked).
WINDING_KPIS: tuple[str, ...] = ("tilt_rms_deg", "tilt_max_deg", "alignment_rms_deg", "alignment_max_deg")


def _angle_deg(sin: NDArray[np.float64], cos: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.degrees(np.arctan2(sin, cos))


#: Shortest free thread span over which the alignment angle is measured, m: nearer its anchor the
#: span is dominated by the 15 mm thread-contact offset around the vertex, and its angle to the
#: groove says nothing about the winding (it is 70-90 degrees on the planned path itself).
MIN_ALIGNMENT_SPAN = 0.03


def winding_kpis(
    log: RepetitionLog,
    tool_axis_ref: NDArray[np.float64],
    anchor: NDArray[np.float64],
    tangent: NDArray[np.float64],
    alignment_weight: NDArray[np.float64],
    min_span: float = MIN_ALIGNMENT_SPAN,
) -> dict[str, float]:
    """What a winding engineer asks beyond tracking: nozzle tilt and thread alignment, degrees.

    * tilt: the angle between the measured nozzle axis (``log.tool_axis``) and the reference's
      (``tool_axis_ref``, the axis of the reference joint positions), at every sample:
      ``tilt_rms_deg`` and ``tilt_max_deg`` (the tracking NMPC controls the TCP position only, so
      the orientation is free to drift within the arm's redundancy);
    * alignment: the angle between the free thread span (TCP minus the anchor vertex the thread is
      wrapped around) and the groove line of the current edge (``tangent``), the quantity the
      planner's ``Psi_thread`` penalises: ``alignment_rms_deg`` and ``alignment_max_deg`` over the
      samples away from the vertices (``alignment_weight > 0``) whose span is at least
      ``min_span`` long.

    The reference arrays have one row per reference sample; a log cut short (an aborted
    repetition) uses their first rows.

    Raises:
        ValueError: If the log has no ``tool_axis`` or the arrays are too short.
    """
    if log.tool_axis is None:
        raise ValueError("the log has no measured tool axis")
    n = log.p_meas.shape[0]
    for name, arr in (("tool_axis_ref", tool_axis_ref), ("anchor", anchor), ("tangent", tangent),
                      ("alignment_weight", alignment_weight)):
        if np.shape(arr)[0] < n:
            raise ValueError(f"{name} has {np.shape(arr)[0]} rows, the log {n} samples")
    a, b = log.tool_axis, np.asarray(tool_axis_ref)[:n]
    tilt = _angle_deg(np.linalg.norm(np.cross(a, b), axis=1), np.sum(a * b, axis=1))
    d = log.p_meas - np.asarray(anchor)[:n]
    t = np.asarray(tangent)[:n]
    align = _angle_deg(np.linalg.norm(np.cross(d, t), axis=1), np.abs(np.sum(d * t, axis=1)))
    used = (np.asarray(alignment_weight)[:n] > 0.0) & (np.linalg.norm(d, axis=1) >= min_span)
    return {
        "tilt_rms_deg": float(np.sqrt(np.mean(tilt**2))),
        "tilt_max_deg": float(np.max(tilt)),
        "alignment_rms_deg": float(np.sqrt(np.mean(align[used] ** 2))) if np.any(used) else 0.0,
        "alignment_max_deg": float(np.max(align[used])) if np.any(used) else 0.0,
    }


def joint_deviation(log: RepetitionLog) -> NDArray[np.float64]:
    """Largest ``|q - q*|`` of each joint over the repetition, rad: how far the executed joints leave the planned ones.

    The position-only NMPC (v0) leaves the arm's redundancy free, so the wrist may wander far from
    the planned joints while the TCP tracks; the pose-aware NMPC (v1) holds it near them.
    """
    n = log.q.shape[0]
    return np.max(np.abs(log.q - log.q_ref[:n]), axis=0)


#: The clearance KPIs of :func:`clearance_kpis` (reported in ``info["kpi"]``; not in e of ``TetraWinding-v0``).
CLEARANCE_KPIS: tuple[str, str] = ("core_clearance_min_mm", "self_clearance_min_mm")


def clearance_kpis(core_clearance: float, self_clearance: float) -> dict[str, float]:
    """A repetition's smallest clearances as KPIs, mm; negative is a penetration depth.

    Args:
        core_clearance: Smallest signed distance over the repetition from any robot link or the
            nozzle body to the core, m (the thread-contact tip, next to the core by design, is
            left out); from the physics engine (:mod:`winding_env.clearance`).
        self_clearance: Smallest signed distance between two checked links of the robot and
            the nozzle, m.

    Returns:
        ``core_clearance_min_mm`` and ``self_clearance_min_mm``.
    """
    return {CLEARANCE_KPIS[0]: 1e3 * float(core_clearance), CLEARANCE_KPIS[1]: 1e3 * float(self_clearance)}


def error_names(winding_errors: bool = False, part_errors: bool = False) -> tuple[str, ...]:
    """Names of the components of e, in order: :data:`ERROR_NAMES`, then :data:`WINDING_ERROR_NAMES`
    (``winding_errors``) or :data:`PART_ERROR_NAMES` (``part_errors``, ``TetraWinding-v1``).

    Raises:
        ValueError: If both are asked (the two extensions exclude each other).
    """
    if winding_errors and part_errors:
        raise ValueError("winding_errors and part_errors exclude each other")
    return ERROR_NAMES + (WINDING_ERROR_NAMES if winding_errors else ()) + (PART_ERROR_NAMES if part_errors else ())


def clearance_error(clearance_mm: float, target_mm: float) -> float:
    """``e_clear = (target - min(clearance, 2 target)) / target``: 0 at the target, positive below it.

    A clearance is a lower bound ("at least"), so the sign is the other way round from the other
    components; clearances past twice the target count as twice the target (``e_clear = -1``, the
    floor every component of e shares): more room than that makes no better part. A penetration
    (negative clearance) gives ``e_clear > 1``.
    """
    return (target_mm - min(float(clearance_mm), 2.0 * target_mm)) / target_mm


def error_vector(
    kpi: dict[str, float], targets: KpiTargets, winding_targets: WindingTargets | None = None,
    part_errors: bool = False,
) -> NDArray[np.float64]:
    """Normalised error vector ``e = (KPI - target) / target`` of eq:ek:definition.

    Args:
        kpi: The KPIs of the repetition (:func:`compute_kpis`, and :func:`winding_kpis` and
            :func:`clearance_kpis` when ``winding_targets`` is given).
        targets: The targets of the four tracking components.
        winding_targets: If given, ``[e_tilt, e_align]`` (``tilt_max_deg``,
            ``alignment_rms_deg``) are appended, or with ``part_errors`` ``[e_tilt, e_clear]``
            (``tilt_max_deg``, ``core_clearance_min_mm``: :func:`clearance_error`).
        part_errors: Append ``TetraWinding-v1``'s part components instead (needs ``winding_targets``).

    Returns:
        ``[e_rmse, e_du, e_sat, e_max]`` (then the two extra components); positive means worse than the target.
    """
    values = np.array([kpi["rmse_mm"], kpi["rms_du"], kpi["sat_ratio"], kpi["max_error_mm"]])
    tgt = targets.as_array()
    e = (values - tgt) / tgt
    if part_errors and winding_targets is None:
        raise ValueError("part_errors needs winding_targets (the tilt and clearance targets)")
    if winding_targets is not None:
        wt = winding_targets
        e_tilt = (kpi["tilt_max_deg"] - wt.tilt_max_deg) / wt.tilt_max_deg
        if part_errors:
            second = clearance_error(kpi["core_clearance_min_mm"], wt.core_clearance_mm)
        else:
            second = (kpi["alignment_rms_deg"] - wt.alignment_rms_deg) / wt.alignment_rms_deg
        e = np.concatenate([e, [e_tilt, second]])
    return e


def error_upper_bounds(
    targets: KpiTargets, qd_max: float, winding_targets: WindingTargets | None = None, part_errors: bool = False,
) -> NDArray[np.float64]:
    """Largest value each component of e can take (so that the observation space is bounded).

    Errors are below :data:`MAX_DISTANCE_MM`; an increment ``u_k - u_{k-1}`` of a joint is at
    most twice its velocity limit; a ratio is at most 1; an angle at most 180 degrees; no
    penetration is deeper than :data:`MAX_DISTANCE_MM`.

    Args:
        targets: The targets of the four tracking components.
        qd_max: The largest joint velocity limit of the arm, rad/s.
        winding_targets: If given, the bounds of ``[e_tilt, e_align]`` are appended, or with
            ``part_errors`` those of ``[e_tilt, e_clear]``.
        part_errors: As in :func:`error_vector`.
    """
    kpi_max = [MAX_DISTANCE_MM, 2.0 * qd_max, 1.0, MAX_DISTANCE_MM]
    tgt = targets.as_array()
    high = (np.array(kpi_max) - tgt) / tgt
    if part_errors and winding_targets is None:
        raise ValueError("part_errors needs winding_targets (the tilt and clearance targets)")
    if winding_targets is not None:
        wt = winding_targets
        e_tilt = (180.0 - wt.tilt_max_deg) / wt.tilt_max_deg
        if part_errors:
            second = clearance_error(-MAX_DISTANCE_MM, wt.core_clearance_mm)
        else:
            second = (180.0 - wt.alignment_rms_deg) / wt.alignment_rms_deg
        high = np.concatenate([high, [e_tilt, second]])
    return high


def abort_error_vector(
    upper: NDArray[np.float64], abort_error_mm: float, targets: KpiTargets
) -> NDArray[np.float64]:
    """The error vector of an aborted repetition: the tracking errors at the abort bound, the rest at their maxima.

    Args:
        upper: :func:`error_upper_bounds` of the configuration.
        abort_error_mm: The TCP error bound past which the repetition was aborted, mm.
        targets: The targets of the four tracking components.
    """
    e = np.array(upper, dtype=float)
    e[ERROR_NAMES.index("e_rmse")] = (abort_error_mm - targets.rmse_mm) / targets.rmse_mm
    e[ERROR_NAMES.index("e_max")] = (abort_error_mm - targets.max_error_mm) / targets.max_error_mm
    return e


def targets_met(e: NDArray[np.float64], collision: bool = False) -> bool:
    """True when every KPI is at or better than its target (every component of e <= 0).

    Args:
        e: The error vector.
        collision: Whether the repetition collided (core or self, ``info["collision"]``). A
            collision never meets the spec; ``TetraWinding-v1`` passes it, v0 (the paper's four
            targets) does not.
    """
    return not collision and bool(np.all(np.asarray(e) <= 0.0))


def weighted_cost(e: NDArray[np.float64], weights: NDArray[np.float64]) -> float:
    """Scalar cost ``sum_i w_i e_i^2``: the negative of the environment's reward."""
    e = np.asarray(e, dtype=float)
    return float(np.sum(np.asarray(weights, dtype=float) * e**2))
