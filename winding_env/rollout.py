"""One closed-loop repetition: the tracking NMPC driving the plant along the reference.

:func:`run_repetition` is written once, as a Python loop. Where the plant's compiled steps can run the
repetition's control steps themselves (:meth:`~winding_env.plant.PybulletPlant.compiled_loop`: PyBullet's C API
attached, no timing hook), ``servo_step.c``'s ``repetition`` runs them instead, without the Python between them:
the measurement noise (the generator's own draws), the controller's ``solve`` (its Python method), the loads, the
physics steps, the TCP, the logs and the loop's checks. It makes the same calls in the same order with the same
double operations (the TCP's matmul and the thread's norm are numpy's own), so its logs are the Python loop's to
the bit (``tests/test_servo_step.py``).
A check it cannot decide exactly (a state whose sums could overflow, a TCP error near or past the bound) it
leaves to the Python loop, which goes on from that step.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from winding_env.conditions import NOMINAL, Conditions
from winding_env.nmpc import TrackingNMPC
from winding_env.plant import PybulletPlant
from winding_env.reference import Reference
from winding_env.trajectory import RepetitionLog

FloatArray = NDArray[np.float64]

#: Default bound on the TCP error beyond which a repetition is aborted, m. The identity weights
#: (the paper's starting point) lag the default task by up to 100 mm and every product by less than
#: 250 mm; past 500 mm the arm has left the core's neighbourhood: nothing the
#: rest of such a repetition could tell a tuner.
ABORT_ERROR = 0.5


@dataclass(frozen=True)
class Abort:
    """Why and where a repetition stopped early.

    Attributes:
        reason: ``"tcp_error"`` (the TCP left the bound) or ``"non_finite_state"``.
        step: Control step after which it stopped (0-based).
        value: The TCP error at that step, m (nan for a non-finite state).
    """

    reason: str
    step: int
    value: float


@dataclass(frozen=True)
class StepTiming:
    """Wall times of one control step of :func:`run_repetition`, s (``time.perf_counter``).

    Attributes:
        step: The control step (0-based).
        nmpc_s: The whole ``TrackingNMPC.solve`` call: its parameters (the mass matrix ``M`` and the
            bias ``h`` from pinocchio, the shifted warm start) and the backend's solve.
        solve_s: The backend's solve within it (``SolveResult.solve_time_s``).
        plant_s: The plant: ``PybulletPlant.step`` and the measurements after it (TCP position, tool
            axis, the finiteness check).
        total_s: The whole step, from the end of the previous one (the loop's own work included).
    """

    step: int
    nmpc_s: float
    solve_s: float
    plant_s: float
    total_s: float

    @property
    def parameters_s(self) -> float:
        """The NMPC's time outside the backend's solve (M, h, warm start), s."""
        return self.nmpc_s - self.solve_s

    @property
    def loop_s(self) -> float:
        """The loop's own work (noise, logging, the abort check), s."""
        return self.total_s - self.nmpc_s - self.plant_s


#: A timing hook of :func:`run_repetition`: called with the :class:`StepTiming` of every control step.
StepHook = Callable[[StepTiming], Any]


@dataclass
class TimingProfile:
    """A :data:`StepHook` that sums the step timings of the repetitions it sees.

    Attributes:
        steps: Control steps seen.
        nmpc_s, solve_s, plant_s, total_s: Sums of the :class:`StepTiming` fields, s.
    """

    steps: int = 0
    nmpc_s: float = 0.0
    solve_s: float = 0.0
    plant_s: float = 0.0
    total_s: float = 0.0

    def __call__(self, timing: StepTiming) -> None:
        """Add one step."""
        self.steps += 1
        self.nmpc_s += timing.nmpc_s
        self.solve_s += timing.solve_s
        self.plant_s += timing.plant_s
        self.total_s += timing.total_s

    def split(self) -> dict[str, float]:
        """Where the control loop's time went, s: ``plant``, ``nmpc_solve``, ``nmpc_parameters`` (M, h, warm
        start) and ``loop`` (the rest); they sum to ``total_s``."""
        return {"plant": self.plant_s, "nmpc_solve": self.solve_s, "nmpc_parameters": self.nmpc_s - self.solve_s,
                "loop": self.total_s - self.nmpc_s - self.plant_s}


class _StepTimer:
    """The clocks of a timed repetition: wraps the controller's and the plant's calls, reports each step."""

    def __init__(self, hook: StepHook) -> None:
        self._hook = hook
        self._acc = [0.0, 0.0]  # nmpc, plant
        self._lap = time.perf_counter()

    def timed(self, fn: Callable[..., Any], part: int) -> Callable[..., Any]:
        acc, clock = self._acc, time.perf_counter

        def call(*args: Any) -> Any:
            start = clock()
            out = fn(*args)
            acc[part] += clock() - start
            return out

        return call

    def lap(self, step: int, solve_s: float) -> None:
        now = time.perf_counter()
        nmpc, plant = self._acc
        self._acc[:] = [0.0, 0.0]
        total, self._lap = now - self._lap, now
        self._hook(StepTiming(step=step, nmpc_s=nmpc, solve_s=solve_s, plant_s=plant, total_s=total))


def horizon_reference(p: FloatArray, k: int, horizon: int) -> FloatArray:
    """Reference positions for the predicted samples ``k+1 .. k+N``, held at the last sample."""
    idx = np.minimum(np.arange(k + 1, k + 1 + horizon), p.shape[0] - 1)
    return p[idx]


def run_repetition(
    reference: Reference,
    controller: TrackingNMPC,
    plant: PybulletPlant,
    q_diag: FloatArray,
    r_diag: FloatArray,
    rng: np.random.Generator | None = None,
    joint_noise_std: float | None = None,
    conditions: Conditions = NOMINAL,
    anchors: FloatArray | None = None,
    abort_error: float = ABORT_ERROR,
    axis_weight: float = 0.0,
    posture_weight: float | FloatArray = 0.0,
    tool_axis_ref: FloatArray | None = None,
    on_step: StepHook | None = None,
) -> tuple[RepetitionLog, Abort | None]:
    """Execute the whole reference once with the weights ``(diag Q, diag R)``.

    The robot starts at rest on the first reference sample; the controller's warm start and the
    servo state are reset, so a repetition depends only on the weights and the conditions (and,
    with measurement noise, on ``rng``).

    The repetition stops early, and the log is cut after the last step run, when the TCP error
    exceeds ``abort_error`` or the simulated state becomes non-finite.

    Args:
        reference: The task reference (K samples, K - 1 control steps).
        controller: The tracking NMPC.
        plant: The simulated robot.
        q_diag: diag(Q), 3 values.
        r_diag: diag(R), 6 values.
        rng: Generator for the measurement noise (required when the noise is positive).
        joint_noise_std: Standard deviation of the joint-position noise seen by the NMPC, rad;
            None: that of ``conditions``.
        conditions: The plant conditions of the repetition.
        anchors: (K, 3) the point the thread runs to at each sample (the vertex it is wrapped
            around), for the thread tension; None: no tension is applied.
        abort_error: Bound on the TCP error, m.
        axis_weight: ``w_axis`` of a pose-aware controller (``ControllerConfig.pose_aware``).
        posture_weight: ``w_posture`` of a pose-aware controller (one value or one per joint).
        tool_axis_ref: (K, 3) unit nozzle axes of the reference joints ``reference.q`` (computed
            once per reference, e.g. ``TaskData.tool_axis``), given to a pose-aware controller over
            the horizon with ``reference.q``; required for one, ignored otherwise.
        on_step: A timing hook, called after every control step with its :class:`StepTiming` (e.g. a
            :class:`TimingProfile`). None (the default) times nothing; the results are bit-identical
            either way (the same calls in the same order).

    Returns:
        The repetition log, and the reason it stopped early (None when it ran to the end).
    """
    noise = conditions.joint_noise_std if joint_noise_std is None else joint_noise_std
    if noise > 0.0 and rng is None:
        raise ValueError("a random generator is needed when joint_noise_std > 0")
    if not (math.isfinite(abort_error) and abort_error > 0.0):
        raise ValueError(f"abort_error must be a positive length in m, got {abort_error}")
    if anchors is not None and np.shape(anchors) != (reference.n_samples, 3):
        raise ValueError(f"anchors must have shape ({reference.n_samples}, 3), got {np.shape(anchors)}")
    pose_aware = controller.config.pose_aware
    if pose_aware and (tool_axis_ref is None or np.shape(tool_axis_ref) != (reference.n_samples, 3)):
        raise ValueError(f"a pose-aware controller needs tool_axis_ref of shape ({reference.n_samples}, 3), "
                         f"got {None if tool_axis_ref is None else np.shape(tool_axis_ref)}")
    controller.set_weights(q_diag, r_diag, axis_weight=axis_weight, posture_weight=posture_weight)
    controller.reset()
    plant.reset(reference.q[0], conditions)
    n_steps = reference.n_samples - 1
    horizon = controller.config.horizon
    nq = reference.q.shape[1]

    p_meas = np.empty((n_steps + 1, 3))
    axis = np.empty((n_steps + 1, 3))
    q_log = np.empty((n_steps + 1, nq))
    qd_log = np.empty((n_steps + 1, nq))
    u_log = np.empty((n_steps, nq))
    tau_log = np.empty((n_steps, nq))
    saturated = np.zeros(n_steps, dtype=bool)
    solve_time = np.empty(n_steps)
    failed = np.zeros(n_steps, dtype=bool)

    # The reference padded with its last sample: rows k+1 .. k+N are horizon_reference(p, k, N).
    p_padded = np.concatenate([reference.p, np.repeat(reference.p[-1:], horizon, axis=0)])
    if pose_aware:  # the planned joints and their nozzle axes, padded the same way
        q_star = np.concatenate([reference.q, np.repeat(reference.q[-1:], horizon, axis=0)])
        z_ref = np.asarray(tool_axis_ref, dtype=float)
        z_star = np.concatenate([z_ref, np.repeat(z_ref[-1:], horizon, axis=0)])
    p_ref = reference.p
    noisy = noise > 0.0 and rng is not None
    tension = conditions.thread_tension > 0.0 and anchors is not None
    u_initial = np.zeros(nq)
    u_prev = u_initial
    q, qd = plant.q, plant.qd
    p_meas[0], axis[0], q_log[0], qd_log[0] = plant.tcp_position(), plant.tool_axis(), q, qd
    abort: Abort | None = None
    done = n_steps
    solve, plant_step, tcp_position, tool_axis, state_is_finite = (
        controller.solve, plant.step, plant.tcp_position, plant.tool_axis, plant.state_is_finite)
    timer = None if on_step is None else _StepTimer(on_step)
    if timer is not None:
        solve = timer.timed(solve, 0)
        plant_step, tcp_position, tool_axis, state_is_finite = (
            timer.timed(f, 1) for f in (plant_step, tcp_position, tool_axis, state_is_finite))

    def stop(k: int, finite: bool) -> Abort | None:
        """Why the repetition stops after step k, or None: a non-finite state, or a TCP error past the bound."""
        if not finite:
            return Abort("non_finite_state", k, math.nan)
        miss = p_meas[k + 1] - p_ref[k + 1]
        error = math.sqrt(miss.dot(miss))  # = np.linalg.norm (sqrt of the same dot), without its wrapper
        if not error <= abort_error:  # also catches a NaN position
            return Abort("tcp_error", k, error)
        return None

    start = 0
    # The compiled loop (servo_step.c's repetition): the same steps without the Python between them, where the
    # plant has PyBullet's C API and nothing is timed.
    compiled = None if timer is not None else plant.compiled_loop(anchors if tension else None)
    if compiled is not None:
        repetition, plant_args, servo_args = compiled
        start, checked, u_prev = repetition(
            plant_args, servo_args,
            (solve, u_prev, p_padded, q_star if pose_aware else None, z_star if pose_aware else None, horizon,
             noise, rng.normal if noisy else None, np.empty(nq) if noisy else None),  # type: ignore[union-attr]
            (p_meas, axis, q_log, qd_log, u_log, tau_log, saturated, solve_time, failed),
            0, n_steps, np.ascontiguousarray(p_ref, dtype=float), abort_error)
        plant.adopt_loop_state(servo_args)
        q, qd = plant.q, plant.qd
        if not checked:  # the last step's checks, which the compiled loop leaves where it cannot decide them exactly
            abort = stop(start - 1, state_is_finite())
            if abort is not None:
                done = start
                start = n_steps
    for k in range(start, n_steps):
        q_seen = q + rng.normal(0.0, noise, nq) if noisy else q  # type: ignore[union-attr]
        if pose_aware:
            window = slice(k + 1, k + 1 + horizon)
            result = solve(q_seen, qd, u_prev, p_padded[window], q_star[window], z_star[window])
        else:
            result = solve(q_seen, qd, u_prev, p_padded[k + 1 : k + 1 + horizon])
        step = plant_step(result.u, anchors[k] if tension else None)  # type: ignore[index]
        q, qd = step.q, step.qd
        u_log[k], tau_log[k] = result.u, step.tau
        saturated[k], solve_time[k], failed[k] = step.saturated, result.solve_time_s, result.failed
        p_meas[k + 1], axis[k + 1], q_log[k + 1], qd_log[k + 1] = tcp_position(), tool_axis(), q, qd
        u_prev = result.u
        finite = state_is_finite()
        if timer is not None:
            timer.lap(k, result.solve_time_s)
        abort = stop(k, finite)
        if abort is not None:
            done = k + 1
            break

    log = RepetitionLog(
        t=np.array(reference.t[: done + 1]), p_ref=np.array(reference.p[: done + 1]), p_meas=p_meas[: done + 1],
        q_ref=np.array(reference.q[: done + 1]), q=q_log[: done + 1], qd=qd_log[: done + 1], u=u_log[:done],
        u_initial=u_initial, tau=tau_log[:done], saturated=saturated[:done], solve_time_s=solve_time[:done],
        solver_failed=failed[:done], tool_axis=axis[: done + 1],
    )
    return log, abort
