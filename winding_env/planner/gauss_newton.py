"""Gauss-Newton SQP for the planner's step NLP (``PlannerConfig.method="gauss-newton"``).

The step NLP of :mod:`.nlp` is a nonlinear least-squares problem: every cost term is a squared norm of a
residual of the predicted configurations (the TCP error ``sqrt(Qbar) e_j``, the vertex error
``sqrt(w_vertex phi_j) (p_j - v_j)``, the thread term ``sqrt(w_align (1 - phi_j)) eps (d_j x T_j) /
sqrt(|d_j|^2 + eps^2)``, whose square is ``w_align (1 - phi_j) Psi_thread``, the nozzle term
``sqrt(w_ori) (z_j - z_down)``) or of the inputs (``sqrt(Rbar) (u_j - u_{j-1})``). So each step takes
Gauss-Newton SQP iterations from the shifted previous plan: linearise the residuals ``r(U)`` and the
constraints ``c(U)`` at the iterate ``U_i`` and solve the convex QP::

    min_d  1/2 d^T (2 J^T J / s) d + (2 J^T r / s)^T d
    s.t.   lbg - c(U_i) <= A d <= ubg - c(U_i),   -f qd_max - U_i <= d <= f qd_max - U_i

(``J = dr/dU``, ``A = dc/dU``, ``s`` the objective scale of :mod:`.nlp`; dense qpOASES, hot-started),
then ``U_{i+1} = U_i + d``, until ``max |d|`` falls below ``step_tol`` (a fixed point is a KKT point of
the step NLP: the same minimiser as IPOPT's). The constraints are those of :func:`.nlp.build_step_problem`
in the same order (configurations, TCP clearance per stage, capsule clearance at
:func:`.nlp.self_collision_stages`, nozzle clearance at :func:`.nlp.nozzle_stages`).

Both Jacobians are condensed by hand: the residuals and constraints of stage ``j`` depend on ``q_j = q_0 +
Ts (u_0 + ... + u_j)`` only, so one mapped CasADi function returns every stage's residuals, constraints and
their 6-column Jacobians in ``q_j``, and ``dq_j / du_i = Ts I`` (``i <= j``) assembles ``J^T J``, ``J^T r`` and
``A`` from them with NumPy (suffix sums of the stage blocks, :meth:`GaussNewtonStep._qp_data`). The QP is
convex: its unconstrained minimiser (one Cholesky solve) is taken when it satisfies every constraint (most
steps), else qpOASES solves it. A step whose QP fails, or that has not converged after ``max_iter``
iterations (``step_tol``: 1e-7 rad/s), is solved by IPOPT on the step NLP instead (counted in
:attr:`GaussNewtonStep.fallbacks`).
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
from collections.abc import Callable, Iterator
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from winding_env import robot
from winding_env.planner import collision, nlp

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)

#: Residuals per stage: TCP error, vertex error, thread term, nozzle direction (3 each).
_N_RES = 12


@contextlib.contextmanager
def _quiet_stdout() -> Iterator[None]:
    """Silence file descriptor 1 (qpOASES prints its banner from C++ when instantiated)."""
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def _stage_function(tcp_offset: tuple[float, float, float], align_eps: float) -> ca.Function:
    """``stage(q, s) -> (r (12), dr/dq (12, 6), c (1), dc/dq (1, 6))``; ``s`` = p_ref, v_ref, phi, anchor,
    tangent, q_bar, w_vertex, w_align, w_ori, normals (12), offsets (4): 35 numbers."""
    q = ca.SX.sym("q", robot.NQ)
    s = ca.SX.sym("s", 35)
    p_ref, v_ref, phi, anchor, tangent = s[0:3], s[3:6], s[6], s[7:10], s[10:13]
    q_bar, w_vertex, w_align, w_ori = s[13:16], s[16], s[17], s[18]
    normals, offsets = ca.reshape(s[19:31], 3, 4).T, s[31:35]
    points, z = nlp.kinematics_function(tcp_offset)(q)
    p = points[:, 6]
    d = p - anchor
    r = ca.vertcat(
        ca.sqrt(q_bar) * (p - p_ref),
        ca.sqrt(w_vertex * phi) * (p - v_ref),
        ca.sqrt(w_align * (1.0 - phi)) * align_eps * ca.cross(d, tangent) / ca.sqrt(ca.dot(d, d) + align_eps**2),
        ca.sqrt(w_ori) * (z - ca.DM([0.0, 0.0, -1.0])),
    )
    c = collision.smooth_core_clearance(p, normals, offsets)
    return ca.Function("planner_stage", [q, s], [r, ca.jacobian(r, q), c, ca.jacobian(c, q)])


def _self_function(tcp_offset: tuple[float, float, float]) -> ca.Function:
    """``self(q) -> (d_self, dd/dq)``."""
    q = ca.SX.sym("q", robot.NQ)
    points, _ = nlp.kinematics_function(tcp_offset)(q)
    d = collision.smooth_self_clearance([points[:, i] for i in range(7)],
                                        collision.capsule_lengths(np.array(tcp_offset)))
    return ca.Function("planner_self", [q], [d, ca.jacobian(d, q)])


def _nozzle_function(tcp_offset: tuple[float, float, float], nozzle: tuple[tuple[float, ...], float]) -> ca.Function:
    """``nozzle(q, directions (42), supports (14)) -> (d_nozzle, dd/dq)``."""
    q = ca.SX.sym("q", robot.NQ)
    directions, supports = ca.SX.sym("directions", 42), ca.SX.sym("supports", 14)
    points, _ = nlp.kinematics_function(tcp_offset)(q)
    d = collision.smooth_nozzle_clearance(points[:, 5], points[:, 6], nozzle[0], nozzle[1],
                                          ca.reshape(directions, 3, 14).T, supports)
    return ca.Function("planner_nozzle", [q, directions, supports], [d, ca.jacobian(d, q)])


class GaussNewtonStep:
    """The Gauss-Newton SQP solver of one planner step (module docstring), built once per structure.

    Args:
        horizon: N.
        dt: Ts, s.
        tcp_offset: TCP in the flange frame, m.
        align_eps: Saturation length of Psi_thread, m.
        nozzle: The nozzle's spheres (:func:`.collision.nozzle_spheres`), or None.
        fallback: Builds the IPOPT step problem (:func:`.nlp.build_step_problem`) for the steps that do not
            converge (called on the first such step only).
        max_iter: Gauss-Newton iterations per step before the fallback.
        step_tol: Convergence: largest input change of an iteration, rad/s.
    """

    def __init__(self, horizon: int, dt: float, tcp_offset: tuple[float, float, float], align_eps: float,
                 nozzle: tuple[tuple[float, ...], float] | None, fallback: Callable[[], nlp.StepProblem],
                 max_iter: int = 20, step_tol: float = 1e-7) -> None:
        self.n, self.dt = horizon, dt
        self.max_iter, self.step_tol = max_iter, step_tol
        self.fallback = fallback
        self.fallbacks = 0
        self.iterations = 0
        self.unconstrained = 0
        self._stage = _stage_function(tcp_offset, align_eps).map(horizon)
        self._self = _self_function(tcp_offset)
        self._nozzle = None if nozzle is None else _nozzle_function(tcp_offset, nozzle)
        self._self_stages = nlp.self_collision_stages(horizon)
        self._nozzle_stages = () if nozzle is None else nlp.nozzle_stages(horizon)
        n_u = robot.NQ * horizon
        # dq_j/dU: block row j holds Ts I in the blocks i <= j.
        self._cumulative = dt * np.kron(np.tril(np.ones((horizon, horizon))), np.eye(robot.NQ))
        # Block (i, l) of J^T J sums the stage blocks from max(i, l) on.
        self._max_index = np.maximum.outer(np.arange(horizon), np.arange(horizon))
        # The constraint rows in the order of nlp.constraint_bounds: which are the (linear) position limits.
        position: list[bool] = []
        for j in range(horizon):
            position += [True] * robot.NQ + [False]
            position += [False] * ((j in self._self_stages) + (j in self._nozzle_stages))
        self._position = np.array(position)
        n_con = len(position)
        opts: dict[str, Any] = {"printLevel": "none", "hessian_type": "posdef", "error_on_fail": False}
        with _quiet_stdout():
            # The full QP, and the QP without the position limits (rarely near): tried first, kept when its step
            # keeps every limit (the limits are linear in U, so that check is exact).
            self._qp = ca.conic("planner_qp", "qpoases",
                                {"h": ca.Sparsity.dense(n_u, n_u), "a": ca.Sparsity.dense(n_con, n_u)}, opts)
            self._qp_reduced = ca.conic(
                "planner_qp_reduced", "qpoases",
                {"h": ca.Sparsity.dense(n_u, n_u), "a": ca.Sparsity.dense(int(np.sum(~self._position)), n_u)}, opts)

    def _qp_data(self, u: FloatArray, q0: FloatArray, u_prev: FloatArray, stage_par: FloatArray,
                 r_bar: FloatArray, nozzle_par: tuple[FloatArray, FloatArray] | None
                 ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """``(J^T J, J^T r, c, A)`` at ``u``, assembled from the stages' blocks without a matrix product.

        With ``dq_j/du_i = Ts I`` for ``i <= j``, block ``(i, l)`` of ``J^T J`` is ``Ts^2`` times the sum of the
        stage blocks ``J_j^T J_j`` over ``j >= max(i, l)`` (suffix sums), plus the smoothness term's block
        tridiagonal; block ``i`` of ``J^T r`` is ``Ts`` times the sum of ``J_j^T r_j`` over ``j >= i``. (Tiny BLAS
        products are avoided on purpose: a threaded BLAS makes each one cost milliseconds on a loaded machine.)
        """
        n, nq, dt = self.n, robot.NQ, self.dt
        q = q0 + dt * np.cumsum(u.reshape(n, nq), axis=0)
        out = self._stage(q.T, stage_par)
        res = np.asarray(out[0]).T  # (n, 12)
        jr = np.asarray(out[1]).reshape(_N_RES, n, nq).transpose(1, 0, 2)  # (n, 12, 6)
        c_s, jc = np.asarray(out[2]).reshape(-1), np.asarray(out[3]).reshape(n, nq)
        blocks = np.einsum("kri,krl->kil", jr, jr)
        grads = np.einsum("kri,kr->ki", jr, res)
        suffix_b = np.cumsum(blocks[::-1], axis=0)[::-1]
        suffix_g = np.cumsum(grads[::-1], axis=0)[::-1]
        hess = (dt * dt) * suffix_b[self._max_index].transpose(0, 2, 1, 3).reshape(n * nq, n * nq)
        grad = dt * suffix_g.reshape(-1)
        # Smoothness: sum_j ||sqrt(Rbar) (u_j - u_{j-1})||^2, u_{-1} = u_prev.
        w = np.tile(r_bar, n)
        du = u - np.concatenate([u_prev, u[:-nq]])
        wd = w * du
        grad += wd - np.concatenate([wd[nq:], np.zeros(nq)])
        diag = w + np.concatenate([w[nq:], np.zeros(nq)])
        idx = np.arange(n * nq)
        hess[idx, idx] += diag
        hess[idx[nq:], idx[:-nq]] -= w[nq:]
        hess[idx[:-nq], idx[nq:]] -= w[nq:]
        rows_c: list[float] = []
        rows_a: list[FloatArray] = []
        for j in range(n):
            rows_c.extend(q[j])
            rows_a.append(self._cumulative[nq * j:nq * (j + 1)])
            rows_c.append(float(c_s[j]))
            rows_a.append(self._gradient_row(jc[j], j))
            if j in self._self_stages:
                d, jd = self._self(q[j])
                rows_c.append(float(d))
                rows_a.append(self._gradient_row(np.asarray(jd).reshape(-1), j))
            if j in self._nozzle_stages and self._nozzle is not None and nozzle_par is not None:
                d, jd = self._nozzle(q[j], *nozzle_par)
                rows_c.append(float(d))
                rows_a.append(self._gradient_row(np.asarray(jd).reshape(-1), j))
        return hess, grad, np.array(rows_c), np.vstack(rows_a)

    def _gradient_row(self, dq: FloatArray, stage: int) -> FloatArray:
        """The row ``d c / dU`` of a constraint of stage ``stage`` whose gradient in ``q_stage`` is ``dq``."""
        row = np.zeros((1, self.n * robot.NQ))
        row[0, : robot.NQ * (stage + 1)] = np.tile(self.dt * dq, stage + 1)
        return row

    def _qp_step(self, h: FloatArray, g: FloatArray, a: FloatArray, lba: FloatArray, uba: FloatArray,
                 lbx: FloatArray, ubx: FloatArray) -> FloatArray | None:
        """The QP's step (None if qpOASES fails).

        The QP is convex, so a minimiser of its model that satisfies every constraint is its solution: the
        unconstrained minimiser (one Cholesky solve) is tried first, then qpOASES without the position rows,
        then with them, each kept when the constraints it left out hold at its step.
        """
        free = np.asarray(np.linalg.solve(h, -g), dtype=np.float64)
        if (np.all(np.isfinite(free)) and np.all(free >= lbx) and np.all(free <= ubx)
                and np.all(np.einsum("ij,j->i", a, free) >= lba) and np.all(np.einsum("ij,j->i", a, free) <= uba)):
            self.unconstrained += 1
            return free
        keep = ~self._position
        sol = self._qp_reduced(h=h, g=g, a=a[keep], lba=lba[keep], uba=uba[keep], lbx=lbx, ubx=ubx)
        if self._qp_reduced.stats()["success"]:
            step = np.asarray(sol["x"]).reshape(-1)
            moved = np.einsum("ij,j->i", a[self._position], step)
            pos_lo, pos_hi = lba[self._position], uba[self._position]
            if np.all(np.isfinite(step)) and np.all(moved >= pos_lo) and np.all(moved <= pos_hi):
                return step
        sol = self._qp(h=h, g=g, a=a, lba=lba, uba=uba, lbx=lbx, ubx=ubx)
        if not self._qp.stats()["success"]:
            return None
        step = np.asarray(sol["x"]).reshape(-1)
        return step if np.all(np.isfinite(step)) else None

    def solve(self, guess: FloatArray, params: FloatArray, lbx: FloatArray, ubx: FloatArray, lbg: FloatArray,
              ubg: FloatArray, with_nozzle: bool) -> tuple[FloatArray, bool]:
        """The step's plan from ``guess`` (the packed parameters of :func:`.nlp.pack_parameters`).

        Returns:
            ``(U, solved)``: ``solved`` False when neither the iteration nor the IPOPT fallback succeeded.
        """
        n = self.n
        layout = nlp._parameter_layout(n, with_nozzle)

        def get(name: str) -> FloatArray:
            start, stop = layout[name]
            return np.asarray(params[start:stop])

        per_stage = [get(name).reshape(n, -1) for name in ("p_ref", "v_ref", "phi", "anchor", "tangent")]
        shared = np.concatenate([get("q_bar"), get("w_vertex"), get("w_align"), get("w_ori"), get("normals"),
                                 get("offsets")])
        stage_par = np.hstack([*per_stage, np.tile(shared, (n, 1))]).T
        nozzle_par = (get("directions"), get("supports")) if with_nozzle else None
        q_bar, r_bar = get("q_bar"), get("r_bar")
        scale = float(np.sum(q_bar) / 3.0 * 1e-6 + np.sum(r_bar) / 6.0 * 1e-4)
        q0, u_prev = get("q0"), get("u_prev")
        u = np.clip(np.asarray(guess, dtype=float), lbx, ubx)
        for _ in range(self.max_iter):
            self.iterations += 1
            hess, grad, c, a = self._qp_data(u, q0, u_prev, stage_par, r_bar, nozzle_par)
            step = self._qp_step((2.0 / scale) * hess, (2.0 / scale) * grad, a, lbg - c, ubg - c, lbx - u, ubx - u)
            if step is None:
                break
            u = np.clip(u + step, lbx, ubx)
            if np.max(np.abs(step)) <= self.step_tol:
                return u, True
        self.fallbacks += 1
        solver = self.fallback().solver
        out = solver(x0=guess, p=params, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        status = solver.stats()["return_status"]
        plan = np.asarray(out["x"]).reshape(-1)
        return plan, status in ("Solve_Succeeded", "Solved_To_Acceptable_Level") and bool(np.all(np.isfinite(plan)))
