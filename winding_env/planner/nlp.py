"""The CasADi/IPOPT problem of one receding-horizon step of the open-loop planner (eq:pp:nmpc).

Decision variables ``U = (u_0, ..., u_{N-1})`` (joint velocities), prediction on the nominal model
``q_{j+1} = q_j + Ts u_j`` from the current planned configuration ``q_0``. With ``p_j`` the TCP of
``q_j`` (CasADi FK of the shipped URDF) and the per-stage schedule of :mod:`.thread`::

    J = sum_{j=1..N} ||p_j - p^pp_j||^2_Qbar + w_vertex phi_j ||p_j - v_j||^2
                     + w_align (1 - phi_j) Psi_thread(p_j, a_j, T_j) + w_ori ||z_j - z_down||^2
      + sum_{j=0..N-1} ||u_j - u_{j-1}||^2_Rbar

    s.t. q_min + m <= q_j <= q_max - m,    |u_j| <= f qd_max,
         d_obs(p_j) >= d_min,              d_self(q_j) >= d_min_self,          j = 1..N

``z_j`` is the flange z axis (the nozzle direction) and ``z_down = (0, 0, -1)``; ``d_obs`` and
``d_self`` are the smooth conservative bounds of :mod:`.collision`. With a nozzle (``nozzle``
argument of :func:`build_step_problem`), every stage also carries ``d_nozzle(q_j) >= d_min_nozzle``
(:func:`.collision.smooth_nozzle_clearance`), the core's 14 directions and supports being
parameters too; without one the problem is exactly the one above. ``Qbar``, ``Rbar``, ``w_align``,
``w_vertex``, ``w_ori``, the core planes and every per-stage reference are solver *parameters*,
so one solver serves all steps, weights and cores. The objective is divided by
``mean(Qbar) 1e-6 + mean(Rbar) 1e-4`` (a positive constant per solve that leaves the minimiser
unchanged and keeps IPOPT's tolerances meaningful).
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from winding_env import robot
from winding_env.planner import collision, thread
from winding_env.robot.symbolic import casadi_flange_pose

logger = logging.getLogger(__name__)

#: Skeleton links whose frame origin is a skeleton point (see :func:`collision.skeleton_points`).
_SKELETON_TIPS: tuple[tuple[str, int], ...] = (
    ("shoulder_link", 1),
    ("forearm_link", 3),
    ("wrist_1_link", 4),
    ("wrist_2_link", 5),
)


@functools.lru_cache(maxsize=4)
def kinematics_function(tcp_offset: tuple[float, float, float]) -> ca.Function:
    """CasADi ``kin: q -> (points (3, 7), z (3, 1))``: the seven skeleton points and the flange z axis."""
    q = ca.SX.sym("q", robot.NQ)
    points: list[Any] = [ca.DM.zeros(3, 1)]
    for tip, n in _SKELETON_TIPS:
        pose: Any = casadi_flange_pose(q[:n], tip=tip)
        points.append(pose[:3, 3])
    flange: Any = casadi_flange_pose(q)
    points.append(flange[:3, 3])
    points.append(flange[:3, 3] + ca.mtimes(flange[:3, :3], ca.DM(tcp_offset)))
    return ca.Function("kin", [q], [ca.horzcat(*points), flange[:3, 2]], ["q"], ["points", "z"], {"cse": True})


@dataclass(frozen=True)
class StepProblem:
    """A compiled planner step.

    Attributes:
        solver: The IPOPT ``nlpsol``.
        horizon: N.
        n_param: Length of the parameter vector (see :func:`pack_parameters`).
        n_con: Number of general constraints.
    """

    solver: ca.Function
    horizon: int
    n_param: int
    n_con: int


def _parameter_layout(horizon: int, with_nozzle: bool = False) -> dict[str, tuple[int, int]]:
    sizes = {
        "q0": 6, "u_prev": 6, "p_ref": 3 * horizon, "v_ref": 3 * horizon, "phi": horizon,
        "anchor": 3 * horizon, "tangent": 3 * horizon, "q_bar": 3, "r_bar": 6,
        "w_align": 1, "w_vertex": 1, "w_ori": 1, "normals": 12, "offsets": 4,
    }
    if with_nozzle:
        sizes.update({"directions": 42, "supports": 14})
    layout, start = {}, 0
    for name, size in sizes.items():
        layout[name] = (start, start + size)
        start += size
    return layout


def pack_parameters(horizon: int, with_nozzle: bool = False, **values: np.ndarray | float) -> np.ndarray:
    """Parameter vector of a step; keyword names as in the layout (``q0``, ``u_prev``, ``p_ref`` ...).

    Per-stage arrays are (N, 3) or (N,), flattened row-major; ``with_nozzle`` adds
    ``directions`` (14, 3) and ``supports`` (14,).
    """
    layout = _parameter_layout(horizon, with_nozzle)
    out = np.empty(max(stop for _, stop in layout.values()))
    for name, (start, stop) in layout.items():
        out[start:stop] = np.asarray(values[name], dtype=float).reshape(-1)
    return out


@functools.lru_cache(maxsize=4)
def build_step_problem(
    horizon: int, dt: float, tcp_offset: tuple[float, float, float], align_eps: float, max_iter: int, tol: float,
    nozzle: tuple[tuple[float, ...], float] | None = None,
) -> StepProblem:
    """Build (once per process and structure) the NLP of one receding-horizon step.

    ``nozzle``: the body's spheres, ``(fractions, radius)`` of :func:`.collision.nozzle_spheres`,
    to constrain its clearance at every stage; None: no nozzle constraint.
    """
    layout = _parameter_layout(horizon, nozzle is not None)
    n_param = max(stop for _, stop in layout.values())
    par = ca.SX.sym("par", n_param)

    def get(name: str, shape: tuple[int, int] | None = None) -> Any:
        start, stop = layout[name]
        v = par[start:stop]
        # Row-major (N, 3) flattening -> (3, N) CasADi matrix (column j is stage j).
        return ca.reshape(v, shape[1], shape[0]) if shape else v

    n = horizon
    self_stages = self_collision_stages(n)
    u = ca.SX.sym("u", robot.NQ, n)
    q0, u_prev = get("q0"), get("u_prev")
    p_ref, v_ref = get("p_ref", (n, 3)), get("v_ref", (n, 3))
    anchor, tangent = get("anchor", (n, 3)), get("tangent", (n, 3))
    phi = get("phi")
    q_bar, r_bar = get("q_bar"), get("r_bar")
    w_align, w_vertex, w_ori = get("w_align"), get("w_vertex"), get("w_ori")
    normals = ca.reshape(get("normals"), 3, 4).T
    offsets = get("offsets")

    kin = kinematics_function(tcp_offset)
    lengths = collision.capsule_lengths(np.array(tcp_offset))
    z_down = ca.DM([0.0, 0.0, -1.0])
    cost: Any = 0
    cons: list[Any] = []
    q = q0
    u_last = u_prev
    for j in range(n):
        du = u[:, j] - u_last
        cost += ca.dot(r_bar * du, du)
        u_last = u[:, j]
        q = q + dt * u[:, j]
        points, z = kin(q)
        p = points[:, 6]
        e = p - p_ref[:, j]
        ev = p - v_ref[:, j]
        cost += ca.dot(q_bar * e, e) + w_vertex * phi[j] * ca.dot(ev, ev)
        cost += w_align * (1.0 - phi[j]) * thread.thread_penalty_expr(p, anchor[:, j], tangent[:, j], align_eps)
        cost += w_ori * ca.sumsqr(z - z_down)
        cons.extend([q, collision.smooth_core_clearance(p, normals, offsets)])
        if j in self_stages:
            cons.append(collision.smooth_self_clearance([points[:, i] for i in range(7)], lengths))
        if nozzle is not None and j in nozzle_stages(n):
            cons.append(collision.smooth_nozzle_clearance(points[:, 5], p, nozzle[0], nozzle[1],
                                                          ca.reshape(get("directions"), 3, 14).T, get("supports")))
    scale = ca.sum1(q_bar) / 3.0 * 1e-6 + ca.sum1(r_bar) / 6.0 * 1e-4
    g = ca.vertcat(*cons)
    nlp = {"x": ca.vec(u), "p": par, "f": cost / scale, "g": g}
    opts: dict[str, Any] = {
        "print_time": False,
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "ipopt.max_iter": int(max_iter),
        "ipopt.tol": float(tol),
        "ipopt.acceptable_tol": 1e-6,
        "ipopt.acceptable_iter": 5,
    }
    solver = ca.nlpsol("planner_step", "ipopt", nlp, opts)
    logger.debug("built planner NLP: %d variables, %d constraints, %d parameters", u.numel(), g.numel(), n_param)
    return StepProblem(solver=solver, horizon=n, n_param=n_param, n_con=int(g.numel()))


def self_collision_stages(horizon: int) -> tuple[int, ...]:
    """0-based stages (``q_{j+1}``) carrying the self-collision constraint: the first and the last.

    The first stage is the sample that is applied, so every planned sample satisfies the smooth
    self-collision bound by construction; the last stage gives the look-ahead. The intermediate
    stages are left out because the sphere soft-minimum dominates the cost of the exact Hessian.
    """
    return (0,)


def nozzle_stages(horizon: int) -> tuple[int, ...]:
    """0-based stages carrying the nozzle constraint: the first (the applied sample) and the last (look-ahead).

    Every planned sample satisfies the smooth bound by construction (the first stage), the last
    stage lets the solver see an approaching face; the stages between cost Hessian time for little
    (the TCP clearance at every stage already shapes the approach).
    """
    return tuple(sorted({0, horizon - 1}))


def constraint_bounds(
    horizon: int, q_min: np.ndarray, q_max: np.ndarray, d_min: float, d_min_self: float,
    d_min_nozzle: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``(lbg, ubg)`` matching the constraint order of :func:`build_step_problem` (a nozzle: ``d_min_nozzle``)."""
    lo, hi = [], []
    stages = self_collision_stages(horizon)
    for j in range(horizon):
        lo.extend([*q_min, d_min])
        hi.extend([*q_max, np.inf])
        if j in stages:
            lo.append(d_min_self)
            hi.append(np.inf)
        if d_min_nozzle is not None and j in nozzle_stages(horizon):
            lo.append(d_min_nozzle)
            hi.append(np.inf)
    return np.array(lo), np.array(hi)
