"""Configuration of the tracking NMPC: its structure and solver options, everything but the weights.

It sits below both the :class:`~winding_env.nmpc.controller.TrackingNMPC` facade and the solver
backends (:mod:`.ipopt`, :mod:`.rti`), which all read it; it imports none of them: the table of
backends, :data:`BACKEND_TABLE`, names each backend's class by its module and imports it on first
use (:meth:`BackendSpec.load`).
"""

from __future__ import annotations

import importlib
import math
import numbers
from dataclasses import dataclass


@dataclass(frozen=True)
class BackendSpec:
    """One solver backend: a row of :data:`BACKEND_TABLE`.

    Attributes:
        name: The value of ``ControllerConfig.solver`` that selects it.
        module: Module of its class (imported by :meth:`load`).
        class_name: Its class, with the ``Backend`` protocol of :mod:`winding_env.nmpc.controller`.
        options: The :class:`ControllerConfig` fields only this backend reads (besides the
            problem's structure: ``horizon``, ``dt``, ``tcp_offset``, ``pose_aware``).
        summary: One line for tables and ``--help`` texts.
    """

    name: str
    module: str
    class_name: str
    options: tuple[str, ...]
    summary: str

    def load(self) -> type:
        """The backend's class."""
        cls: type = getattr(importlib.import_module(self.module), self.class_name)
        return cls


#: The solver backends, one row each; the default first.
BACKEND_TABLE: tuple[BackendSpec, ...] = (
    BackendSpec("rti", "winding_env.nmpc.rti", "RtiBackend",
                ("gn_iterations", "gn_step_tol", "qp_max_iter", "max_solve_time", "kkt_tol"),
                "Gauss-Newton real-time iteration (banded step, qpOASES when a constraint is active), compiled C"),
    BackendSpec("ipopt", "winding_env.nmpc.ipopt", "IpoptBackend", ("max_iter", "tol", "ipopt_compiled"),
                "the paper's solver: a full interior-point NLP solve per sample"),
)

#: Names of the solver backends, from :data:`BACKEND_TABLE`.
SOLVERS: tuple[str, ...] = tuple(spec.name for spec in BACKEND_TABLE)

#: The :class:`ControllerConfig` fields that define the problem (every backend reads them).
STRUCTURE_FIELDS: tuple[str, ...] = ("horizon", "dt", "tcp_offset", "pose_aware", "solver")


def backend_spec(name: str) -> BackendSpec:
    """The row of :data:`BACKEND_TABLE` called ``name``.

    Raises:
        ValueError: For an unknown name, listing the known ones.
    """
    for spec in BACKEND_TABLE:
        if spec.name == name:
            return spec
    raise ValueError(f"unknown NMPC solver {name!r}; available: {', '.join(map(repr, SOLVERS))}")


@dataclass(frozen=True)
class ControllerConfig:
    """Structure of the tracking NMPC (everything but the weights).

    Attributes:
        horizon: Prediction horizon N.
        dt: Sampling time Ts, s.
        tcp_offset: TCP position in the flange frame, m.
        solver: Backend name, one of :data:`SOLVERS`: ``"rti"`` (fast, default) or
            ``"ipopt"`` (the paper's).
        pose_aware: Add the nozzle-axis and posture terms to the problem
            (:mod:`winding_env.nmpc.problem`); their weights are solver parameters
            (:meth:`~winding_env.nmpc.controller.TrackingNMPC.set_weights`). False: the paper's
            problem, its generated code and its cache keys unchanged.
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
    pose_aware: bool = False
    max_iter: int = 100
    tol: float = 1e-8
    ipopt_compiled: bool = False
    gn_iterations: int = 2
    gn_step_tol: float = 1e-4
    qp_max_iter: int = 500
    max_solve_time: float = 0.005
    kkt_tol: float = 1e-6

    def __post_init__(self) -> None:
        """Validate the fields.

        Raises:
            ValueError: Naming the field and its accepted range: ``horizon`` an integer in [1, 200],
                ``dt`` in (0, 0.1] s, ``tcp_offset`` three finite coordinates within 0.5 m of the
                flange, ``solver`` one of :data:`SOLVERS`, ``pose_aware`` and ``ipopt_compiled`` bools, ``max_iter``,
                ``gn_iterations`` and ``qp_max_iter`` integers in [1, 1e6], ``tol`` and ``kkt_tol``
                in (0, 1), ``gn_step_tol`` in [0, 1] rad/s, ``max_solve_time`` in (0, 10] s.
        """
        for name in ("horizon", "max_iter", "gn_iterations", "qp_max_iter"):
            value, top = getattr(self, name), 200 if name == "horizon" else 1_000_000
            if not (_real(value) and int(value) == value and 1 <= value <= top):
                raise ValueError(f"{name} must be an integer in [1, {top}], got {value!r}")
        offset = self.tcp_offset
        if isinstance(offset, str | bytes) or not hasattr(offset, "__len__") or len(offset) != 3 \
                or not all(_real(c) for c in offset) or math.hypot(*offset) > 0.5:
            raise ValueError(f"tcp_offset must be three finite coordinates in m within 0.5 m of the flange, "
                             f"got {offset!r}")
        if not isinstance(self.solver, str) or self.solver not in SOLVERS:
            raise ValueError(f"unknown NMPC solver {self.solver!r}; available: {', '.join(map(repr, SOLVERS))}")
        for name in ("pose_aware", "ipopt_compiled"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be True or False, got {getattr(self, name)!r}")
        # name, range (as written in the message), lower bound included, upper bound included, bounds
        ranges = (("dt", "(0, 0.1] s", False, True, 0.0, 0.1), ("tol", "(0, 1)", False, False, 0.0, 1.0),
                  ("kkt_tol", "(0, 1)", False, False, 0.0, 1.0), ("gn_step_tol", "[0, 1] rad/s", True, True, 0.0, 1.0),
                  ("max_solve_time", "(0, 10] s", False, True, 0.0, 10.0))
        for name, text, lo_in, hi_in, lo, hi in ranges:
            value = getattr(self, name)
            if not (_real(value) and (lo <= value if lo_in else lo < value) and (value <= hi if hi_in else value < hi)):
                raise ValueError(f"{name} must be a number in {text}, got {value!r}")


def _real(value: object) -> bool:
    """A finite real number (numpy scalars included; bools, strings and arrays are not)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)
