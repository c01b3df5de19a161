"""Configuration of the tracking NMPC: its structure and solver options, everything but the weights.

It sits below both the :class:`~winding_env.nmpc.controller.TrackingNMPC` facade and the solver
backends (:mod:`.ipopt`, :mod:`.rti`), which all read it; it imports none of them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Names of the solver backends (``winding_env.nmpc.BACKENDS`` maps them to their classes).
SOLVERS: tuple[str, ...] = ("rti", "ipopt")


@dataclass(frozen=True)
class ControllerConfig:
    """Structure of the tracking NMPC (everything but the weights).

    Attributes:
        horizon: Prediction horizon N.
        dt: Sampling time Ts, s.
        tcp_offset: TCP position in the flange frame, m.
        solver: Backend name, one of :data:`SOLVERS`: ``"rti"`` (fast, default) or
            ``"ipopt"`` (the paper's).
        max_iter: IPOPT iteration cap per solve.
        tol: IPOPT convergence tolerance (on the scaled problem).
        ipopt_compiled: ``ipopt``: evaluate the NLP functions (objective, constraints, gradient,
            Jacobian, Lagrangian Hessian) in C compiled with gcc and cached on disk, instead of
            CasADi's virtual machine. Same iterates, less time per evaluation.
        gn_iterations: ``rti``: most Gauss-Newton SQP steps per sample.
        gn_step_tol: ``rti``: a further step is taken only while the last one changed some input
            by more than this, rad/s.
        qp_max_iter: ``rti``: cap on qpOASES working-set changes per QP.
        max_solve_time: ``rti``: cap on qpOASES CPU time per QP, s.
        kkt_tol: ``rti``: largest relative KKT residual of an accepted QP answer.
    """

    horizon: int = 10
    dt: float = 0.008
    tcp_offset: tuple[float, float, float] = (0.0, 0.0, 0.10)
    solver: str = "rti"
    max_iter: int = 100
    tol: float = 1e-8
    ipopt_compiled: bool = False
    gn_iterations: int = 2
    gn_step_tol: float = 1e-4
    qp_max_iter: int = 500
    max_solve_time: float = 0.005
    kkt_tol: float = 1e-6

    def __post_init__(self) -> None:
        if int(self.horizon) != self.horizon or self.horizon < 1:
            raise ValueError(f"horizon must be a positive integer, got {self.horizon}")
        if not (np.isfinite(self.dt) and self.dt > 0.0):
            raise ValueError(f"dt must be positive, got {self.dt}")
        if self.solver not in SOLVERS:
            raise ValueError(f"unknown NMPC solver {self.solver!r}; available: {', '.join(map(repr, SOLVERS))}")
        if not isinstance(self.ipopt_compiled, bool):
            raise ValueError(f"ipopt_compiled must be True or False, got {self.ipopt_compiled!r}")
        for name in ("max_iter", "gn_iterations", "qp_max_iter"):
            value = getattr(self, name)
            if int(value) != value or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value}")
        if not (np.isfinite(self.max_solve_time) and self.max_solve_time > 0.0):
            raise ValueError(f"max_solve_time must be positive, got {self.max_solve_time}")
        if not (np.isfinite(self.gn_step_tol) and self.gn_step_tol >= 0.0):
            raise ValueError(f"gn_step_tol must be >= 0, got {self.gn_step_tol}")
        if not (np.isfinite(self.kkt_tol) and self.kkt_tol > 0.0):
            raise ValueError(f"kkt_tol must be positive, got {self.kkt_tol}")
