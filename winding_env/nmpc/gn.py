"""The unconstrained Gauss-Newton step of eq:tc:nmpc, written in position coordinates (banded).

The RTI backend (:mod:`winding_env.nmpc.rti`) linearises the residual of the tracking NMPC at the
shifted previous plan and solves the resulting QP. On most samples of a repetition no constraint
is active, and the QP's solution is the minimiser of its quadratic model alone. This module
builds that minimiser cheaply by exploiting the structure of the problem.

With the inputs ``U = (u_0 .. u_{N-1})`` and the cumulative sums ``s_k = u_0 + ... + u_k`` (so
that the predicted joint positions are ``q_k = q0 + Ts s_k``), the two parts of the residual are
stage-wise in ``s``:

* tracking, ``sqrt(Q) (p(q0 + Ts s_k) - p_ref_k)``, depends on ``s_k`` alone, with Jacobian
  ``Ts Jp(q_k)`` (``Jp`` the TCP position Jacobian);
* input increments, ``sqrt(R) (u_k - u_{k-1}) = sqrt(R) (s_k - 2 s_{k-1} + s_{k-2})``
  (``u_{-1}`` the previous command), depend on three consecutive ``s``.

With pose-aware tracking the nozzle-axis residual ``sqrt(w_axis) z(q_k) x z*_k`` and the posture
residual ``sqrt(w_posture) (q_k - q*_k)`` depend on ``s_k`` alone too; they add
``Ts^2 (Jc^T w_axis Jc + diag(w_posture))`` to the diagonal block of stage ``k`` (``Jc`` the Jacobian
of ``z(q) x z*`` in ``q``) and keep the band.

The Gauss-Newton Hessian in ``s`` is therefore block-pentadiagonal (half-bandwidth ``3 nq - 1``)
and its Cholesky factorisation touches only the band: about 9k multiply-adds for N = 10 instead
of 36k for the dense 60 x 60 system in ``U``, with the Hessian assembled from ``N`` 6 x 6 blocks
instead of the product ``J^T J``. The step is the same as the dense one in exact arithmetic
(Gauss-Newton is invariant under a linear change of variables); the common scale of the
objective cancels and is left out.

:func:`unconstrained_step_function` returns the minimiser ``U*`` in the original coordinates,
whether it satisfies every constraint of the problem (then it is also the QP's solution), and
the relative residual of the banded solve as an accuracy check.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from winding_env.nmpc.problem import Formulation, tcp_position_and_axis_expr, tcp_position_expr

#: Name of the compiled function.
UNCONSTRAINED_STEP = "tracking_nmpc_gn_unconstrained"


def increment_coefficients(horizon: int) -> np.ndarray:
    """``C`` with ``u_k - u_{k-1} = sum_j C[k, j] s_j`` (plus ``-u_{-1}`` for k = 0)."""
    c = np.zeros((horizon, horizon))
    for k in range(horizon):
        c[k, k] = 1.0
        if k >= 1:
            c[k, k - 1] = -2.0
        if k >= 2:
            c[k, k - 2] = 1.0
    return c


def banded_cholesky_solve(h: ca.SX, rhs: ca.SX, bandwidth: int) -> ca.SX:
    """``h^-1 rhs`` for a symmetric positive definite ``h`` that is zero beyond ``bandwidth``.

    An unrolled Cholesky factorisation ``h = L L^T`` restricted to the band (``L`` has the band
    of ``h``), then forward and back substitution.
    """
    n = h.shape[0]
    low: dict[tuple[int, int], ca.SX] = {}
    for j in range(n):
        acc = h[j, j]
        for k in range(max(0, j - bandwidth), j):
            acc = acc - low[j, k] * low[j, k]
        low[j, j] = ca.sqrt(acc)
        for i in range(j + 1, min(n, j + bandwidth + 1)):
            acc = h[i, j]
            for k in range(max(0, i - bandwidth), j):
                acc = acc - low[i, k] * low[j, k]
            low[i, j] = acc / low[j, j]
    y: list[ca.SX] = []
    for i in range(n):
        acc = rhs[i]
        for k in range(max(0, i - bandwidth), i):
            acc = acc - low[i, k] * y[k]
        y.append(acc / low[i, i])
    x: list[ca.SX] = [ca.SX(0)] * n
    for i in reversed(range(n)):
        acc = y[i]
        for k in range(i + 1, min(n, i + bandwidth + 1)):
            acc = acc - low[k, i] * x[k]
        x[i] = acc / low[i, i]
    return ca.vertcat(*x)


def unconstrained_step_function(form: Formulation, dt: float, tcp_offset: tuple[float, float, float]) -> ca.Function:
    """``(u_lin, p) -> (x_unc, inside, residual)``: the Gauss-Newton minimiser from ``u_lin``.

    Args:
        form: The problem (its parameter layout, constraints and bounds are used).
        dt: Sampling time Ts of ``form``, s.
        tcp_offset: TCP offset of ``form``, m.

    Returns:
        A CasADi SX function. ``inside`` is 1 when ``x_unc`` satisfies every constraint and bound
        of ``form`` and the solve is finite and accurate (relative residual at most 1e-9).
    """
    layout = form.layout
    n, nq = layout.horizon, layout.nq
    sl = layout.slices()
    u_lin = ca.SX.sym("u_lin", n * nq)
    p = ca.SX.sym("p", layout.size)
    q0, u_prev = p[sl["q0"]], p[sl["u_prev"]]
    p_ref = ca.reshape(p[sl["p_ref"]], 3, n)
    w_q, w_r = p[sl["w_q"]], p[sl["w_r"]]

    q_sym = ca.SX.sym("q", nq)
    pose_aware = layout.pose_aware
    if pose_aware:
        z_sym = ca.SX.sym("z_ref", 3)
        pos, axis = tcp_position_and_axis_expr(q_sym, tcp_offset)
        tilt = ca.cross(axis, z_sym)
        pose_jac = ca.Function("tcp_position_tilt_and_jacobians", [q_sym, z_sym],
                               [pos, ca.jacobian(pos, q_sym), tilt, ca.jacobian(tilt, q_sym)])
        q_ref = ca.reshape(p[sl["q_ref"]], nq, n)
        z_ref = ca.reshape(p[sl["z_ref"]], 3, n)
        w_axis, w_posture = p[sl["w_axis"]], p[sl["w_posture"]]
    else:
        pos = tcp_position_expr(q_sym, tcp_offset)
        fk_jac = ca.Function("tcp_position_and_jacobian", [q_sym], [pos, ca.jacobian(pos, q_sym)])

    u = ca.reshape(u_lin, nq, n)
    coeff = increment_coefficients(n)
    du = [u[:, 0] - u_prev] + [u[:, k] - u[:, k - 1] for k in range(1, n)]
    hess = ca.SX.zeros(n * nq, n * nq)
    grad = ca.SX.zeros(n * nq)
    s = ca.SX.zeros(nq)
    for k in range(n):
        s = s + u[:, k]
        blk = slice(k * nq, (k + 1) * nq)
        if pose_aware:
            q_k = q0 + dt * s
            p_k, jac_k, c_k, jac_c = pose_jac(q_k, z_ref[:, k])
            e_k, f_k = dt * jac_k, dt * jac_c
            hess[blk, blk] = e_k.T @ ca.diag(w_q) @ e_k + w_axis * (f_k.T @ f_k) + dt**2 * ca.diag(w_posture)
            grad[blk] = e_k.T @ (w_q * (p_k - p_ref[:, k])) + w_axis * (f_k.T @ c_k) \
                + dt * (w_posture * (q_k - q_ref[:, k]))
            continue
        p_k, jac_k = fk_jac(q0 + dt * s)
        e_k = dt * jac_k
        hess[blk, blk] = e_k.T @ ca.diag(w_q) @ e_k
        grad[blk] = e_k.T @ (w_q * (p_k - p_ref[:, k]))
    ctc = coeff.T @ coeff
    for i in range(n):
        bi = slice(i * nq, (i + 1) * nq)
        for j in range(max(0, i - 2), min(n, i + 3)):
            if ctc[i, j] != 0.0:
                bj = slice(j * nq, (j + 1) * nq)
                hess[bi, bj] = hess[bi, bj] + float(ctc[i, j]) * ca.diag(w_r)
        terms = [float(coeff[k, i]) * (w_r * du[k]) for k in range(i, min(n, i + 3)) if coeff[k, i] != 0.0]
        grad[bi] = grad[bi] + sum(terms[1:], terms[0])
    ds = banded_cholesky_solve(hess, -grad, 3 * nq - 1)
    dsm = ca.reshape(ds, nq, n)
    x_unc = u_lin + ca.vertcat(dsm[:, 0], *[dsm[:, k] - dsm[:, k - 1] for k in range(1, n)])

    g_fun = ca.Function("constraints", [form.u, form.p], [form.g])
    g_x = g_fun(x_unc, p)
    inside = ca.logic_and(
        ca.logic_and(ca.mmin(g_x - ca.DM(form.lbg)) >= 0, ca.mmin(ca.DM(form.ubg) - g_x) >= 0),
        ca.logic_and(ca.mmin(x_unc - ca.DM(form.lbx)) >= 0, ca.mmin(ca.DM(form.ubx) - x_unc) >= 0),
    )
    # ca.mmin / ca.mmax skip NaN (C fmin/fmax): the sum catches a non-finite solve.
    finite = ca.fabs(ca.sum1(ds)) < 1e300
    residual = ca.mmax(ca.fabs(hess @ ds + grad)) / (1.0 + ca.mmax(ca.fabs(grad)))
    ok = ca.logic_and(ca.logic_and(inside, finite), residual <= 1e-9)
    return ca.Function(
        UNCONSTRAINED_STEP, [u_lin, p], [x_unc, ok, residual], ["u_lin", "p"], ["x_unc", "inside", "residual"]
    )


__all__ = ["UNCONSTRAINED_STEP", "banded_cholesky_solve", "increment_coefficients", "unconstrained_step_function"]
