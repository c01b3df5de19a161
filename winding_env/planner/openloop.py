"""Open-loop NMPC path planner of eq:pp:nmpc, run in receding horizon along the interpolated path.

Pipeline (no plant: the planner integrates its own nominal model ``q+ = q + Ts u``):

1. The interpolated reference of :func:`winding_env.reference.build_reference` gives the dense TCP
   path ``p^pp`` (corner-refined sampling at ``Ts = task.dt``), its waypoints and their samples,
   and an IK joint path used only to warm-start the first solve.
2. The start configuration is the analytic IK solution of the first path point at the tool-down
   orientation closest to ``Q_HOME`` within the joint limits.
3. At every sample ``k`` the step NLP of :mod:`.nlp` is solved over the next ``N`` path samples
   (clamped at the end of the path), warm-started with the previous solution shifted by one; its
   first input is applied to the nominal model. A failed solve does not abort planning: the
   shifted previous plan is applied instead and the failure is counted.
4. ``p* = FK(q*)`` (pinocchio, exact) and every constraint is re-checked with the *exact*
   distances of :mod:`.collision`; a violation raises :class:`PlanningError` (or, with
   ``PlannerConfig.strict=False``, is logged and flagged in the report).

Constants (defaults of :class:`PlannerConfig`): ``N = 10``, ``Qbar = 2e4 I3``, ``Rbar = 5e-3 I6``,
``w_align = 1e3`` (the paper's fixed planner weights); vertex weight ``w_vertex = 1e5`` (5 Qbar)
with a raised-cosine taper over ``n_taper = 4`` samples either side of each waypoint; thread
saturation length ``align_eps = 0.05 m``; nozzle-orientation weight ``w_ori = 1e-2``; TCP-core
clearance ``d_min = 3 mm`` (the geometric path keeps >= 8.7 mm, the smooth bound loses <= 1.4 mm of
it); capsule clearance ``d_min_self = 20 mm``; velocities within 95 % of ``qd_max`` and positions
1e-3 rad inside the limits. No nozzle body constraint (``nozzle=None``): the paper's planner.

With ``nozzle=Nozzle()`` the planner also keeps the nozzle body (:class:`~winding_env.geometry.Nozzle`)
``d_min_nozzle = 1 mm`` clear of the core (smooth bound of :mod:`.collision`; its exact check,
:func:`.collision.nozzle_body_clearance`, is in the report as ``min_nozzle_body_clearance``).
On the default task the planner without it runs the 10 mm body 0.14 mm into the core (sample
2128), with it the body stays 3.99 mm clear (both the engine's distance,
``winding_env.clearance.ClearanceScene().check(ref.q, task.core.vertices).core``; the
nozzle axis, 11 mm clear, ends 80 % of the way to the TCP, the body 85 %).
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

from winding_env import geometry, robot
from winding_env.geometry import Nozzle
from winding_env.planner import collision, nlp, thread
from winding_env.planner.gauss_newton import GaussNewtonStep
from winding_env.reference import Q_HOME, TOOL_DOWN, Reference, TaskConfig, build_reference, tcp_to_flange
from winding_env.robot.ik import ik_closest

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)

_IPOPT_OK = frozenset({"Solve_Succeeded", "Solved_To_Acceptable_Level"})

#: The step solvers of :attr:`PlannerConfig.method` (the first is the default).
METHODS: tuple[str, ...] = ("ipopt", "gauss-newton")


class PlanningError(RuntimeError):
    """The planned reference violates a constraint (after the exact post-planning check)."""


@dataclass(frozen=True)
class PlannerConfig:
    """Weights, constraints and solver settings of the open-loop planner (see the module docstring).

    Attributes:
        horizon: Prediction horizon N (Ts is the task's sampling time ``task.dt``).
        q_bar: Diagonal of the position weight Qbar, 1/m^2.
        r_bar: Diagonal of the smoothness weight Rbar on ``u_k - u_{k-1}``, s^2/rad^2.
        w_align: Thread-alignment weight (Psi_thread is in m^2).
        w_vertex: Peak vertex-tracking weight, 1/m^2.
        n_taper: Half-width of the vertex taper, samples.
        align_eps: Saturation length ``eps`` of Psi_thread, m.
        w_ori: Weight of ``||z_flange - (0, 0, -1)||^2`` (keeps the nozzle pointing down).
        d_min: Minimum TCP clearance from the solid core, m.
        d_min_self: Minimum clearance between checked link capsules, m.
        nozzle: The tool whose body is kept ``d_min_nozzle`` clear of the core; None: the body is
            not constrained (the paper's planner, ``TetraWinding-v0``).
        d_min_nozzle: Minimum clearance of the nozzle body from the core, m (with a ``nozzle``).
        velocity_fraction: Planned ``|u|`` stays below this fraction of ``qd_max``.
        position_margin: Planned ``q`` stays this far inside the joint limits, rad.
        max_iter: IPOPT iteration cap per step.
        tol: IPOPT tolerance (scaled problem).
        strict: Raise :class:`PlanningError` when the final reference violates a constraint.
        method: How each step NLP is solved. ``"ipopt"``: IPOPT, cold-started
            (:func:`.nlp.build_step_problem`; the planner of every shipped reference and of the
            registered tasks); ``"gauss-newton"``: Gauss-Newton SQP iterations to convergence
            from the shifted plan, IPOPT where they fail (:mod:`.gauss_newton`; the same minimiser,
            several times faster: ``docs/results/planner.md``). Enters the cache key only when not
            ``"ipopt"``.
    """

    horizon: int = 10
    q_bar: tuple[float, float, float] = (2e4, 2e4, 2e4)
    r_bar: tuple[float, float, float, float, float, float] = (5e-3,) * 6
    w_align: float = 1e3
    w_vertex: float = 1e5
    n_taper: int = 4
    align_eps: float = 0.05
    w_ori: float = 1e-2
    d_min: float = 0.003
    d_min_self: float = 0.02
    nozzle: Nozzle | None = None
    d_min_nozzle: float = 0.001
    velocity_fraction: float = 0.95
    position_margin: float = 1e-3
    max_iter: int = 100
    tol: float = 1e-8
    strict: bool = True
    method: str = "ipopt"

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if int(self.horizon) != self.horizon or self.horizon < 1:
            raise ValueError(f"horizon must be a positive integer, got {self.horizon}")
        if len(self.q_bar) != 3 or len(self.r_bar) != 6:
            raise ValueError("q_bar needs 3 and r_bar 6 diagonal entries")
        if min(self.q_bar) <= 0.0 or min(self.r_bar) <= 0.0:
            raise ValueError("q_bar and r_bar must be positive")
        if self.nozzle is not None and not isinstance(self.nozzle, Nozzle):
            raise ValueError(f"nozzle must be None or a winding_env.geometry.Nozzle, got {self.nozzle!r}")
        for name in ("w_align", "w_vertex", "w_ori", "d_min", "d_min_self", "d_min_nozzle", "position_margin"):
            if not np.isfinite(getattr(self, name)) or getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be finite and non-negative, got {getattr(self, name)}")
        if int(self.n_taper) != self.n_taper or self.n_taper < 1:
            raise ValueError(f"n_taper must be a positive integer, got {self.n_taper}")
        if not self.align_eps > 0.0:
            raise ValueError(f"align_eps must be positive, got {self.align_eps}")
        if not 0.0 < self.velocity_fraction <= 1.0:
            raise ValueError(f"velocity_fraction must be in (0, 1], got {self.velocity_fraction}")


@dataclass(frozen=True)
class PlannerReport:
    """Quality numbers of a planned reference (lengths in m, angles in degrees, times in s).

    Attributes:
        n_samples: Number of samples K.
        max_deviation: Largest ``||p* - p^pp||`` from the geometric path.
        rms_deviation: RMS of ``||p* - p^pp||``.
        max_path_distance: Largest spatial distance of ``p*`` from the waypoint polyline (shape error,
            free of timing; ``max_deviation`` is the time-synchronous error).
        max_vertex_deviation: Largest ``||p* - waypoint||`` at the waypoint samples.
        min_clearance: Smallest exact TCP distance to the solid core.
        min_nozzle_clearance: Smallest exact distance of the nozzle axis (21 points from flange to
            TCP) to the solid core.
        min_self_distance: Smallest exact clearance over the checked capsule pairs.
        min_nozzle_body_clearance: Smallest clearance of the nozzle body from the core
            (:func:`.collision.nozzle_body_clearance`), None when the planner has no nozzle.
        max_velocity_ratio: Largest ``|u*| / qd_max``.
        max_tilt_deg: Largest angle of the nozzle axis from the vertical.
        alignment: Planner's alignment measure (see :func:`thread.alignment_measure`), lower is better.
        alignment_rms_deg: RMS thread misalignment angle.
        geometric_alignment: The same measure on the geometric path ``p^pp``.
        failed_solves: Steps whose IPOPT solve failed (shifted previous plan applied).
        n_solves: Steps solved.
        wall_time: Planning wall time (of the original build when loaded from the cache).
        feasible: Every constraint holds at every sample (exact check).
        violations: Human-readable list of violated constraints (empty when feasible).
        from_cache: The reference was loaded from the disk cache.
    """

    n_samples: int
    max_deviation: float
    rms_deviation: float
    max_path_distance: float
    max_vertex_deviation: float
    min_clearance: float
    min_nozzle_clearance: float
    min_self_distance: float
    max_velocity_ratio: float
    max_tilt_deg: float
    alignment: float
    alignment_rms_deg: float
    geometric_alignment: float
    failed_solves: int
    n_solves: int
    wall_time: float
    feasible: bool
    violations: tuple[str, ...] = ()
    from_cache: bool = False
    min_nozzle_body_clearance: float | None = None

    def to_dict(self) -> dict[str, object]:
        """JSON-ready dictionary."""
        out = asdict(self)
        out["violations"] = list(self.violations)
        return out


def task_pattern(task: TaskConfig) -> list[int]:
    """Vertex sequence of ``task`` (truncated to ``task.edges`` edges)."""
    pattern = geometry.winding_pattern(task.layers)
    return pattern if task.edges is None else pattern[: task.edges + 1]


def start_configuration(task: TaskConfig, p0: FloatArray) -> FloatArray:
    """IK solution at ``p0`` (tool down) closest to ``Q_HOME`` within the joint limits."""
    lim = robot.joint_limits()
    pose = tcp_to_flange(p0, np.array(task.tcp_offset), np.array(TOOL_DOWN))[0]
    q0 = ik_closest(pose, np.array(Q_HOME), q_min=lim.q_min, q_max=lim.q_max)
    if q0 is None:
        raise PlanningError(f"start point {np.round(p0, 4).tolist()} m has no IK solution within the joint limits")
    return q0


def tcp_positions(q: FloatArray, tcp_offset: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Exact (pinocchio) TCP positions, flange z axes and flange positions, each (K, 3), of joints (K, 6)."""
    p = np.empty((q.shape[0], 3))
    z = np.empty((q.shape[0], 3))
    f = np.empty((q.shape[0], 3))
    for k, qk in enumerate(q):
        pose = robot.flange_pose(qk)
        p[k] = pose[:3, 3] + pose[:3, :3] @ tcp_offset
        z[k] = pose[:3, 2]
        f[k] = pose[:3, 3]
    return p, z, f


def _run_receding_horizon(
    task: TaskConfig, config: PlannerConfig, ref: Reference, schedule: thread.Schedule
) -> tuple[FloatArray, FloatArray, int]:
    n, k_total = config.horizon, ref.n_samples
    lim = robot.joint_limits()
    spheres = None if config.nozzle is None else collision.nozzle_spheres(config.nozzle, task.tcp_offset)
    structure = (n, float(task.dt), tuple(task.tcp_offset), config.align_eps, config.max_iter, config.tol, spheres)
    gauss_newton = None
    if config.method == "gauss-newton":
        gauss_newton = GaussNewtonStep(n, float(task.dt), task.tcp_offset, config.align_eps, spheres,
                                       lambda: nlp.build_step_problem(*structure))
    else:
        prob = nlp.build_step_problem(*structure)
    lbg, ubg = nlp.constraint_bounds(n, lim.q_min + config.position_margin, lim.q_max - config.position_margin,
                                     config.d_min, config.d_min_self,
                                     None if config.nozzle is None else config.d_min_nozzle)
    u_bound = np.tile(config.velocity_fraction * lim.qd_max, n)
    normals, offsets = task.core.face_planes
    extra = {} if config.nozzle is None else dict(zip(("directions", "supports"),
                                                      geometry.tetrahedron_directions(task.core.vertices), strict=True))
    q = np.empty((k_total, robot.NQ))
    u = np.zeros((k_total, robot.NQ))
    q[0] = start_configuration(task, ref.p[0])
    u_prev = np.zeros(robot.NQ)
    guess = np.clip(ref.u[np.minimum(np.arange(n), k_total - 1)], -u_bound[:6], u_bound[:6]).reshape(-1)
    failures = 0
    for k in range(k_total - 1):
        idx = np.minimum(np.arange(k + 1, k + 1 + n), k_total - 1)
        par = nlp.pack_parameters(
            n, q0=q[k], u_prev=u_prev, p_ref=ref.p[idx], v_ref=schedule.vertex[idx], phi=schedule.taper[idx],
            anchor=schedule.anchor[idx], tangent=schedule.tangent[idx], q_bar=np.array(config.q_bar),
            r_bar=np.array(config.r_bar), w_align=config.w_align, w_vertex=config.w_vertex, w_ori=config.w_ori,
            normals=normals, offsets=offsets, with_nozzle=config.nozzle is not None, **extra,
        )
        if gauss_newton is None:
            sol = prob.solver(x0=guess, p=par, lbx=-u_bound, ubx=u_bound, lbg=lbg, ubg=ubg)
            status = prob.solver.stats()["return_status"]
            plan = np.asarray(sol["x"]).reshape(-1)
        else:
            plan, solved = gauss_newton.solve(guess, par, -u_bound, u_bound, lbg, ubg, config.nozzle is not None)
            status = "Solve_Succeeded" if solved else "Gauss-Newton and IPOPT failed"
        if status not in _IPOPT_OK or not np.all(np.isfinite(plan)):
            failures += 1
            logger.warning("planner step %d/%d failed (%s): applying the shifted previous plan", k, k_total, status)
            plan = guess
        plan = np.clip(plan, -u_bound, u_bound)
        u[k] = plan[:6]
        q[k + 1] = q[k] + task.dt * u[k]
        u_prev = u[k]
        tail = np.clip(ref.u[min(k + 1 + n, k_total - 1)], -u_bound[:6], u_bound[:6])
        guess = np.concatenate([plan[6:], tail])
        if k % 200 == 0:
            logger.debug("planner step %d/%d (%s)", k, k_total, status)
    if gauss_newton is not None:
        gn = gauss_newton
        logger.info("Gauss-Newton planner: %.2f iterations per step (of %d, %d unconstrained, %d with few active "
                    "constraints), %d steps solved by IPOPT", gn.iterations / max(k_total - 1, 1), gn.iterations,
                    gn.unconstrained, gn.few_active, gn.fallbacks)
    return q, u, failures


def verify_reference(
    task: TaskConfig, config: PlannerConfig, q: FloatArray, u: FloatArray, p: FloatArray, flange: FloatArray
) -> tuple[dict[str, float], list[str]]:
    """Exact constraint check of a planned reference.

    Returns:
        ``(numbers, violations)``: min clearances, ratios, and a list of violated constraints
        (``min_nozzle_body_clearance`` only with a nozzle).
    """
    lim = robot.joint_limits()
    offset = np.array(task.tcp_offset)
    verts = task.core.vertices
    # The exact distances of the points closest to the core only (min_point_tetrahedron_distance: the same minima).
    min_clearance, worst = collision.min_point_tetrahedron_distance(p, verts)
    frac = np.linspace(0.0, 1.0, 21)
    axis_points = np.array([flange[k] + frac[i] * (p[k] - flange[k]) for k in range(len(p)) for i in range(len(frac))])
    nozzle, _ = collision.min_point_tetrahedron_distance(axis_points, verts)
    min_self, worst_self = collision.min_capsule_distance(q, offset)  # = min over samples of capsule_distances
    vel_ratio = float(np.max(np.abs(u) / lim.qd_max))
    numbers = {
        "min_clearance": min_clearance,
        "min_nozzle_clearance": float(nozzle),
        "min_self_distance": min_self,
        "max_velocity_ratio": vel_ratio,
    }
    body = None if config.nozzle is None else collision.min_nozzle_body_clearance(flange, p, config.nozzle, verts)
    if body is not None:
        numbers["min_nozzle_body_clearance"] = body[0]
    violations = []
    if np.any(q < lim.q_min) or np.any(q > lim.q_max):
        violations.append("joint position limit")
    if vel_ratio > 1.0:
        violations.append(f"joint velocity limit ({vel_ratio:.3f} of qd_max)")
    if numbers["min_clearance"] < config.d_min:
        violations.append(f"core clearance {1e3 * numbers['min_clearance']:.2f} mm < d_min at sample {worst}")
    if numbers["min_nozzle_clearance"] <= 0.0:
        violations.append("nozzle intersects the core")
    if body is not None and body[0] < config.d_min_nozzle:
        violations.append(f"nozzle body clearance {1e3 * body[0]:.2f} mm < d_min_nozzle at sample {body[1]}")
    if numbers["min_self_distance"] < config.d_min_self:
        violations.append(f"self clearance {1e3 * numbers['min_self_distance']:.1f} mm < d_min_self at sample "
                          f"{worst_self}")
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(u))):
        violations.append("non-finite joint samples")
    return numbers, violations


def build_plan(task: TaskConfig, config: PlannerConfig) -> tuple[Reference, PlannerReport]:
    """Plan ``task`` from scratch (no cache). See :func:`winding_env.planner.plan_with_report`.

    Raises:
        PlanningError: If the result violates a constraint and ``config.strict``.
    """
    start = time.perf_counter()
    ref = build_reference(task)
    pattern = task_pattern(task)
    schedule = thread.build_schedule(ref.n_samples, ref.waypoints, ref.waypoint_samples, task.core.vertices,
                                     pattern, config.n_taper)
    q, u, failures = _run_receding_horizon(task, config, ref, schedule)
    offset = np.array(task.tcp_offset)
    p, z, flange = tcp_positions(q, offset)
    numbers, violations = verify_reference(task, config, q, u, p, flange)
    dev = np.linalg.norm(p - ref.p, axis=1)
    w = ref.waypoints
    path_dist = collision.max_polyline_distance(p, w)  # = max_k min_i segment_segment_distance(p_k, p_k, w_i, w_i+1)
    vert_dev = np.linalg.norm(p[ref.waypoint_samples] - ref.waypoints, axis=1)
    align, align_deg = thread.alignment_measure(p, schedule, config.align_eps)
    geo_align, _ = thread.alignment_measure(ref.p, schedule, config.align_eps)
    tilt = np.degrees(np.arccos(np.clip(-z[:, 2], -1.0, 1.0)))
    wall = time.perf_counter() - start
    report = PlannerReport(
        n_samples=ref.n_samples, max_deviation=float(dev.max()), rms_deviation=float(np.sqrt(np.mean(dev**2))),
        max_path_distance=float(path_dist),
        max_vertex_deviation=float(vert_dev.max()), alignment=align, alignment_rms_deg=align_deg,
        geometric_alignment=geo_align, max_tilt_deg=float(tilt.max()), failed_solves=failures,
        n_solves=ref.n_samples - 1, wall_time=wall, feasible=not violations, violations=tuple(violations),
        min_clearance=numbers["min_clearance"], min_nozzle_clearance=numbers["min_nozzle_clearance"],
        min_self_distance=numbers["min_self_distance"], max_velocity_ratio=numbers["max_velocity_ratio"],
        min_nozzle_body_clearance=numbers.get("min_nozzle_body_clearance"),
    )
    logger.info("planned %d samples in %.1f s: max dev %.3f mm, RMS %.3f mm, clearance %.2f mm, self %.0f mm, "
                "%d failed solves", report.n_samples, wall, 1e3 * report.max_deviation, 1e3 * report.rms_deviation,
                1e3 * report.min_clearance, 1e3 * report.min_self_distance, failures)
    if violations:
        msg = "planned reference violates: " + "; ".join(violations)
        if config.strict:
            raise PlanningError(msg)
        logger.error(msg)
    arrays = (ref.t.copy(), p, q, u, ref.waypoints.copy(), ref.waypoint_samples.copy())
    for arr in arrays:
        arr.setflags(write=False)
    reference = Reference(t=arrays[0], p=p, q=q, u=u, waypoints=arrays[4], waypoint_samples=arrays[5],
                          tcp_speed=ref.tcp_speed)
    return reference, report
