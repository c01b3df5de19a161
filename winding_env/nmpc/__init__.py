"""The closed-loop tracking NMPC of eq:tc:nmpc: formulation, solver backends, code generation, facade.

::

    from winding_env.nmpc import ControllerConfig, TrackingNMPC

    ctrl = TrackingNMPC(ControllerConfig(solver="rti"))   # or "ipopt", the paper's solver
    ctrl.set_weights(q_diag, r_diag)
    result = ctrl.solve(q, qd, u_prev, p_ref)             # result.u: the joint-velocity command

    # pose-aware: also hold the nozzle axis and the posture of the planned joints q_ref (axes z_ref)
    ctrl = TrackingNMPC(ControllerConfig(pose_aware=True))
    ctrl.set_weights(q_diag, r_diag, axis_weight=0.1, posture_weight=1.0)
    result = ctrl.solve(q, qd, u_prev, p_ref, q_ref, z_ref)

Modules, each importing only the ones above it in this list:

* :mod:`.config`: :class:`ControllerConfig` (structure and solver options; no weights) and
  :data:`BACKEND_TABLE`, one row per solver backend (name, class, the options it reads);
* :mod:`.codegen`: CasADi functions compiled to C with gcc, cached on disk;
* :mod:`.problem`: the symbolic problem shared by every backend (cost, residual, constraints,
  parameter layout);
* :mod:`.gn`: the banded unconstrained Gauss-Newton step (position coordinates);
* :mod:`.ipopt` and :mod:`.rti`: the two solver backends;
* :mod:`.controller`: :class:`TrackingNMPC`, the facade that owns the warm start, the model
  parameters (mass matrix, bias) and the fallback on failed solves.

The controller sees only the nominal robot model and the reference: never the plant's conditions.
"""

from winding_env.nmpc.config import BACKEND_TABLE, SOLVERS, BackendSpec, ControllerConfig
from winding_env.nmpc.controller import BACKENDS, SolveResult, TrackingNMPC
from winding_env.nmpc.problem import tcp_position_expr

__all__ = ["BACKENDS", "BACKEND_TABLE", "SOLVERS", "BackendSpec", "ControllerConfig", "SolveResult", "TrackingNMPC",
           "tcp_position_expr"]
