"""The tracking NMPC of eq:tc:nmpc as one symbolic problem, shared by every solver backend.

Decision variable ``U = vec(u_0 .. u_{N-1})`` (N * 6 joint velocities, column-major per step);
parameter vector ``P = [q0, u_{-1}, vec(p_ref), diag Q, diag R, vec(M), h]`` (see
:class:`ParameterLayout`). Every backend minimises the same scaled objective
``f(U) = sum_k ||p(q_k) - p_ref_k||_Q^2 + ||u_k - u_{k-1}||_R^2, divided by mean(Q) 1e-6 + mean(R) 1e-4``
subject to the same linear constraints, so they share one minimiser. ``f`` is also written as a
sum of squares ``f = ||r(U)||^2`` for Gauss-Newton methods.

**Pose-aware tracking** (``pose_aware=True``, a structural switch: another problem, other
generated code, another cache key) adds two terms per predicted sample ``k = 1..N``, and their
residuals ``sqrt(w) (...)``::

    w_axis ||z(q_k) x z*_k||^2  +  sum_j w_posture_j (q_k - q*_k)_j^2

``z(q)`` is the nozzle axis (the flange z axis), ``q*_k`` the planned joints and ``z*_k = z(q*_k)``
their axis; ``||z x z*|| = sin`` of the tilt. ``q*``, ``z*``, ``w_axis`` (1) and ``w_posture`` (6)
are parameters appended after ``h`` (the layout of the first part is unchanged); the common scale
stays ``mean(Q) 1e-6 + mean(R) 1e-4``, so ``w_axis = mean(Q) 1e-6 / sin^2(1 deg)`` would price one
degree of tilt like one millimetre of error. With ``pose_aware=False`` nothing is added: the
expressions, and so the generated code, are those of the paper's problem.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from winding_env import robot
from winding_env.robot.symbolic import casadi_flange_pose

FloatArray = NDArray[np.float64]


def tcp_position_expr(q: ca.SX, tcp_offset: tuple[float, float, float]) -> ca.SX:
    """Symbolic TCP position for joint positions ``q`` (CasADi FK of the shipped URDF)."""
    pose = casadi_flange_pose(q)
    return pose[:3, 3] + pose[:3, :3] @ ca.DM(list(tcp_offset))


def tcp_position_and_axis_expr(q: ca.SX, tcp_offset: tuple[float, float, float]) -> tuple[ca.SX, ca.SX]:
    """Symbolic TCP position and unit nozzle axis (the flange z axis) for ``q``, from one pose."""
    pose = casadi_flange_pose(q)
    return pose[:3, 3] + pose[:3, :3] @ ca.DM(list(tcp_offset)), pose[:3, 2]


@dataclass(frozen=True)
class ParameterLayout:
    """Slices of the parameter vector ``P``.

    Attributes:
        horizon: N.
        nq: Number of joints.
        pose_aware: Append the pose-aware parameters ``q_ref`` (N * nq, planned joints of the
            samples 1..N, column-major per sample), ``z_ref`` (3 N, their nozzle axes), ``w_axis``
            (1) and ``w_posture`` (nq).
    """

    horizon: int
    nq: int = robot.NQ
    pose_aware: bool = False

    @property
    def size(self) -> int:
        """Length of ``P``."""
        return sum(self._sizes().values())

    def _sizes(self) -> dict[str, int]:
        n, nq = self.horizon, self.nq
        sizes = {"q0": nq, "u_prev": nq, "p_ref": 3 * n, "w_q": 3, "w_r": nq, "M": nq * nq, "h": nq}
        if self.pose_aware:
            sizes.update({"q_ref": nq * n, "z_ref": 3 * n, "w_axis": 1, "w_posture": nq})
        return sizes

    def slices(self) -> dict[str, slice]:
        """``{name: slice}`` for q0, u_prev, p_ref, w_q, w_r, M, h (then q_ref, z_ref, w_axis, w_posture)."""
        sizes = self._sizes()
        out, start = {}, 0
        for name, size in sizes.items():
            out[name] = slice(start, start + size)
            start += size
        return out


@dataclass(frozen=True)
class Formulation:
    """Symbolic problem data.

    Attributes:
        u: Decision variables (N * 6).
        p: Parameters.
        f: Scaled objective.
        residual: ``r`` with ``f = r^T r``.
        g: Constraint expressions (positions q_1..q_N, then torques tau_0..tau_{N-1}); linear in ``u``.
        lbg: Lower bounds of ``g``.
        ubg: Upper bounds of ``g``.
        lbx: Lower bounds of ``u``.
        ubx: Upper bounds of ``u``.
        layout: Layout of ``p``.
    """

    u: ca.SX
    p: ca.SX
    f: ca.SX
    residual: ca.SX
    g: ca.SX
    lbg: FloatArray
    ubg: FloatArray
    lbx: FloatArray
    ubx: FloatArray
    layout: ParameterLayout


@functools.lru_cache(maxsize=8)
def build_formulation(horizon: int, dt: float, tcp_offset: tuple[float, float, float],
                      pose_aware: bool = False) -> Formulation:
    """Symbolic eq:tc:nmpc for a horizon, sampling time and TCP offset (cached per process).

    Args:
        horizon: N.
        dt: Sampling time, s.
        tcp_offset: TCP position in the flange frame, m.
        pose_aware: Add the nozzle-axis and posture terms (module docstring).
    """
    n, nu = horizon, robot.NQ
    lim = robot.joint_limits()
    u = ca.SX.sym("u", nu, n)
    q0 = ca.SX.sym("q0", nu)
    u_prev = ca.SX.sym("u_prev", nu)
    p_ref = ca.SX.sym("p_ref", 3, n)
    w_q = ca.SX.sym("Q", 3)
    w_r = ca.SX.sym("R", nu)
    m_mat = ca.SX.sym("M", nu, nu)
    bias = ca.SX.sym("h", nu)
    q_ref = ca.SX.sym("q_ref", nu, n)
    z_ref = ca.SX.sym("z_ref", 3, n)
    w_axis = ca.SX.sym("w_axis")
    w_posture = ca.SX.sym("w_posture", nu)

    cost = ca.SX(0)
    res, g_q, g_tau = [], [], []
    q = q0
    du_prev = u_prev
    for k in range(n):
        du = u[:, k] - du_prev
        cost += ca.dot(w_r, du**2)
        res.append(ca.sqrt(w_r) * du)
        g_tau.append(m_mat @ du / dt + bias)
        q = q + dt * u[:, k]
        g_q.append(q)
        if pose_aware:
            pos, axis = tcp_position_and_axis_expr(q, tcp_offset)
            err = pos - p_ref[:, k]
        else:
            err = tcp_position_expr(q, tcp_offset) - p_ref[:, k]
        cost += ca.dot(w_q, err**2)
        res.append(ca.sqrt(w_q) * err)
        if pose_aware:
            tilt = ca.cross(axis, z_ref[:, k])
            dev = q - q_ref[:, k]
            cost += w_axis * ca.dot(tilt, tilt) + ca.dot(w_posture, dev**2)
            res.append(ca.sqrt(w_axis) * tilt)
            res.append(ca.sqrt(w_posture) * dev)
        du_prev = u[:, k]
    scale = ca.sum1(w_q) / 3.0 * 1e-6 + ca.sum1(w_r) / nu * 1e-4
    params = ca.vertcat(q0, u_prev, ca.vec(p_ref), w_q, w_r, ca.vec(m_mat), bias)
    if pose_aware:
        params = ca.vertcat(params, ca.vec(q_ref), ca.vec(z_ref), w_axis, w_posture)
    layout = ParameterLayout(horizon=n, pose_aware=pose_aware)
    if params.numel() != layout.size:
        raise AssertionError("parameter layout out of sync with the formulation")
    return Formulation(
        u=ca.vec(u),
        p=params,
        f=cost / scale,
        residual=ca.vertcat(*res) / ca.sqrt(scale),
        g=ca.vertcat(*g_q, *g_tau),
        lbg=np.concatenate([np.tile(lim.q_min, n), np.tile(-lim.tau_max, n)]),
        ubg=np.concatenate([np.tile(lim.q_max, n), np.tile(lim.tau_max, n)]),
        lbx=np.tile(-lim.qd_max, n),
        ubx=np.tile(lim.qd_max, n),
        layout=layout,
    )
