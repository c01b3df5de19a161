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
steps), else qpOASES solves it. A step whose QP fails, or that has not converged after ``max_iter`` = 8
iterations (``step_tol``: 1e-7 rad/s), is solved by IPOPT on the step NLP instead, from the same guess
(counted in :attr:`GaussNewtonStep.fallbacks`): the slow steps are those where the active constraints
change, where the full-step iteration can settle on another local solution of the non-convex step NLP
than IPOPT's (on v1's 1-layer task 13 of 591 steps; with 20 iterations allowed, one of them moved the
plan by 0.05 rad).
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from winding_env import robot
from winding_env.planner import collision, nlp
from winding_env.quiet import quiet_stdout

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)

#: Residuals per stage: TCP error, vertex error, thread term, nozzle direction (3 each).
_N_RES = 12


def _stage_terms(q: Any, s: Any, tcp_offset: tuple[float, float, float], align_eps: float) -> tuple[Any, Any, Any]:
    """Stage residuals ``r`` (12), TCP clearance ``c`` and the kinematics' points of configuration ``q``; ``s`` =
    p_ref, v_ref, phi, anchor, tangent, q_bar, w_vertex, w_align, w_ori, normals (12), offsets (4): 35 numbers."""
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
    return r, collision.smooth_core_clearance(p, normals, offsets), points


@functools.lru_cache(maxsize=4)
def linearisation_function(horizon: int, tcp_offset: tuple[float, float, float], align_eps: float,
                           nozzle: tuple[tuple[float, ...], float] | None) -> ca.Function:
    """``lin(Q (6, N), S (35, N), directions (42), supports (14)) -> out``: every stage's residuals and their
    Jacobian in its own ``q_j``, its TCP clearance and gradient, the capsule clearance and gradient at
    :func:`.nlp.self_collision_stages` and the nozzle clearance and gradient at :func:`.nlp.nozzle_stages` (with
    a nozzle), in one vector (the layout of :meth:`GaussNewtonStep._split`): one call and one conversion per
    iteration."""
    qs, ss = ca.SX.sym("Q", robot.NQ, horizon), ca.SX.sym("S", 35, horizon)
    directions, supports = ca.SX.sym("directions", 42), ca.SX.sym("supports", 14)
    lengths = collision.capsule_lengths(np.array(tcp_offset))
    res, jres, clear, jclear, extra, jextra = [], [], [], [], [], []
    for j in range(horizon):
        q = qs[:, j]
        r, c, points = _stage_terms(q, ss[:, j], tcp_offset, align_eps)
        res.append(r)
        jres.append(ca.vec(ca.jacobian(r, q).T))  # row-major (12, 6)
        clear.append(c)
        jclear.append(ca.jacobian(c, q).T)
        if j in nlp.self_collision_stages(horizon):
            d = collision.smooth_self_clearance([points[:, i] for i in range(7)], lengths)
            extra.append(d)
            jextra.append(ca.jacobian(d, q).T)
        if nozzle is not None and j in nlp.nozzle_stages(horizon):
            d = collision.smooth_nozzle_clearance(points[:, 5], points[:, 6], nozzle[0], nozzle[1],
                                                  ca.reshape(directions, 3, 14).T, supports)
            extra.append(d)
            jextra.append(ca.jacobian(d, q).T)
    out = ca.vertcat(*res, *jres, *clear, *jclear, *extra, *jextra)
    return ca.Function("planner_linearise", [qs, ss, directions, supports], [out], {"cse": True})


def few_active_qp(h: FloatArray, g: FloatArray, c: FloatArray, lo: FloatArray, hi: FloatArray,
                  max_changes: int = 12, tol: float = 1e-10) -> FloatArray | None:
    """The solution of ``min 1/2 d^T h d + g^T d  s.t.  lo <= c d <= hi`` (``h`` positive definite) when a
    handful of constraints are active, else None.

    A working set of constraints held at one of their bounds is grown by the most violated constraint and
    shrunk by a multiplier of the wrong sign, each equality-constrained QP solved through the Schur complement
    of ``h``; the answer is returned only when it satisfies the KKT conditions (every constraint within
    ``tol``, every multiplier of the right sign), so it is the QP's unique minimiser; None after
    ``max_changes`` changes of the working set (the caller then asks a general QP solver).
    """
    work: list[int] = []
    side: list[float] = []  # +1: held at hi, -1: held at lo
    hinv_g = np.linalg.solve(h, g)
    d = -hinv_g
    for _ in range(max_changes + 1):
        if work:
            cw = c[work]
            b = np.where(np.array(side) > 0, hi[work], lo[work])
            hinv_c = np.linalg.solve(h, cw.T)
            schur = np.einsum("ki,il->kl", cw, hinv_c)
            mu = -np.linalg.solve(schur, b + np.einsum("ki,i->k", cw, hinv_g))
            wrong = np.array(side) * mu
            if np.min(wrong) < -tol:
                k = int(np.argmin(wrong))
                del work[k], side[k]
                continue
            d = -(hinv_g + np.einsum("ik,k->i", hinv_c, mu))
        cd = np.einsum("ij,j->i", c, d)
        violation = np.maximum(lo - cd, cd - hi)
        violation[work] = 0.0
        worst = int(np.argmax(violation))
        if violation[worst] <= tol:
            return np.asarray(d, dtype=np.float64) if np.all(np.isfinite(d)) else None
        work.append(worst)
        side.append(1.0 if cd[worst] > hi[worst] else -1.0)
    return None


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
                 max_iter: int = 8, step_tol: float = 1e-7) -> None:
        self.n, self.dt = horizon, dt
        self.max_iter, self.step_tol = max_iter, step_tol
        self.fallback = fallback
        self.fallbacks = 0
        self.iterations = 0
        self.unconstrained = 0
        self.few_active = 0
        self._lin = linearisation_function(horizon, tcp_offset, align_eps, nozzle)
        self._no_nozzle = (np.zeros(42), np.zeros(14))
        nq = robot.NQ
        # The stages of the extra constraints, in the order of nlp.constraint_bounds within a stage.
        extra_stages = [j for j in range(horizon) for kind in ("self", "nozzle")
                        if (kind == "self" and j in nlp.self_collision_stages(horizon))
                        or (kind == "nozzle" and nozzle is not None and j in nlp.nozzle_stages(horizon))]
        self._extra_stages = np.array(extra_stages, dtype=int)
        n_u = nq * horizon
        # Block (i, l) of J^T J sums the stage blocks from max(i, l) on; L[j, i] = 1 for i <= j (dq_j/du_i = Ts I).
        self._max_index = np.maximum.outer(np.arange(horizon), np.arange(horizon))
        self._lower = np.tril(np.ones((horizon, horizon)))
        # The constraint rows in the order of nlp.constraint_bounds: positions (6), TCP clearance, then the extras.
        kinds: list[str] = []
        for j in range(horizon):
            kinds += ["q"] * nq + ["core"] + ["extra"] * int(np.sum(self._extra_stages == j))
        kind = np.array(kinds)
        self._position = kind == "q"
        self._core_rows = np.flatnonzero(kind == "core")
        self._extra_rows = np.flatnonzero(kind == "extra")
        n_con = len(kinds)
        self._a_template = np.zeros((n_con, n_u))
        self._a_template[self._position] = dt * np.kron(self._lower, np.eye(nq))
        opts: dict[str, Any] = {"printLevel": "none", "hessian_type": "posdef", "error_on_fail": False}
        with quiet_stdout():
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
        tridiagonal; block ``i`` of ``J^T r`` is ``Ts`` times the sum of ``J_j^T r_j`` over ``j >= i``; the row of
        a constraint of stage ``j`` repeats ``Ts`` times its gradient in ``q_j`` over the blocks ``i <= j``. (Tiny
        BLAS products are avoided on purpose: a threaded BLAS makes each cost milliseconds on a loaded machine.)
        """
        n, nq, dt = self.n, robot.NQ, self.dt
        q = q0 + dt * np.cumsum(u.reshape(n, nq), axis=0)
        out = np.asarray(self._lin(q.T, stage_par, *(nozzle_par or self._no_nozzle))).reshape(-1)
        m = len(self._extra_stages)
        sizes = (_N_RES * n, _N_RES * nq * n, n, nq * n, m, nq * m)
        res, jres, c_s, jc, c_x, jx = np.split(out, np.cumsum(sizes)[:-1])
        res, jr = res.reshape(n, _N_RES), jres.reshape(n, _N_RES, nq)
        blocks = np.einsum("kri,krl->kil", jr, jr)
        grads = np.einsum("kri,kr->ki", jr, res)
        suffix_b = np.cumsum(blocks[::-1], axis=0)[::-1]
        suffix_g = np.cumsum(grads[::-1], axis=0)[::-1]
        hess = (dt * dt) * suffix_b[self._max_index].transpose(0, 2, 1, 3).reshape(n * nq, n * nq)
        grad = dt * suffix_g.reshape(-1)
        # Smoothness: sum_j ||sqrt(Rbar) (u_j - u_{j-1})||^2, u_{-1} = u_prev.
        w = np.tile(r_bar, n)
        wd = w * (u - np.concatenate([u_prev, u[:-nq]]))
        grad += wd - np.concatenate([wd[nq:], np.zeros(nq)])
        idx = np.arange(n * nq)
        hess[idx, idx] += w + np.concatenate([w[nq:], np.zeros(nq)])
        hess[idx[nq:], idx[:-nq]] -= w[nq:]
        hess[idx[:-nq], idx[nq:]] -= w[nq:]
        c = np.empty(len(self._position))
        c[self._position] = q.reshape(-1)
        c[self._core_rows] = c_s
        c[self._extra_rows] = c_x
        a = self._a_template.copy()
        a[self._core_rows] = dt * (self._lower[:, :, None] * jc.reshape(n, 1, nq)).reshape(n, n * nq)
        if m:
            a[self._extra_rows] = dt * (self._lower[self._extra_stages][:, :, None]
                                        * jx.reshape(m, 1, nq)).reshape(m, n * nq)
        return hess, grad, c, a

    def _qp_step(self, h: FloatArray, g: FloatArray, a: FloatArray, lba: FloatArray, uba: FloatArray,
                 lbx: FloatArray, ubx: FloatArray) -> FloatArray | None:
        """The QP's step (None if qpOASES fails).

        The QP is strictly convex, so a point that satisfies its KKT conditions is its solution: the unconstrained
        minimiser (one linear solve) is tried first, then :func:`few_active_qp` (a handful of active constraints),
        then qpOASES without the position rows, then with them, each kept when the constraints it left out hold.
        """
        free = np.asarray(np.linalg.solve(h, -g), dtype=np.float64)
        if (np.all(np.isfinite(free)) and np.all(free >= lbx) and np.all(free <= ubx)
                and np.all(np.einsum("ij,j->i", a, free) >= lba) and np.all(np.einsum("ij,j->i", a, free) <= uba)):
            self.unconstrained += 1
            return free
        few = few_active_qp(h, g, np.vstack([a, np.eye(len(g))]), np.concatenate([lba, lbx]),
                            np.concatenate([uba, ubx]))
        if few is not None:
            self.few_active += 1
            return few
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
