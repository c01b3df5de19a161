"""The banded unconstrained Gauss-Newton step against the dense QP data it replaces."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import winding_env.robot
from winding_env.nmpc import ControllerConfig
from winding_env.nmpc.gn import banded_cholesky_solve, increment_coefficients, unconstrained_step_function
from winding_env.nmpc.problem import build_formulation, tcp_position_expr
from winding_env.nmpc.rti import _qp_functions


def test_banded_cholesky_solves_a_banded_spd_system():
    rng = np.random.default_rng(3)
    n, b = 12, 3
    a = rng.standard_normal((n, n))
    a = np.triu(np.tril(a, b), -b)
    h = a @ a.T + n * np.eye(n)  # bandwidth 2b, positive definite
    rhs = rng.standard_normal(n)
    hs, rs = ca.SX.sym("h", n, n), ca.SX.sym("r", n)
    f = ca.Function("f", [hs, rs], [banded_cholesky_solve(hs, rs, 2 * b)])
    x = np.array(f(h, rhs)).ravel()
    np.testing.assert_allclose(x, np.linalg.solve(h, rhs), rtol=1e-12, atol=1e-12)


def test_increment_coefficients_are_second_differences():
    c = increment_coefficients(4)
    s = np.array([1.0, 3.0, 6.0, 10.0])  # cumulative sums of u = 1, 2, 3, 4
    np.testing.assert_allclose(c @ s, [1.0, 1.0, 1.0, 1.0])  # u_k - u_{k-1} with u_{-1} = 0


_Q = ca.SX.sym("q", 6)
_TCP = ca.Function("tcp", [_Q], [tcp_position_expr(_Q, ControllerConfig().tcp_offset)])


@pytest.fixture(scope="module", params=[False, True], ids=["paper", "pose_aware"])
def functions(request):
    cfg = ControllerConfig()
    form = build_formulation(cfg.horizon, cfg.dt, cfg.tcp_offset, request.param)
    qp_data = _qp_functions(form, cfg.dt, cfg.tcp_offset)[0]
    return form, qp_data, unconstrained_step_function(form, cfg.dt, cfg.tcp_offset)


def _random_problem(form, rng, w_q_decades, w_r_decades):
    """A random problem; with the pose terms, planned joints 0.05 rad off and both weights in 1e-3 .. 1e2."""
    sl = form.layout.slices()
    p = np.zeros(form.layout.size)
    p[sl["q0"]] = np.array([0.3, -1.4, 1.6, -1.7, -1.5, 0.2]) + 0.05 * rng.standard_normal(6)
    p[sl["u_prev"]] = 0.02 * rng.standard_normal(6)
    u = 0.02 * rng.standard_normal(60)
    # the reference: the TCP along the predicted positions q0 + Ts cumsum(u), 1 mm off
    q_pred = p[sl["q0"]] + ControllerConfig().dt * np.cumsum(u.reshape(10, 6), axis=0)
    p_pred = [np.array(_TCP(q)).ravel() for q in q_pred]
    p[sl["p_ref"]] = np.concatenate(p_pred) + 1e-3 * rng.standard_normal(30)
    p[sl["w_q"]] = 10.0 ** rng.uniform(*w_q_decades, 3)
    p[sl["w_r"]] = 10.0 ** rng.uniform(*w_r_decades, 6)
    p[sl["M"]] = np.eye(6).ravel()
    if form.layout.pose_aware:
        q_plan = q_pred + 0.05 * rng.standard_normal(q_pred.shape)
        p[sl["q_ref"]] = q_plan.ravel()  # column-major per sample: one sample's joints after the other's
        p[sl["z_ref"]] = np.concatenate([winding_env.robot.flange_pose(q)[:3, 2] for q in q_plan])
        p[sl["w_axis"]] = 10.0 ** rng.uniform(-3, 2)
        p[sl["w_posture"]] = 10.0 ** rng.uniform(-3, 2, 6)
    return p, u


@pytest.mark.parametrize("w_q_decades, w_r_decades", [((0, 1), (-1, 0)), ((1, 3), (-3, -1)), ((0, 6), (-6, 0))])
def test_unconstrained_step_equals_the_dense_gauss_newton_step(functions, w_q_decades, w_r_decades):
    form, qp_data, unc = functions
    rng = np.random.default_rng(7)
    for _ in range(3):
        p, u = _random_problem(form, rng, w_q_decades, w_r_decades)
        h, g = (np.array(v) for v in qp_data(u, p)[:2])
        g = g.ravel()
        dense = np.linalg.solve(h, -g)
        x, _, residual = unc(u, p)
        x = np.array(x).ravel()
        # the same step: a backward error at round-off level in the dense system, and a forward
        # difference bounded by round-off times the condition number (up to 1e9 at 12 decades)
        assert np.abs(h @ x + g).max() / (1.0 + np.abs(g).max()) <= 1e-12
        assert np.abs(x - dense).max() <= 1e-14 * np.linalg.cond(h) * np.abs(dense).max()
        assert float(residual) <= 1e-9


def test_inside_flags_a_violated_velocity_bound(functions):
    form, _, unc = functions
    rng = np.random.default_rng(1)
    p, u = _random_problem(form, rng, (0, 1), (-1, 0))
    assert float(unc(u, p)[1]) == 1.0
    sl = form.layout.slices()
    p[sl["p_ref"]] += np.tile([0.5, 0.0, 0.0], 10)  # half a metre off: the minimiser needs huge speeds
    assert float(unc(u, p)[1]) == 0.0
