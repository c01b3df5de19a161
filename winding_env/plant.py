"""PyBullet plant: the UR10e executing joint-velocity commands through a torque-limited servo.

The NMPC predicts with a kinematic integrator ``q+ = q + Ts u``. The plant is a rigid-body
simulation of the shipped URDF (PyBullet, DIRECT mode, gravity on, 1 ms physics step, 8 substeps
per 8 ms control period) in which the commands are executed by an inner joint-velocity servo,
so the plant differs from the prediction model in three ways that make the NMPC weights matter:

* **Dynamics and servo lag.** Each joint runs a PI velocity loop at the physics rate,
  ``tau = g_hat(q) + Kp (u - qd) + Ki integral(u - qd)``. The gains are set from the joint-space
  inertia at the start configuration, ``Kp_i = omega_v M_ii(q0)`` and
  ``Ki_i = (omega_v^2 / 4) M_ii(q0)``, with ``omega_v`` = 250 rad/s by default: for a decoupled
  joint the loop has a double pole at ``-omega_v / 2``, an 8 ms time constant, one control
  period. This puts the stability limit of the closed loop inside the weight box (``python
  scripts/landscape.py`` prints the KPIs against the ratio Q/R). ``g_hat`` is the gravity of the nominal model (no
  payload). Off-diagonal inertia couples the joints.
* **Unmodelled loads.** A payload (the thread-guide nozzle and spool feed, 1.0 kg by default)
  hangs at the TCP as a vertical external force, and the thread tension pulls the TCP toward the
  core vertex the thread is wrapped around (the anchor of the current edge, given per control
  step); the servo's integral action has to carry both.
* **Joint friction.** Viscous friction ``-b qd`` is subtracted from the servo torque at every
  physics step; Coulomb friction ``|tau| <= F_c`` is PyBullet's velocity motor with target 0 and
  maximum force ``F_c`` (solved implicitly by the simulator, so it sticks without chattering).
* **Torque saturation.** The servo torque is clipped to the UR10e limits before it is applied,
  so aggressive commands cannot be followed.

Payload, tension, friction and servo bandwidth are the repetition's
:class:`~winding_env.conditions.Conditions`, given to :meth:`PybulletPlant.reset`; with the
nominal conditions (1 kg, no tension, no friction, 250 rad/s) the plant is the one of
``TetraWinding-v0``. The controller never sees them.

If the PyBullet client dies (it is a separate physics server), :meth:`PybulletPlant.reset` starts a
new one and reloads the robot (logged as a warning); a failure to do so raises one
:class:`PlantError`.

A control step is *saturated* when, in any of its substeps, a servo torque was clipped or a
measured joint speed reached its limit, or when the command itself sits at a joint-velocity limit
(within 0.1 %).
"""

from __future__ import annotations

import logging
import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass
from operator import ge

import casadi as ca
import numpy as np
import pinocchio
import pybullet as pb
from numpy.typing import NDArray

from winding_env import robot
from winding_env.conditions import NOMINAL, Conditions

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)

GRAVITY = 9.81


class PlantError(RuntimeError):
    """The physics server failed and could not be restarted."""


@dataclass(frozen=True)
class PlantConfig:
    """The simulator's fixed parameters (what varies between repetitions is :class:`Conditions`).

    Attributes:
        physics_dt: PyBullet time step, s.
        substeps: Physics steps per control period.
    """

    physics_dt: float = 1e-3
    substeps: int = 8

    def __post_init__(self) -> None:
        def real(v: object) -> bool:
            return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)

        if not (real(self.physics_dt) and 0.0 < self.physics_dt <= 0.01):
            raise ValueError(f"physics_dt must lie in (0, 0.01] s, got {self.physics_dt!r}")
        if not (real(self.substeps) and int(self.substeps) == self.substeps and 1 <= self.substeps <= 100):
            raise ValueError(f"substeps must be an integer in [1, 100], got {self.substeps!r}")

    @property
    def control_dt(self) -> float:
        """Control period, s."""
        return self.physics_dt * self.substeps


@dataclass(frozen=True)
class PlantStep:
    """What the plant reports after one control period."""

    q: FloatArray
    qd: FloatArray
    tau: FloatArray
    saturated: bool


def servo_law(
    u: Sequence[float], qd: Sequence[float], integral: Sequence[float], gravity: Sequence[float],
    kp: Sequence[float], ki: Sequence[float], tau_max: Sequence[float], dt: float,
) -> tuple[list[float], list[float], bool]:
    """One physics step of the PI servo law of the module docstring, joint by joint on Python floats.

    The reference of :class:`ServoKernel` (which computes the same bits) and its fallback for a NaN torque.

    Args:
        u: Joint-velocity command, rad/s.
        qd: Measured joint velocities, rad/s.
        integral: The servo's integral of the velocity error before the step, rad.
        gravity: The gravity feed-forward ``g_hat(q)``, N m.
        kp, ki: The servo gains.
        tau_max: The torque limits, N m (the torque is clipped to ``[-tau_max, tau_max]``).
        dt: The physics step, s.

    Returns:
        The clipped torques, the integral after the step (not integrated when a torque was clipped:
        anti-windup) and whether a torque was clipped (a NaN torque counts as clipped).
    """
    new_integral, tau, clipped = [], [], False
    for ui, vi, ii, gi, kpi, kii, hi in zip(u, qd, integral, gravity, kp, ki, tau_max, strict=True):
        ei = ui - vi
        ii += ei * dt
        raw = gi + kpi * ei + kii * ii
        lo = -hi
        # = np.minimum(np.maximum(raw, -tau_max), tau_max): a NaN passes through and counts as clipped.
        ti = hi if raw > hi else lo if raw < lo else raw
        if ti != raw:
            clipped = True
        new_integral.append(ii)
        tau.append(ti)
    if clipped:  # anti-windup: do not integrate while the output is clipped
        new_integral = [ii - (ui - vi) * dt for ii, ui, vi in zip(new_integral, u, qd, strict=True)]
    return tau, new_integral, clipped


class ServoKernel:
    """:func:`servo_law` for all joints at once, on arrays it owns (no Python arithmetic per joint).

    A CasADi SX function evaluated by CasADi's virtual machine through a buffer bound to the arrays once.
    Every operand is an input symbol (nothing for CasADi to simplify away), so each joint goes through
    the IEEE operations of :func:`servo_law` in the same order: the same bits. The clip is
    ``fmin(fmax(raw, -tau_max), tau_max)``, equal to the comparisons of :func:`servo_law` for every torque
    but NaN; ``flags[2]`` (the sum of the raw torques) is not finite when one might be NaN, and then the
    caller evaluates :func:`servo_law` instead. The anti-windup is left to the caller (``ii - e dt``,
    :meth:`unwind`): CasADi would simplify it to the old integral, which is not the same bits.

    Inputs (write them, then call :attr:`evaluate`): ``u``, ``qd``, ``integral``, ``gravity``, ``kp``,
    ``ki``, ``viscous``. Outputs: ``tau`` (clipped), ``applied`` (``tau - viscous qd``), ``ii`` (the
    integral after the step), ``e`` (``u - qd``) and ``flags``: [torques clipped, input speeds at or past
    ``qd_max``, the sum of the raw torques].

    Args:
        dt: The physics step, s.
        tau_max: Torque limits, N m.
        qd_max: Joint-speed limits, rad/s.
    """

    def __init__(self, dt: float, tau_max: Sequence[float], qd_max: Sequence[float]) -> None:
        n = len(tau_max)
        self.dt = float(dt)
        names = ("u", "qd", "integral", "gravity", "kp", "ki", "viscous")
        sym = {name: ca.SX.sym(name, n) for name in names}
        lo, hi, speed_max, step = ca.SX.sym("lo", n), ca.SX.sym("hi", n), ca.SX.sym("qd_max", n), ca.SX.sym("dt")
        e = sym["u"] - sym["qd"]
        ii = sym["integral"] + e * step
        raw = sym["gravity"] + sym["kp"] * e + sym["ki"] * ii
        tau = ca.fmin(ca.fmax(raw, lo), hi)
        applied = tau - sym["viscous"] * sym["qd"]
        flags = ca.vertcat(ca.sum1(raw > hi) + ca.sum1(raw < lo), ca.sum1(ca.fabs(sym["qd"]) >= speed_max),
                           ca.sum1(raw))
        self.function = ca.Function("servo_law", [*sym.values(), ca.vertcat(lo, hi, speed_max, step)],
                                    [tau, applied, ii, e, flags])
        self.u, self.qd, self.integral, self.gravity, self.kp, self.ki, self.viscous = (np.zeros(n) for _ in names)
        self.tau_max: list[float] = [float(t) for t in tau_max]
        limits = np.concatenate([-np.asarray(self.tau_max), self.tau_max, np.asarray(qd_max, dtype=float), [self.dt]])
        self.tau, self.applied, self.ii, self.e, self.flags = (np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n),
                                                               np.zeros(3))
        self._arrays = [self.u, self.qd, self.integral, self.gravity, self.kp, self.ki, self.viscous, limits]
        self._buffer, self.evaluate = self.function.buffer()
        for i, arr in enumerate(self._arrays):
            self._buffer.set_arg(i, memoryview(arr))  # type: ignore[call-arg,arg-type]  # stub wants a size
        for i, arr in enumerate((self.tau, self.applied, self.ii, self.e, self.flags)):
            self._buffer.set_res(i, memoryview(arr))  # type: ignore[call-arg,arg-type]  # stub wants a size

    def unwind(self) -> None:
        """Anti-windup after a clipped step: ``integral = ii - e dt`` (as :func:`servo_law`, elementwise)."""
        np.subtract(self.ii, np.multiply(self.e, self.dt), out=self.integral)


class PybulletPlant:
    """The UR10e in its own PyBullet DIRECT client.

    Args:
        config: Simulator parameters.
        tcp_offset: TCP position in the flange frame, m.
    """

    def __init__(self, config: PlantConfig, tcp_offset: FloatArray) -> None:
        self.config = config
        self.tcp_offset = np.asarray(tcp_offset, dtype=float).reshape(3)
        self.limits = robot.joint_limits()
        self._client: int | None = None
        self._connect()
        self._conditions = NOMINAL
        self._kp = np.zeros(6)
        self._ki = np.zeros(6)
        self._q = np.zeros(6)
        self._qd = np.zeros(6)
        self._tcp: FloatArray | None = None
        self._axis: FloatArray | None = None
        # Pinocchio workspace of the gravity feed-forward, and the limits as Python floats (see step).
        self._pin_model = robot.pinocchio_model()
        self._pin_data = self._pin_model.createData()
        self._qd_max: list[float] = self.limits.qd_max.tolist()
        self._qd_sat: list[float] = (0.999 * self.limits.qd_max).tolist()
        # The servo law on arrays (the integral of the velocity error is its state, kept in self._servo.integral).
        self._servo = ServoKernel(config.physics_dt, self.limits.tau_max.tolist(), self._qd_max)

    def _connect(self) -> None:
        """Start a physics server and load the robot (frames, damping off, default motors off)."""
        cid = pb.connect(pb.DIRECT)
        if cid < 0:
            raise PlantError("could not start a PyBullet DIRECT physics server")
        self._client = cid
        pb.setGravity(0.0, 0.0, -GRAVITY, physicsClientId=cid)
        pb.setTimeStep(self.config.physics_dt, physicsClientId=cid)
        self._body = pb.loadURDF(
            str(robot.URDF_PATH),
            useFixedBase=True,
            flags=pb.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=cid,
        )
        names = {}
        for j in range(pb.getNumJoints(self._body, physicsClientId=cid)):
            info = pb.getJointInfo(self._body, j, physicsClientId=cid)
            names[info[1].decode()] = j
            names["link:" + info[12].decode()] = j
        self._joints = [names[n] for n in robot.JOINT_NAMES]
        self._flange_link = names["link:tool0"]
        for link in range(-1, pb.getNumJoints(self._body, physicsClientId=cid)):
            pb.changeDynamics(self._body, link, linearDamping=0.0, angularDamping=0.0, physicsClientId=cid)
        self._set_coulomb((0.0,) * 6)

    def _set_coulomb(self, coulomb: Sequence[float]) -> None:
        # The velocity motors, target speed 0: with force 0 they are off (the servo torques are the only
        # actuation); with force F_c they are Coulomb friction.
        pb.setJointMotorControlArray(
            self._body, self._joints, pb.VELOCITY_CONTROL, targetVelocities=[0.0] * 6, forces=list(coulomb),
            physicsClientId=self._client,
        )

    @property
    def client_id(self) -> int | None:
        """PyBullet client id, or None once closed."""
        return self._client

    @property
    def conditions(self) -> Conditions:
        """The conditions of the current repetition."""
        return self._conditions

    def _require_client(self) -> int:
        if self._client is None:
            raise RuntimeError("the plant is closed")
        return self._client

    def ensure_connected(self) -> bool:
        """Restart the physics server if it died; True when it had to (logged as a warning).

        Raises:
            RuntimeError: If the plant was closed.
            PlantError: If no new server could be started.
        """
        cid = self._require_client()
        if pb.isConnected(physicsClientId=cid):
            return False
        logger.warning("PyBullet client %d is disconnected: starting a new physics server", cid)
        try:
            self._connect()
        except pb.error as exc:
            raise PlantError(f"the PyBullet physics server died and could not be restarted: {exc}") from exc
        self._conditions = NOMINAL  # what the new server holds (no Coulomb motors): reset re-applies the rest
        return True

    def reset(self, q0: FloatArray, conditions: Conditions = NOMINAL) -> None:
        """Put the robot at rest at ``q0`` under ``conditions``; reset the servo (gains from M(q0)).

        Restarts the physics server first if it died (see :meth:`ensure_connected`).
        """
        self.ensure_connected()
        cid = self._require_client()
        q0 = np.asarray(q0, dtype=float).reshape(6)
        for j, qj in zip(self._joints, q0, strict=True):
            pb.resetJointState(self._body, j, float(qj), 0.0, physicsClientId=cid)
        if conditions.coulomb_friction != self._conditions.coulomb_friction:
            self._set_coulomb(conditions.coulomb_friction)
        self._conditions = conditions
        m_diag = np.diag(robot.mass_matrix(q0))
        w = np.array(conditions.servo_bandwidth)
        self._kp = w * m_diag
        self._ki = 0.25 * w**2 * m_diag
        servo = self._servo
        servo.kp[:], servo.ki[:], servo.viscous[:] = self._kp, self._ki, conditions.viscous_friction
        servo.integral.fill(0.0)
        self._read_state()

    def _read_state(self) -> None:
        states = pb.getJointStates(self._body, self._joints, physicsClientId=self._client)
        self._q = np.array([s[0] for s in states])
        self._qd = np.array([s[1] for s in states])
        self._tcp = None

    @property
    def q(self) -> FloatArray:
        """Joint positions, rad (a copy)."""
        return self._q.copy()

    @property
    def qd(self) -> FloatArray:
        """Joint velocities, rad/s (a copy)."""
        return self._qd.copy()

    def _link_state(self) -> None:
        state = pb.getLinkState(self._body, self._flange_link, computeForwardKinematics=True,
                                physicsClientId=self._require_client())
        pos = np.array(state[4])
        rot = np.array(pb.getMatrixFromQuaternion(state[5])).reshape(3, 3)
        self._tcp = pos + rot @ self.tcp_offset
        self._axis = rot[:, 2].copy()

    def tcp_position(self) -> FloatArray:
        """TCP position in the base frame from the simulator's own link state, m (a copy).

        Computed once per simulator state (the rollout's log and the next step's load point
        share it).
        """
        if self._tcp is None:
            self._link_state()
        assert self._tcp is not None
        return self._tcp.copy()

    def tool_axis(self) -> FloatArray:
        """Unit nozzle axis (the flange z axis) in the base frame at the current state (a copy)."""
        if self._tcp is None:
            self._link_state()
        assert self._axis is not None
        return self._axis.copy()

    def step(self, u_cmd: FloatArray, anchor: FloatArray | None = None) -> PlantStep:
        """Apply the joint-velocity command ``u_cmd`` for one control period.

        Each physics step evaluates the servo law of the module docstring with :class:`ServoKernel`
        (the same bits as :func:`servo_law`, the joint-by-joint reference); gravity comes from
        pinocchio's ``computeGeneralizedGravity`` on a workspace owned by the plant (the same
        algorithm as :func:`winding_env.robot.gravity_torques`).

        Args:
            u_cmd: Joint-velocity command, rad/s.
            anchor: The point the thread runs to (the vertex it is wrapped around), m; the
                thread tension of the conditions pulls the TCP toward it. None: no tension.
        """
        cid = self._require_client()
        servo = self._servo
        servo.u[:] = np.asarray(u_cmd, dtype=float).reshape(6)
        saturated = any(map(ge, map(abs, servo.u.tolist()), self._qd_sat))
        cond = self._conditions
        payload = cond.payload_mass
        tension = cond.thread_tension if anchor is not None else 0.0
        # The load's lever arm moves < 2 mm per control period: evaluate its point and direction once per step.
        load_point = self.tcp_position().tolist() if payload > 0.0 or tension > 0.0 else None
        force: tuple[float, float, float] = (0.0, 0.0, -payload * GRAVITY)
        if tension > 0.0 and load_point is not None:
            span = np.asarray(anchor, dtype=float) - np.array(load_point)
            length = float(np.linalg.norm(span))
            if length > 1e-9:
                fx, fy, fz = (tension / length * span).tolist()
                force = (fx, fy, fz - payload * GRAVITY)
        viscous = list(cond.viscous_friction) if any(cond.viscous_friction) else None
        body, joints, flange = self._body, self._joints, self._flange_link
        gravity_of, model, data, q_now = pinocchio.computeGeneralizedGravity, self._pin_model, self._pin_data, self._q
        set_torques, apply_force, step_sim, joint_states = (
            pb.setJointMotorControlArray, pb.applyExternalForce, pb.stepSimulation, pb.getJointStates
        )
        torque_control, world_frame = pb.TORQUE_CONTROL, pb.WORLD_FRAME
        evaluate, flags, qd_in, gravity_in, integral, ii = (
            servo.evaluate, servo.flags, servo.qd, servo.gravity, servo.integral, servo.ii)
        torque_out = servo.tau if viscous is None else servo.applied
        qd_in[:] = self._qd
        qd: Sequence[float] = ()
        for substep in range(self.config.substeps):
            gravity_in[:] = gravity_of(model, data, q_now)
            evaluate()
            clipped, too_fast, raw_sum = flags.tolist()
            if math.isfinite(raw_sum):
                if clipped:
                    servo.unwind()
                else:
                    integral[:] = ii
                applied = torque_out.tolist()
            else:  # a NaN torque may be among them: the reference law, which passes it on
                applied, clipped = self._servo_law_once(viscous)
            # The flag checks the speeds measured after the previous physics step (the last one: below).
            if clipped or (too_fast and substep):
                saturated = True
            set_torques(body, joints, torque_control, forces=applied, physicsClientId=cid)
            if load_point is not None:
                apply_force(body, flange, force, load_point, world_frame, cid)
            step_sim(cid)
            q, qd, _, _ = zip(*joint_states(body, joints, cid), strict=False)
            q_now = np.array(q)
            qd_in[:] = qd
        if not saturated and any(map(ge, map(abs, qd), self._qd_max)):
            saturated = True
        self._q, self._qd, self._tcp = q_now, qd_in.copy(), None
        return PlantStep(q=self._q.copy(), qd=self._qd.copy(), tau=servo.tau.copy(), saturated=saturated)

    def _servo_law_once(self, viscous: list[float] | None) -> tuple[list[float], bool]:
        """One physics step of :func:`servo_law` on the kernel's inputs, its state and torque updated.

        Returns:
            The torques to apply (less the viscous friction) and whether one was clipped.
        """
        s = self._servo
        tau, integral, clipped = servo_law(s.u.tolist(), s.qd.tolist(), s.integral.tolist(), s.gravity.tolist(),
                                           s.kp.tolist(), s.ki.tolist(), s.tau_max, s.dt)
        s.integral[:], s.tau[:] = integral, tau
        # The joint receives the drive's torque less its viscous friction (Coulomb: the velocity motors).
        if viscous is None:
            return tau, clipped
        return [ti - bi * vi for ti, bi, vi in zip(tau, viscous, s.qd.tolist(), strict=True)], clipped

    def state_is_finite(self) -> bool:
        """Whether the measured joint state is finite (a diverged simulation is not)."""
        return math.isfinite(np.add.reduce(self._q) + np.add.reduce(self._qd))  # the sums of ndarray.sum

    def close(self) -> None:
        """Disconnect the PyBullet client (idempotent; a client that already died is fine)."""
        if self._client is not None:
            if pb.isConnected(physicsClientId=self._client):
                pb.disconnect(physicsClientId=self._client)
            self._client = None
