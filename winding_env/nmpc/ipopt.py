"""IPOPT backend of the tracking NMPC: the paper's reference solver (interior point, exact Hessian).

IPOPT calls back into CasADi for the NLP's functions (objective, constraints, their gradient and
Jacobian, the Hessian of the Lagrangian). By default CasADi evaluates them in its virtual machine;
with ``ControllerConfig.ipopt_compiled`` they are generated as C, compiled with gcc and cached on
disk (:func:`winding_env.nmpc.codegen.compiled_library`, the rules of the ``rti`` artefacts), and
the ``nlpsol`` is built from the shared object. The generated code performs the virtual machine's
operations in the same order, so both give the same iterates (``tests/test_backends.py`` checks
that the closed-loop trajectories are bit-identical); only the time per evaluation differs.
"""

from __future__ import annotations

import functools
import logging
import os
import sys
import time
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import NDArray

from winding_env.nmpc.codegen import compiled_library, source_fingerprint
from winding_env.nmpc.config import ControllerConfig
from winding_env.nmpc.problem import build_formulation

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)

#: IPOPT return statuses accepted as a successful solve.
IPOPT_OK = frozenset({"Solve_Succeeded", "Solved_To_Acceptable_Level"})


_NAME = "tracking_nmpc"


def _options(max_iter: int, tol: float) -> dict[str, Any]:
    return {
        "print_time": False,
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "ipopt.max_iter": int(max_iter),
        "ipopt.tol": float(tol),
        "ipopt.acceptable_tol": 1e-5,
        "ipopt.warm_start_init_point": "yes",
        "ipopt.mu_init": 1e-4,
    }


def ipopt_fingerprint(horizon: int, dt: float, tcp_offset: tuple[float, float, float],
                      pose_aware: bool = False) -> bytes:
    """What the generated NLP functions depend on: the problem's structure, URDF and source files.

    IPOPT's run-time options (``max_iter``, ``tol``, ...) are not part of the generated code; the
    source of this module is, since it chooses the NLP functions the ``nlpsol`` asks for.
    """
    from winding_env import robot
    from winding_env.nmpc import problem
    from winding_env.robot import symbolic, urdf

    files = [Path(m.__file__) for m in (problem, sys.modules[__name__], urdf, symbolic)]  # type: ignore[arg-type]
    structure: tuple[object, ...] = (int(horizon), float(dt), tuple(float(v) for v in tcp_offset))
    if pose_aware:  # the paper's problem keeps its key
        structure += ("pose_aware",)
    return source_fingerprint(
        "ipopt nlp functions",
        repr(structure),
        robot.URDF_PATH.read_bytes(),
        *(f.read_bytes() for f in files),
    )


def _generate_nlp_source(solver: ca.Function, stem: str, workdir: Path) -> Path:
    """Write the C code of ``solver``'s NLP functions (what ``generate_dependencies`` writes) into ``workdir``."""
    gen = ca.CodeGenerator(f"{stem}.c", {"with_header": False})
    gen.add(solver.oracle())
    for name in solver.get_function():
        gen.add(solver.get_function(name))
    # CodeGenerator.generate writes into a directory given with a trailing separator.
    gen.generate(str(workdir) + os.sep)
    return workdir / f"{stem}.c"


@functools.lru_cache(maxsize=8)
def build_ipopt_solver(horizon: int, dt: float, tcp_offset: tuple[float, float, float], max_iter: int,
                       tol: float, compiled: bool = False, pose_aware: bool = False) -> ca.Function:
    """The IPOPT ``nlpsol`` of eq:tc:nmpc (built once per structure and process).

    Args:
        horizon: N.
        dt: Sampling time, s.
        tcp_offset: TCP position in the flange frame, m.
        max_iter: IPOPT iteration cap.
        tol: IPOPT convergence tolerance.
        compiled: Evaluate the NLP functions in compiled C (cached on disk) instead of CasADi's
            virtual machine; falls back on the virtual machine, with a warning, without a C compiler.
        pose_aware: Solve the pose-aware problem (:mod:`winding_env.nmpc.problem`).
    """
    opts = _options(max_iter, tol)
    if compiled:
        stem = f"tracking_nmpc_ipopt_pose_n{horizon}" if pose_aware else f"tracking_nmpc_ipopt_n{horizon}"
        solver: ca.Function | None = compiled_library(
            lambda workdir: _generate_nlp_source(
                build_ipopt_solver(horizon, dt, tcp_offset, max_iter, tol, pose_aware=pose_aware), stem, workdir),
            lambda lib: ca.nlpsol(_NAME, "ipopt", lib, opts),
            stem,
            ipopt_fingerprint(horizon, dt, tcp_offset, pose_aware),
        )
        if solver is not None:
            logger.debug("loaded compiled IPOPT tracking NMPC (N=%d, pose_aware=%s)", horizon, pose_aware)
            return solver
    form = build_formulation(horizon, dt, tcp_offset, pose_aware)
    nlp = {"x": form.u, "p": form.p, "f": form.f, "g": form.g}
    solver = ca.nlpsol(_NAME, "ipopt", nlp, opts)
    logger.debug("built IPOPT tracking NMPC (N=%d, %d constraints)", horizon, form.lbg.size)
    return solver


class IpoptBackend:
    """Full NLP solve per sample, warm-started from the shifted plan and the last multipliers.

    Args:
        config: Problem structure; ``max_iter``, ``tol`` and ``ipopt_compiled`` are IPOPT's.
    """

    name = "ipopt"

    def __init__(self, config: ControllerConfig) -> None:
        self._form = build_formulation(config.horizon, config.dt, config.tcp_offset, config.pose_aware)
        self._solver = build_ipopt_solver(
            config.horizon, config.dt, config.tcp_offset, config.max_iter, config.tol, config.ipopt_compiled,
            config.pose_aware,
        )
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
