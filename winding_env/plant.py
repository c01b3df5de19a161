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

The physics steps of a control period run compiled where a C compiler and the Python headers exist
(:mod:`winding_env.servo`: the same calls and the same double operations, IEEE-identical results), else
in Python.

A control step is *saturated* when, in any of its substeps, a servo torque was clipped or a
measured joint speed reached its limit, or when the command itself sits at a joint-velocity limit
(within 0.1 %).
"""

from __future__ import annotations

import logging
import math
import numbers
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from operator import ge
from typing import Any

import numpy as np
import pinocchio
import pybullet as pb
from numpy.typing import NDArray

from winding_env import robot, servo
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


class PybulletPlant:
    """The UR10e in its own PyBullet DIRECT client.

    Args:
        config: Simulator parameters.
        tcp_offset: TCP position in the flange frame, m.
        compiled: Run the physics steps of a control period in compiled C (:mod:`winding_env.servo`:
            the same calls and the same arithmetic, IEEE-identical results); False, or where it cannot be
            built, in Python.
    """

    def __init__(self, config: PlantConfig, tcp_offset: FloatArray, compiled: bool = True) -> None:
        self.config = config
        self.tcp_offset = np.asarray(tcp_offset, dtype=float).reshape(3)
        self.limits = robot.joint_limits()
        self._client: int | None = None
        self._connect()
        self._conditions = NOMINAL
        self._kp = np.zeros(6)
        self._ki = np.zeros(6)
        self._integral = np.zeros(6)
        self._q = np.zeros(6)
        self._qd = np.zeros(6)
        self._tcp: FloatArray | None = None
        self._axis: FloatArray | None = None
        self._tame = False  # the compiled step's word that the state's sums are finite (see state_is_finite)
        # Pinocchio workspace of the gravity feed-forward, and the limits as Python floats (see step).
        self._pin_model = robot.pinocchio_model()
        self._pin_data = self._pin_model.createData()
        self._tau_max: list[float] = self.limits.tau_max.tolist()
        self._neg_tau_max: list[float] = (-np.array(self.limits.tau_max)).tolist()
        self._qd_max: list[float] = self.limits.qd_max.tolist()
        self._qd_sat: list[float] = (0.999 * self.limits.qd_max).tolist()
        self._substeps = servo.compiled_substeps() if compiled else None
        extension = None if self._substeps is None else self._substeps.__self__  # type: ignore[attr-defined]
        self._frame: Callable[..., None] | None = None if extension is None else extension.frame
        self._viscous: list[float] | None = None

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
        self._compiled_args: tuple[object, ...] | None = None  # built at the first compiled step of this server

    def _set_coulomb(self, coulomb: Sequence[float]) -> None:
        # The velocity motors, target speed 0: with force 0 they are off (the servo torques are the only
        # actuation); with force F_c they are Coulomb friction.
        pb.setJointMotorControlArray(
            self._body, self._joints, pb.VELOCITY_CONTROL, targetVelocities=[0.0] * 6, forces=list(coulomb),
            physicsClientId=self._client,
        )

    @property
    def compiled(self) -> bool:
        """Whether the physics steps run compiled (:mod:`winding_env.servo`)."""
        return self._substeps is not None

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
        self._integral = np.zeros(6)
        self._viscous = list(conditions.viscous_friction) if any(conditions.viscous_friction) else None
        self._read_state()

    def _read_state(self) -> None:
        states = pb.getJointStates(self._body, self._joints, physicsClientId=self._client)
        self._q = np.array([s[0] for s in states])
        self._qd = np.array([s[1] for s in states])
        self._tcp = None
        self._tame = False

    @property
    def q(self) -> FloatArray:
        """Joint positions, rad (a copy)."""
        return self._q.copy()

    @property
    def qd(self) -> FloatArray:
        """Joint velocities, rad/s (a copy)."""
        return self._qd.copy()

    def _compiled_plant(self) -> tuple[object, ...]:
        """What the compiled steps keep while this physics server lives (``servo_step.c``), built at first use."""
        if self._compiled_args is None:
            cid, body, joints = self._require_client(), self._body, self._joints
            self._compiled_args = (
                self.config.substeps, self.config.physics_dt, self._neg_tau_max, self._tau_max, self._qd_max,
                self._qd_sat, pinocchio.computeGeneralizedGravity, self._pin_model, self._pin_data,
                pb.setJointMotorControlArray, (body, joints, pb.TORQUE_CONTROL), {"physicsClientId": cid},
                pb.applyExternalForce, pb.stepSimulation, (cid,), pb.getJointStates, (body, joints, cid),
                None if self._substeps is None else servo.attach(self._substeps, cid, body, joints))
        return self._compiled_args

    def _api(self) -> object | None:
        """The handle of PyBullet's C API on this plant's client (``winding_env.servo.attach``), or None."""
        return None if self._substeps is None else self._compiled_plant()[-1]

    def _link_state(self) -> None:
        api = self._api()
        if api is not None and self._frame is not None:  # the same request and matrix through PyBullet's C API
            pos, rot = np.empty(3), np.empty((3, 3))
            self._frame(api, self._flange_link, pos, rot)
        else:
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

        The arithmetic is the servo law of the module docstring evaluated joint by joint on
        Python floats, in the same order as written there (IEEE-identical to the elementwise
        numpy form); gravity comes from pinocchio's ``computeGeneralizedGravity`` on a workspace
        owned by the plant (the same algorithm as :func:`winding_env.robot.gravity_torques`). The compiled
        loop (:mod:`winding_env.servo`) makes the same calls with the same operations.

        Args:
            u_cmd: Joint-velocity command, rad/s.
            anchor: The point the thread runs to (the vertex it is wrapped around), m; the
                thread tension of the conditions pulls the TCP toward it. None: no tension.
        """
        cid = self._require_client()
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
        viscous = self._viscous
        body, joints, flange = self._body, self._joints, self._flange_link
        if self._substeps is not None:
            out = np.empty((4, 6))  # q, qd, tau, integral after the control period
            force_args = None if load_point is None else (body, flange, force, load_point, pb.WORLD_FRAME, cid)
            saturated, self._tame = self._substeps(self._compiled_plant(), np.asarray(u_cmd, dtype=float).reshape(6),
                                                   self._kp, self._ki, viscous, force_args, self._q, self._qd,
                                                   self._integral, out)
            out.flags.writeable = False  # its rows are the plant's state and the step's report: no copies
            q_now, qd_now, tau_now, self._integral = out
            self._q, self._qd, self._tcp = q_now, qd_now, None
            return PlantStep(q=q_now, qd=qd_now, tau=tau_now, saturated=saturated)
        u = np.asarray(u_cmd, dtype=float).reshape(6).tolist()
        dt = self.config.physics_dt
        saturated = any(map(ge, map(abs, u), self._qd_sat))
        gravity_of, model, data, q_now = pinocchio.computeGeneralizedGravity, self._pin_model, self._pin_data, self._q
        set_torques, apply_force, step_sim, joint_states = (
            pb.setJointMotorControlArray, pb.applyExternalForce, pb.stepSimulation, pb.getJointStates
        )
        torque_control, world_frame = pb.TORQUE_CONTROL, pb.WORLD_FRAME
        kp, ki, integral = self._kp.tolist(), self._ki.tolist(), self._integral.tolist()
        neg_tau_max, tau_max, qd_max = self._neg_tau_max, self._tau_max, self._qd_max
        qd: Sequence[float] = self._qd.tolist()
        tau: list[float] = []
        for _ in range(self.config.substeps):
            gravity = gravity_of(model, data, q_now).tolist()
            new_integral, tau, clipped = [], [], False
            for ui, vi, ii, gi, kpi, kii, lo, hi in zip(
                u, qd, integral, gravity, kp, ki, neg_tau_max, tau_max, strict=False
            ):
                ei = ui - vi
                ii += ei * dt
                raw = gi + kpi * ei + kii * ii
                # = np.minimum(np.maximum(raw, -tau_max), tau_max): a NaN passes through and counts as clipped.
                ti = hi if raw > hi else lo if raw < lo else raw
                if ti != raw:
                    clipped = True
                new_integral.append(ii)
                tau.append(ti)
            integral = new_integral
            if clipped:
                saturated = True
                # Anti-windup: do not integrate while the output is clipped.
                integral = [ii - (ui - vi) * dt for ii, ui, vi in zip(integral, u, qd, strict=False)]
            # The joint receives the drive's torque less its viscous friction (Coulomb: the velocity motors).
            applied = tau if viscous is None else [ti - bi * vi for ti, bi, vi in zip(tau, viscous, qd, strict=True)]
            set_torques(body, joints, torque_control, forces=applied, physicsClientId=cid)
            if load_point is not None:
                apply_force(body, flange, force, load_point, world_frame, cid)
            step_sim(cid)
            q, qd, _, _ = zip(*joint_states(body, joints, cid), strict=False)
            q_now = np.array(q)
            if not saturated and any(map(ge, map(abs, qd), qd_max)):
                saturated = True
        self._integral = np.array(integral)
        self._q, self._qd, self._tcp, self._tame = q_now, np.array(qd), None, False
        return PlantStep(q=self._q.copy(), qd=self._qd.copy(), tau=np.array(tau), saturated=saturated)

    def compiled_loop(self, anchors: FloatArray | None = None
                      ) -> tuple[Any, tuple[object, ...], tuple[object, ...]] | None:
        """What :func:`winding_env.rollout.run_repetition`'s compiled loop needs, or None where it cannot run.

        ``(repetition, plant, servo)``: ``servo_step.c``'s ``repetition``, the fixed tuple of the compiled steps, and
        the servo's gains, friction and loads (the payload, and the thread tension toward ``anchors``, (K, 3), one per
        sample: None for no pull, as :meth:`step` without an anchor) and its state (q, qd, integral, the TCP and its
        axis: copies of the present state, which the loop updates; see ``repetition`` in ``servo_step.c``). None
        without the compiled steps or PyBullet's C API.
        """
        api = self._api()
        if api is None:
            return None
        cond = self._conditions
        pulled = anchors is not None and cond.thread_tension > 0.0
        servo = (self._kp, self._ki, self._viscous, cond.payload_mass, GRAVITY, cond.thread_tension if pulled else 0.0,
                 np.ascontiguousarray(anchors, dtype=float) if pulled else None, np.linalg.norm, np.empty(3),
                 self._flange_link, pb.WORLD_FRAME, self._q.copy(), self._qd.copy(), self._integral.copy(),
                 np.empty((3, 3)), self.tcp_offset, self.tcp_position(), self.tool_axis())
        return self._substeps.__self__.repetition, self._compiled_plant(), servo  # type: ignore[union-attr]

    def adopt_loop_state(self, servo: tuple[object, ...]) -> None:
        """Take the state the compiled loop left in ``servo`` (the tuple :meth:`compiled_loop` gave) as the plant's."""
        q, qd, integral, _, _, tcp, axis = (np.array(a, dtype=float) for a in servo[11:])
        for a in (q, qd):
            a.flags.writeable = False  # as a step's report: the plant's state
        self._q, self._qd, self._integral, self._tcp, self._axis, self._tame = q, qd, integral, tcp, axis, False

    def state_is_finite(self) -> bool:
        """Whether the measured joint state is finite (a diverged simulation is not)."""
        if self._tame:  # the compiled step found no value whose sums could overflow: they are finite
            return True
        return math.isfinite(np.add.reduce(self._q) + np.add.reduce(self._qd))  # the sums of ndarray.sum

    def time_physics_calls(self, steps: int) -> float:
        """Seconds that ``steps`` control steps of PyBullet's own calls take here, with nothing of the plant's Python.

        Each control step makes the calls :meth:`step` makes, :attr:`PlantConfig.substeps` times: the joint torques
        (the gravity torques of the present pose, held: the arm stays near it), the load force at the TCP,
        ``stepSimulation`` and the joint states; through PyBullet's C API where the compiled steps use it
        (:mod:`winding_env.servo`), else through its Python functions. What no change of the Python
        around them can go below: the floor of a repetition with this plant (the solver bench's ``--profile``
        prints it). It moves the simulated robot: :meth:`reset` before using the plant again.

        Raises:
            ValueError: If ``steps`` is not a positive integer.
        """
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
            raise ValueError(f"steps must be a positive integer, got {steps!r}")
        cid = self._require_client()
        body, joints, flange = self._body, self._joints, self._flange_link
        hold = pinocchio.computeGeneralizedGravity(self._pin_model, self._pin_data, self._q).tolist()
        load, point = (0.0, 0.0, -GRAVITY), self.tcp_position().tolist()
        api = self._api()
        if api is not None:  # the calls as the compiled steps make them, through PyBullet's C API
            calls = self._substeps.__self__.physics_calls  # type: ignore[union-attr]
            start = time.perf_counter()
            calls(api, steps * self.config.substeps, hold, load, point, flange, pb.WORLD_FRAME)
            return time.perf_counter() - start
        set_torques, apply_force, step_sim, joint_states = (
            pb.setJointMotorControlArray, pb.applyExternalForce, pb.stepSimulation, pb.getJointStates
        )
        torque_control, world_frame = pb.TORQUE_CONTROL, pb.WORLD_FRAME
        start = time.perf_counter()
        for _ in range(steps * self.config.substeps):
            set_torques(body, joints, torque_control, forces=hold, physicsClientId=cid)
            apply_force(body, flange, load, point, world_frame, cid)
            step_sim(cid)
            joint_states(body, joints, cid)
        return time.perf_counter() - start

    def close(self) -> None:
        """Disconnect the PyBullet client (idempotent; a client that already died is fine)."""
        if self._client is not None:
            if pb.isConnected(physicsClientId=self._client):
                pb.disconnect(physicsClientId=self._client)
            self._client = None
