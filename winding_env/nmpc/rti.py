"""Fast backend of the tracking NMPC: Gauss-Newton SQP real-time iteration with qpOASES.

eq:tc:nmpc is a nonlinear least-squares problem in ``U`` (60 variables) with *linear*
constraints only, so each sample takes Gauss-Newton SQP steps from the shifted previous plan (a
second step, up to ``gn_iterations`` in all, only while the last step moved some input by more
than ``gn_step_tol``): linearise the residual ``r(U)`` (``f = r^T r``) at the current iterate
``U_i`` and solve the dense convex QP::

    min_U  1/2 U^T J^T J U + (J^T r(U_i) - J^T J U_i)^T U
    s.t.   lbg <= A U + g0 <= ubg,   -qd_max <= U <= qd_max

with ``J = dr/dU(U_i)``; ``A`` and ``g0`` describe the same position and torque constraints as
the IPOPT backend, exactly (they are linear). A fixed point of the iteration is a KKT point of
the NLP, i.e. the same minimiser; warm-started from the shifted plan the residual of the first
step is already within the tolerance of the reference solver on non-chaotic closed loops (see
``scripts/solver_bench.py``).

Implementation:

* the QP data ``(H, g, A, lba, uba)`` and a KKT check are CasADi SX functions compiled to C
  (:mod:`winding_env.nmpc.codegen`, cached on disk);
* the QP is solved by qpOASES (dense, ``hessian_type="posdef"``) with a cap on working-set
  changes (``qp_max_iter``) and on CPU time (``max_solve_time``);
* data, QP and check form one CasADi function evaluated through ``Function.buffer`` on
  preallocated NumPy arrays (no per-call allocation);
* a QP solve is accepted when the returned point satisfies the QP's KKT conditions (stationarity,
  primal feasibility and complementarity, relative tolerance ``kkt_tol``); otherwise, or when the
  answer is not finite, the controller falls back on the shifted previous plan like the IPOPT path;
* most samples of a well-tuned repetition have no active constraint: every Gauss-Newton step
  first computes the unconstrained minimiser of the QP's model in position coordinates, where
  the Hessian is banded (:mod:`winding_env.nmpc.gn`, compiled). When that point satisfies every
  constraint it is the QP's solution and is taken as it is (accepted by its own solve residual);
  only otherwise are the dense QP data built and qpOASES called (the banded step compiles to
  about 17k instructions, the dense QP data to 84k: ``Function.n_instructions``);
* when every Gauss-Newton step of a sample takes the unconstrained minimiser, the backend calls that
  compiled function directly on buffers of its own instead of evaluating the step function's graph around
  it (:meth:`RtiBackend._unconstrained_steps`: the same values; the step function runs from the start
  whenever some step needs the QP, so qpOASES sees the same calls);
* qpOASES hot-starts from its own previous active set. To make a repetition depend only on its
  weights, :meth:`RtiBackend.reset` instantiates a fresh QP solver and cold-starts it on a fixed
  dummy problem (a few milliseconds, outside the timed solves; it also silences qpOASES' banner).
"""

from __future__ import annotations

import functools
import logging
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from winding_env.nmpc.codegen import compiled_function, source_fingerprint
from winding_env.nmpc.config import ControllerConfig
from winding_env.nmpc.gn import UNCONSTRAINED_STEP, unconstrained_step_function
from winding_env.nmpc.problem import Formulation, build_formulation
from winding_env.quiet import quiet_stdout

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class _RtiFunctions:
    qp_data: ca.Function
    kkt: ca.Function
    unconstrained: ca.Function
    form: Formulation


def _kkt_expr(form: Formulation, n_x: int, n_a: int, a_sparsity: ca.Sparsity) -> ca.Function:
    """Relative KKT residual of a QP point (max of stationarity, infeasibility, complementarity)."""
    x = ca.SX.sym("x", n_x)
    lam_x = ca.SX.sym("lam_x", n_x)
    lam_a = ca.SX.sym("lam_a", n_a)
    h = ca.SX.sym("H", n_x, n_x)
    g = ca.SX.sym("g", n_x)
    a = ca.SX.sym("A", a_sparsity)
    lba = ca.SX.sym("lba", n_a)
    uba = ca.SX.sym("uba", n_a)
    lbx, ubx = ca.DM(form.lbx), ca.DM(form.ubx)
    ax = a @ x
    hx = h @ x
    grad_scale = 1.0 + ca.mmax(ca.fabs(g)) + ca.mmax(ca.fabs(hx))
    stationarity = ca.mmax(ca.fabs(hx + g + a.T @ lam_a + lam_x)) / grad_scale
    infeasibility = ca.mmax(
        ca.vertcat(
            ca.fmax(lba - ax, 0) / (1.0 + ca.fabs(lba)),
            ca.fmax(ax - uba, 0) / (1.0 + ca.fabs(uba)),
            ca.fmax(lbx - x, 0) / (1.0 + ca.fabs(lbx)),
            ca.fmax(x - ubx, 0) / (1.0 + ca.fabs(ubx)),
        )
    )
    # CasADi's sign convention: lam < 0 at an active lower bound, lam > 0 at an active upper bound.
    slack = ca.vertcat(
        ca.fmax(-lam_a, 0) * ca.fmax(ax - lba, 0) + ca.fmax(lam_a, 0) * ca.fmax(uba - ax, 0),
        ca.fmax(-lam_x, 0) * ca.fmax(x - lbx, 0) + ca.fmax(lam_x, 0) * ca.fmax(ubx - x, 0),
    )
    complementarity = ca.mmax(slack) / grad_scale
    metric = ca.fmax(stationarity, ca.fmax(infeasibility, complementarity))
    return ca.Function(_KKT, [x, lam_x, lam_a, h, g, a, lba, uba], [metric])


def _qp_functions(form: Formulation, dt: float, tcp_offset: tuple[float, float, float]) -> list[ca.Function]:
    """The SX functions compiled by :func:`build_rti_functions`."""
    u, p = form.u, form.p
    u_lin = ca.SX.sym("u_lin", u.numel())
    r_lin = ca.substitute(form.residual, u, u_lin)
    jac = ca.jacobian(r_lin, u_lin)
    hess = ca.densify(jac.T @ jac)
    grad = jac.T @ r_lin - hess @ u_lin
    a_mat = ca.jacobian(form.g, u)  # g is linear in u: g = A u + g0
    g0 = ca.substitute(form.g, u, ca.DM.zeros(u.numel()))
    lba = ca.DM(form.lbg) - g0
    uba = ca.DM(form.ubg) - g0
    qp_data = ca.Function(
        _QP_DATA, [u_lin, p], [hess, grad, a_mat, lba, uba], ["u_lin", "p"], ["H", "g", "A", "lba", "uba"]
    )
    kkt = _kkt_expr(form, u.numel(), form.lbg.size, a_mat.sparsity())
    return [qp_data, kkt, unconstrained_step_function(form, dt, tcp_offset)]


_QP_DATA = "tracking_nmpc_qp_data"
_KKT = "tracking_nmpc_kkt"


def _fingerprint(horizon: int, dt: float, tcp_offset: tuple[float, float, float], pose_aware: bool = False) -> bytes:
    from winding_env import robot
    from winding_env.nmpc import gn, problem
    from winding_env.robot import symbolic, urdf

    files = [Path(m.__file__) for m in (problem, gn, sys.modules[__name__], urdf, symbolic)]  # type: ignore[arg-type]
    structure: tuple[object, ...] = (horizon, float(dt), tuple(float(v) for v in tcp_offset))
    if pose_aware:  # the paper's problem keeps its key
        structure += ("pose_aware",)
    return source_fingerprint(
        repr(structure),
        robot.URDF_PATH.read_bytes(),
        *(f.read_bytes() for f in files),
    )


def artefact_stem(horizon: int, pose_aware: bool = False) -> str:
    """File-name stem of the compiled RTI functions (its own per problem, so that pruning keeps both)."""
    return f"tracking_nmpc_rti_pose_n{horizon}" if pose_aware else f"tracking_nmpc_rti_n{horizon}"


@functools.lru_cache(maxsize=8)
def build_rti_functions(horizon: int, dt: float, tcp_offset: tuple[float, float, float],
                        pose_aware: bool = False) -> _RtiFunctions:
    """Compiled QP data and KKT check (built once per structure and process, cached on disk)."""
    form = build_formulation(horizon, dt, tcp_offset, pose_aware)
    compiled = compiled_function(
        lambda: _qp_functions(form, dt, tcp_offset),
        [_QP_DATA, _KKT, UNCONSTRAINED_STEP],
        artefact_stem(horizon, pose_aware),
        _fingerprint(horizon, dt, tcp_offset, pose_aware),
    )
    logger.debug("loaded RTI tracking NMPC data (N=%d, pose_aware=%s)", horizon, pose_aware)
    return _RtiFunctions(
        qp_data=compiled[_QP_DATA], kkt=compiled[_KKT], unconstrained=compiled[UNCONSTRAINED_STEP], form=form
    )


def _step_function(funcs: _RtiFunctions, config: ControllerConfig) -> ca.Function:
    """One sample: ``gn_iterations`` GN-SQP steps from ``U0``; outputs x, multipliers and the KKT residual."""
    form = funcs.form
    n_x, n_a = form.lbx.size, form.lbg.size
    h_sp = funcs.qp_data.sparsity_out(0)
    a_sp = funcs.qp_data.sparsity_out(2)
    opts: dict[str, Any] = {
        "printLevel": "none",
        "hessian_type": "posdef",
        "nWSR": int(config.qp_max_iter),
        "CPUtime": float(config.max_solve_time),
        "error_on_fail": False,
    }
    with quiet_stdout():
        qp = ca.conic("tracking_nmpc_qp", "qpoases", {"h": h_sp, "a": a_sp}, opts)
    # Two branches with one signature: 0 takes the unconstrained minimiser, 1 solves the QP.
    u0 = ca.MX.sym("u0", n_x)
    p = ca.MX.sym("p", form.layout.size)
    lam_x = ca.MX.sym("lam_x0", n_x)
    lam_a = ca.MX.sym("lam_a0", n_a)
    x_unc = ca.MX.sym("x_unc", n_x)
    residual = ca.MX.sym("residual")
    b_in = [u0, p, lam_x, lam_a, x_unc, residual]
    h, g, a, lba, uba = funcs.qp_data(u0, p)
    sol = qp(h=h, g=g, a=a, lba=lba, uba=uba, lbx=form.lbx, ubx=form.ubx, x0=u0, lam_x0=lam_x, lam_a0=lam_a)
    metric = funcs.kkt(sol["x"], sol["lam_x"], sol["lam_a"], h, g, a, lba, uba)
    qp_branch = ca.Function("qp_branch", b_in, [sol["x"], sol["lam_x"], sol["lam_a"], metric])
    unc_branch = ca.Function("unconstrained_branch", b_in, [x_unc, ca.MX.zeros(n_x), ca.MX.zeros(n_a), residual])
    branch = ca.Function.conditional("qp_or_unconstrained", [unc_branch], qp_branch)

    # One Gauss-Newton step, and a pass-through with the same signature for skipped iterations.
    force_qp = ca.MX.sym("force_qp")
    metric_in = ca.MX.sym("metric_in")
    step_in = [u0, p, lam_x, lam_a, force_qp, metric_in]
    x_min, inside, res = funcs.unconstrained(u0, p)
    use_qp = ca.fmax(1 - inside, force_qp)
    x, lx, la, metric = branch(use_qp, u0, p, lam_x, lam_a, x_min, res)
    gn_step = ca.Function("gn_step", step_in, [x, lx, la, metric, ca.mmax(ca.fabs(x - u0))])
    gn_skip = ca.Function("gn_skip", step_in, [u0, lam_x, lam_a, metric_in, ca.MX(0)])
    gn_maybe = ca.Function.conditional("gn_step_if_needed", [gn_skip], gn_step)

    x, lx, la, metric, step = gn_step(u0, p, lam_x, lam_a, force_qp, 0)
    for _ in range(config.gn_iterations - 1):
        again = ca.fmax(step > config.gn_step_tol, force_qp)  # force_qp: the warm-up runs every QP instance
        x, lx, la, metric, step = gn_maybe(again, x, p, lx, la, force_qp, metric)
    return ca.Function("tracking_nmpc_rti_step", [u0, p, lam_x, lam_a, force_qp], [x, lx, la, metric])


class RtiBackend:
    """Gauss-Newton real-time iteration with a dense qpOASES QP per step.

    Args:
        config: Problem structure and the options ``gn_iterations``, ``qp_max_iter``,
            ``max_solve_time`` and ``kkt_tol``.
    """

    name = "rti"

    def __init__(self, config: ControllerConfig) -> None:
        self.config = config
        self._funcs = build_rti_functions(config.horizon, config.dt, config.tcp_offset, config.pose_aware)
        form = self._funcs.form
        n_x, n_a = form.lbx.size, form.lbg.size
        self._in = [np.zeros(n_x), np.zeros(form.layout.size), np.zeros(n_x), np.zeros(n_a), np.zeros(1)]
        # A well-posed dummy problem (unit weights, M = I) used to instantiate the QP solver in reset.
        self._dummy_params = np.zeros(form.layout.size)
        sl = form.layout.slices()
        self._dummy_params[sl["w_q"]] = 1.0
        self._dummy_params[sl["w_r"]] = 1.0
        self._dummy_params[sl["M"]] = np.eye(form.layout.nq).reshape(-1)
        self._out = [np.zeros(n_x), np.zeros(n_x), np.zeros(n_a), np.zeros(1)]
        self._template = _shared_step_function(self._funcs, config)
        # The unconstrained minimiser alone, on its own buffer (the step function's first branch; see solve).
        self._unc_u, self._unc_x = np.zeros(n_x), np.zeros(n_x)
        self._unc_inside, self._unc_res = np.zeros(1), np.zeros(1)
        unc_buffer, self._unc_eval = self._funcs.unconstrained.buffer()
        for i, arr in enumerate((self._unc_u, self._in[1])):
            unc_buffer.set_arg(i, memoryview(arr))  # type: ignore[call-arg,arg-type]  # stub wants a size
        for i, arr in enumerate((self._unc_x, self._unc_inside, self._unc_res)):
            unc_buffer.set_res(i, memoryview(arr))  # type: ignore[call-arg,arg-type]  # stub wants a size
        self._unc_buffer = unc_buffer
        self.reset()

    @property
    def function(self) -> ca.Function:
        """The CasADi step function (shared by every backend with the same configuration)."""
        return self._template

    def reset(self) -> None:
        """Fresh QP solver (no hot start from a previous repetition) and zero multipliers."""
        self._step = _step_function(self._funcs, self.config)
        self._buffer, self._eval = self._step.buffer()
        for i, arr in enumerate(self._in):
            self._buffer.set_arg(i, memoryview(arr))  # type: ignore[call-arg,arg-type]  # stub wants a size
        for i, arr in enumerate(self._out):
            self._buffer.set_res(i, memoryview(arr))  # type: ignore[call-arg,arg-type]  # stub wants a size
        # Instantiate qpOASES now (its cold start takes milliseconds and prints a banner), on the
        # dummy problem, so that every repetition starts from the same solver state.
        self._in[0][:] = 0.0
        self._in[1][:] = self._dummy_params
        self._in[4][0] = 1.0
        with quiet_stdout():
            self._eval()
        for arr in self._in[2:]:
            arr[:] = 0.0

    def solve(self, x0: FloatArray, params: FloatArray) -> tuple[bool, FloatArray, float, str]:
        """One RTI step from ``x0``; returns (success, x, wall time in s, status)."""
        u_in, p_in = self._in[0], self._in[1]
        x_out, lx_out, la_out, metric = self._out
        u_in[:] = x0
        p_in[:] = params
        x_out.fill(np.nan)
        metric.fill(np.nan)
        start = time.perf_counter()
        # qpOASES rejects NaN bounds (and CasADi dumps them); np.add.reduce: ndarray.sum without its wrapper
        if not math.isfinite(np.add.reduce(params) + np.add.reduce(x0)):
            return False, x0, time.perf_counter() - start, "non-finite input"
        try:
            if not self._unconstrained_steps():
                self._eval()
        except RuntimeError as exc:  # CasADi raises on evaluation errors
            logger.debug("RTI solve raised %s", exc)
            return False, x0, time.perf_counter() - start, "exception"
        elapsed = time.perf_counter() - start
        kkt = float(metric[0])
        ok = kkt <= self.config.kkt_tol and bool(np.isfinite(x_out).all())
        if ok:
            self._in[2][:] = lx_out
            self._in[3][:] = la_out
            return True, x_out.copy(), elapsed, "ok"
        return False, x0, elapsed, f"kkt residual {kkt:.3g}"

    def compiled_step_parts(self) -> tuple[object, ...]:
        """What the compiled control step (``control_step.c``) reads and writes of this backend.

        The input buffers, the outputs, the unconstrained minimiser's buffers and its evaluation, and the options of
        :meth:`_unconstrained_steps`: the compiled step is that method and :meth:`solve`'s success branch.
        """
        u_in, p_in, lx_in, la_in, force_qp = self._in
        x_out, lx_out, la_out, metric = self._out
        return (u_in, p_in, lx_in, la_in, force_qp, x_out, lx_out, la_out, metric, self._unc_u, self._unc_x,
                self._unc_inside, self._unc_res, self._unc_eval, int(self.config.gn_iterations),
                float(self.config.gn_step_tol), float(self.config.kkt_tol))

    def _unconstrained_steps(self) -> bool:
        """The step function's outputs when each of its Gauss-Newton steps takes the unconstrained minimiser.

        The step function (``_step_function``) evaluates the compiled unconstrained minimiser and, when it
        satisfies every constraint, passes it through with zero multipliers and its solve residual as the
        metric; a further step is taken while the last one moved some input by more than ``gn_step_tol``.
        Here the same compiled function is called directly, without the step function's graph around it:
        the same values (max of absolute differences and comparisons are exact). When some step would need
        the QP (or gives a non-finite point), nothing is written and False is returned: the step function
        is then evaluated from the start, the QP solver seeing the same calls as ever.
        """
        if self._in[4][0] != 0.0:
            return False
        u, x, inside, res = self._unc_u, self._unc_x, self._unc_inside, self._unc_res
        u[:] = self._in[0]
        iterations, tol = self.config.gn_iterations, self.config.gn_step_tol
        for i in range(iterations):
            self._unc_eval()
            if inside[0] != 1.0 or not math.isfinite(np.add.reduce(x)):
                return False
            if i + 1 == iterations:
                break
            diff = np.subtract(x, u, out=u)
            if not float(np.maximum.reduce(np.abs(diff, out=diff))) > tol:
                break
            u[:] = x
        x_out, lx_out, la_out, metric = self._out
        x_out[:] = x
        lx_out.fill(0.0)
        la_out.fill(0.0)
        metric[0] = res[0]
        return True


@functools.lru_cache(maxsize=8)
def _shared_step_function(funcs: _RtiFunctions, config: ControllerConfig) -> ca.Function:
    return _step_function(funcs, config)
