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
* **Unmodelled load.** A payload (the thread-guide nozzle and spool feed, 1.0 kg by default)
  hangs at the TCP as a vertical external force; the servo's integral action has to carry it.
* **Torque saturation.** The servo torque is clipped to the UR10e limits before it is applied,
  so aggressive commands cannot be followed.

A control step is *saturated* when, in any of its substeps, a servo torque was clipped or a
measured joint speed reached its limit, or when the command itself sits at a joint-velocity limit
(within 0.1 %).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from operator import ge

import numpy as np
import pinocchio
import pybullet as pb
from numpy.typing import NDArray

from winding_env import robot

FloatArray = NDArray[np.float64]

GRAVITY = 9.81


@dataclass(frozen=True)
class PlantConfig:
    """Plant and servo parameters.

    Attributes:
        physics_dt: PyBullet time step, s.
        substeps: Physics steps per control period.
        servo_bandwidth: Velocity-loop bandwidth omega_v, rad/s.
        payload_mass: Unmodelled mass at the TCP, kg.
        joint_noise_std: Standard deviation of the joint-position measurement noise, rad
            (0 by default; drawn from the environment's seeded generator when positive).
    """

    physics_dt: float = 1e-3
    substeps: int = 8
    servo_bandwidth: float = 250.0
    payload_mass: float = 1.0
    joint_noise_std: float = 0.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.physics_dt) and self.physics_dt > 0.0):
            raise ValueError(f"physics_dt must be positive, got {self.physics_dt}")
        if int(self.substeps) != self.substeps or self.substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {self.substeps}")
        if not (np.isfinite(self.servo_bandwidth) and self.servo_bandwidth > 0.0):
            raise ValueError(f"servo_bandwidth must be positive, got {self.servo_bandwidth}")
        if not (np.isfinite(self.payload_mass) and self.payload_mass >= 0.0):
            raise ValueError(f"payload_mass must be >= 0, got {self.payload_mass}")
        if not (np.isfinite(self.joint_noise_std) and self.joint_noise_std >= 0.0):
            raise ValueError(f"joint_noise_std must be >= 0, got {self.joint_noise_std}")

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
        config: Plant parameters.
        tcp_offset: TCP position in the flange frame, m.
    """

    def __init__(self, config: PlantConfig, tcp_offset: FloatArray) -> None:
        self.config = config
        self.tcp_offset = np.asarray(tcp_offset, dtype=float).reshape(3)
        self.limits = robot.joint_limits()
        self._client: int | None = pb.connect(pb.DIRECT)
        cid = self._client
        pb.setGravity(0.0, 0.0, -GRAVITY, physicsClientId=cid)
        pb.setTimeStep(config.physics_dt, physicsClientId=cid)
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
        # Disable the default velocity motors so that the servo torques are the only actuation.
        pb.setJointMotorControlArray(
            self._body, self._joints, pb.VELOCITY_CONTROL, forces=[0.0] * 6, physicsClientId=cid
        )
        self._kp = np.zeros(6)
        self._ki = np.zeros(6)
        self._integral = np.zeros(6)
        self._q = np.zeros(6)
        self._qd = np.zeros(6)
        self._tcp: FloatArray | None = None
        # Pinocchio workspace of the gravity feed-forward, and the limits as Python floats (see step).
        self._pin_model = robot.pinocchio_model()
        self._pin_data = self._pin_model.createData()
        self._tau_max: list[float] = self.limits.tau_max.tolist()
        self._neg_tau_max: list[float] = (-np.array(self.limits.tau_max)).tolist()
        self._qd_max: list[float] = self.limits.qd_max.tolist()
        self._qd_sat: list[float] = (0.999 * self.limits.qd_max).tolist()

    @property
    def client_id(self) -> int | None:
        """PyBullet client id, or None once closed."""
        return self._client

    def _require_client(self) -> int:
        if self._client is None:
            raise RuntimeError("the plant is closed")
        return self._client

    def reset(self, q0: FloatArray) -> None:
        """Put the robot at rest at ``q0`` and reset the servo (gains from M(q0))."""
        cid = self._require_client()
        q0 = np.asarray(q0, dtype=float).reshape(6)
        for j, qj in zip(self._joints, q0, strict=True):
            pb.resetJointState(self._body, j, float(qj), 0.0, physicsClientId=cid)
        m_diag = np.diag(robot.mass_matrix(q0))
        w = self.config.servo_bandwidth
        self._kp = w * m_diag
        self._ki = 0.25 * w**2 * m_diag
        self._integral = np.zeros(6)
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

    def tcp_position(self) -> FloatArray:
        """TCP position in the base frame from the simulator's own link state, m (a copy).

        Computed once per simulator state (the rollout's log and the next step's payload point
        share it).
        """
        cid = self._require_client()
        if self._tcp is None:
            state = pb.getLinkState(self._body, self._flange_link, computeForwardKinematics=True, physicsClientId=cid)
            pos = np.array(state[4])
            rot = np.array(pb.getMatrixFromQuaternion(state[5])).reshape(3, 3)
            self._tcp = pos + rot @ self.tcp_offset
        return self._tcp.copy()

    def step(self, u_cmd: FloatArray) -> PlantStep:
        """Apply the joint-velocity command ``u_cmd`` for one control period.

        The arithmetic is the servo law of the module docstring evaluated joint by joint on
        Python floats, in the same order as written there (IEEE-identical to the elementwise
        numpy form); gravity comes from pinocchio's ``computeGeneralizedGravity`` on a workspace
        owned by the plant (the same algorithm as :func:`winding_env.robot.gravity_torques`).
        """
        cid = self._require_client()
        u = np.asarray(u_cmd, dtype=float).reshape(6).tolist()
        dt = self.config.physics_dt
        saturated = any(map(ge, map(abs, u), self._qd_sat))
        payload = self.config.payload_mass
        # The payload's lever arm moves < 2 mm per control period: evaluate its point once per step.
        payload_point = self.tcp_position().tolist() if payload > 0.0 else None
        force = (0.0, 0.0, -payload * GRAVITY)
        body, joints, flange = self._body, self._joints, self._flange_link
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
            set_torques(body, joints, torque_control, forces=tau, physicsClientId=cid)
            if payload_point is not None:
                apply_force(body, flange, force, payload_point, world_frame, cid)
            step_sim(cid)
            q, qd, _, _ = zip(*joint_states(body, joints, cid), strict=False)
            q_now = np.array(q)
            if not saturated and any(map(ge, map(abs, qd), qd_max)):
                saturated = True
        self._integral = np.array(integral)
        self._q, self._qd, self._tcp = q_now, np.array(qd), None
        return PlantStep(q=self._q.copy(), qd=self._qd.copy(), tau=np.array(tau), saturated=saturated)

    def close(self) -> None:
        """Disconnect the PyBullet client (idempotent)."""
        if self._client is not None:
            pb.disconnect(physicsClientId=self._client)
            self._client = None
