"""IPOPT backend of the tracking NMPC: the paper's reference solver (interior point, exact Hessian)."""

from __future__ import annotations

import functools
import logging
import time
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from winding_env.nmpc.config import ControllerConfig
from winding_env.nmpc.problem import build_formulation

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)

#: IPOPT return statuses accepted as a successful solve.
IPOPT_OK = frozenset({"Solve_Succeeded", "Solved_To_Acceptable_Level"})


@functools.lru_cache(maxsize=8)
def build_ipopt_solver(horizon: int, dt: float, tcp_offset: tuple[float, float, float], max_iter: int,
                       tol: float) -> ca.Function:
    """The IPOPT ``nlpsol`` of eq:tc:nmpc (built once per structure and process)."""
    form = build_formulation(horizon, dt, tcp_offset)
    nlp = {"x": form.u, "p": form.p, "f": form.f, "g": form.g}
    opts: dict[str, Any] = {
        "print_time": False,
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "ipopt.max_iter": int(max_iter),
        "ipopt.tol": float(tol),
        "ipopt.acceptable_tol": 1e-5,
        "ipopt.warm_start_init_point": "yes",
        "ipopt.mu_init": 1e-4,
    }
    solver = ca.nlpsol("tracking_nmpc", "ipopt", nlp, opts)
    logger.debug("built IPOPT tracking NMPC (N=%d, %d constraints)", horizon, form.lbg.size)
    return solver


class IpoptBackend:
    """Full NLP solve per sample, warm-started from the shifted plan and the last multipliers.

    Args:
        config: Problem structure; ``max_iter`` and ``tol`` are IPOPT's.
    """

    name = "ipopt"

    def __init__(self, config: ControllerConfig) -> None:
        self._form = build_formulation(config.horizon, config.dt, config.tcp_offset)
        self._solver = build_ipopt_solver(config.horizon, config.dt, config.tcp_offset, config.max_iter, config.tol)
        self.reset()

    @property
    def function(self) -> ca.Function:
        """The CasADi ``nlpsol`` (shared by every backend with the same structure)."""
        return self._solver

    def reset(self) -> None:
        """Forget the multipliers of the warm start."""
        self._lam_x = np.zeros(self._form.lbx.size)
        self._lam_g = np.zeros(self._form.lbg.size)

    def solve(self, x0: FloatArray, params: FloatArray) -> tuple[bool, FloatArray, float, str]:
        """Solve from the initial guess ``x0``; returns (success, x, wall time in s, status)."""
        form = self._form
        start = time.perf_counter()
        try:
            sol = self._solver(
                x0=x0, p=params, lbx=form.lbx, ubx=form.ubx, lbg=form.lbg, ubg=form.ubg,
                lam_x0=self._lam_x, lam_g0=self._lam_g,
            )
            status = str(self._solver.stats().get("return_status", ""))
            x = np.asarray(sol["x"]).reshape(-1)
            ok = status in IPOPT_OK and bool(np.all(np.isfinite(x)))
        except RuntimeError as exc:  # CasADi raises on evaluation errors
            logger.debug("IPOPT solve raised %s", exc)
            ok, x, status = False, x0, "exception"
        elapsed = time.perf_counter() - start
        if ok:
            self._lam_x = np.asarray(sol["lam_x"]).reshape(-1)
            self._lam_g = np.asarray(sol["lam_g"]).reshape(-1)
        return ok, x, elapsed, status
