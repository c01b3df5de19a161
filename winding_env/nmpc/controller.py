"""The tracking-NMPC facade :class:`TrackingNMPC` (eq:tc:nmpc; IPOPT reference or fast Gauss-Newton RTI).

At every control instant, with measured joint positions ``q0`` and the previous command
``u_{-1}``, it solves over the horizon ``N`` (default 10, ``Ts`` = 8 ms)::

    min_U  sum_{k=1..N} ||p(q_k) - p_ref_k||_Q^2 + sum_{k=0..N-1} ||u_k - u_{k-1}||_R^2
    s.t.   q_{k+1} = q_k + Ts u_k                       (prediction model: joint-velocity inputs)
           q_min <= q_k <= q_max,  -qd_max <= u_k <= qd_max
           -tau_max <= M(q0) (u_k - u_{k-1}) / Ts + h(q0, qd0) <= tau_max

``p(q)`` is the TCP position from the CasADi forward kinematics of the shipped URDF.

**Pose-aware tracking** (``ControllerConfig.pose_aware``) adds, for ``k = 1..N``,
``w_axis ||z(q_k) x z*_k||^2 + sum_j w_posture_j (q_k - q*_k)_j^2`` toward the planned joints
``q*`` and their nozzle axes ``z*`` (:mod:`winding_env.nmpc.problem`); ``solve`` then takes the
horizon's ``q*`` and ``z*`` and :meth:`TrackingNMPC.set_weights` the two weights, parameters like
``Q`` and ``R``.

**How the torque bound enters.** The torque of the predicted motion is its inverse dynamics,
``tau_k = M(q_k) a_k + h(q_k, qd_k)`` with ``a_k = (u_k - u_{k-1}) / Ts``. Over the 80 ms
horizon the configuration moves by a few milliradians, so ``M`` and the bias ``h`` (Coriolis,
centrifugal and gravity) are evaluated once per control step by pinocchio at the measured state
and passed to the solver as parameters: the torque bound becomes a linear constraint on the
control increments, exact at ``k = 0`` up to the servo's transient.

``Q`` and ``R`` are solver *parameters*, not constants: changing them never rebuilds the solver.
The objective is divided by ``mean(Q) 1e-6 + mean(R) 1e-4`` (the cost of a 1 mm error against a
0.01 rad/s increment), a positive parameter-dependent constant that leaves the minimiser unchanged
and keeps the solvers' tolerances meaningful across the six decades of the weight bounds.

**Backends** (``ControllerConfig.solver``: a row of :data:`~winding_env.nmpc.config.BACKEND_TABLE`,
whose names are :data:`~winding_env.nmpc.config.SOLVERS` and whose classes are :data:`BACKENDS`),
one problem (:mod:`winding_env.nmpc.problem`):

* ``"rti"`` (default): Gauss-Newton SQP real-time iteration: per step the banded unconstrained
  minimiser (:mod:`winding_env.nmpc.gn`), or a dense qpOASES QP when that violates a constraint;
  compiled C for both (:mod:`winding_env.nmpc.rti`).
* ``"ipopt"``: the paper's solver, a full interior-point NLP solve per sample
  (:mod:`winding_env.nmpc.ipopt`).

``python scripts/solver_bench.py`` measures both on the same repetitions (docs/results/performance.md).

Each solve is warm-started from the previous solution shifted by one step. A solve that fails
(IPOPT status other than success/acceptable; for ``rti`` a QP answer that violates the KKT
conditions, e.g. after the iteration or time cap; or a non-finite answer) does not stop the
repetition: the controller applies the next input of the last successful plan (the shifted
previous plan, held at its last element when exhausted) and counts the failure. An exception
raised inside a backend is treated the same way (counted, and logged once per repetition).
"""

from __future__ import annotations

import functools
import logging
import math
import numbers
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Protocol

import casadi as ca
import numpy as np
import pinocchio
from numpy.typing import NDArray

from winding_env import robot
from winding_env.nmpc.codegen import compiled_extension
from winding_env.nmpc.config import BACKEND_TABLE, ControllerConfig
from winding_env.nmpc.problem import ParameterLayout

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)

__all__ = ["BACKENDS", "Backend", "SolveResult", "TrackingNMPC", "pose_weights"]


class Backend(Protocol):
    """What :class:`TrackingNMPC` needs from a solver backend."""

    name: str

    @property
    def function(self) -> ca.Function:
        """The CasADi function that solves (shared per configuration and process)."""
        ...

    def reset(self) -> None:
        """Forget every warm start."""
        ...

    def solve(self, x0: FloatArray, params: FloatArray) -> tuple[bool, FloatArray, float, str]:
        """Solve from the guess ``x0``; returns (success, x, wall time in s, status)."""
        ...


#: The unconstrained control step in C (beside this file; see :meth:`TrackingNMPC.solve`).
CONTROL_STEP_SOURCE = Path(__file__).with_name("control_step.c")


@functools.lru_cache(maxsize=1)
def compiled_control_step() -> ModuleType | None:
    """The extension of ``control_step.c``, built or loaded once per process; None (one warning) where it cannot be."""
    return compiled_extension(CONTROL_STEP_SOURCE, "control_step", "the NMPC's unconstrained control steps")


#: Backend name -> class, derived from :data:`~winding_env.nmpc.config.BACKEND_TABLE`.
BACKENDS: dict[str, type] = {spec.name: spec.load() for spec in BACKEND_TABLE}


def pose_weights(axis_weight: object, posture_weight: object) -> tuple[float, FloatArray]:
    """``(w_axis, w_posture per joint)`` validated: finite and >= 0; posture one value or one per joint.

    Raises:
        ValueError: Naming the weight and what it accepts.
    """
    if isinstance(axis_weight, bool) or not isinstance(axis_weight, numbers.Real) \
            or not (math.isfinite(axis_weight) and float(axis_weight) >= 0.0):
        raise ValueError(f"axis_weight must be a finite number >= 0, got {axis_weight!r}")
    try:
        posture = np.asarray(posture_weight)
        ok = posture.dtype.kind in "iuf" and posture.shape in ((), (robot.NQ,))
    except (TypeError, ValueError):  # ragged nesting
        ok = False
    if not ok or isinstance(posture_weight, bool) or not (np.all(np.isfinite(posture)) and np.all(posture >= 0.0)):
        raise ValueError(f"posture_weight must be one finite number >= 0 or {robot.NQ} of them, got {posture_weight!r}")
    return float(axis_weight), np.broadcast_to(posture.astype(float), (robot.NQ,)).copy()


@dataclass(frozen=True)
class SolveResult:
    """Outcome of one control step."""

    u: FloatArray
    solve_time_s: float
    failed: bool


class TrackingNMPC:
    """Receding-horizon tracking controller; one instance per repetition loop.

    Args:
        config: Structure of the problem and the backend.
        compiled: Run the unconstrained control steps of the ``rti`` backend compiled (the same bits); False,
            or where the extension cannot be built, in Python.
    """

    def __init__(self, config: ControllerConfig, compiled: bool = True) -> None:
        self.config = config
        self._backend: Backend = BACKENDS[config.solver](config)
        self._layout = ParameterLayout(horizon=config.horizon, pose_aware=config.pose_aware)
        self._slices = self._layout.slices()
        self._params = np.zeros(self._layout.size)
        self._x0 = np.zeros(config.horizon * robot.NQ)
        # Own pinocchio workspace: same algorithms as robot.mass_matrix / nonlinear_effects, no re-allocation.
        self._pin_model = robot.pinocchio_model()
        self._pin_data = self._pin_model.createData()
        self._strictly_lower = np.tri(robot.NQ, k=-1, dtype=bool)
        # Views of the parameter vector written by every solve (M as a 6 x 6 row-major view: vec(M) is
        # column-major, the same numbers for the symmetric M).
        self._p_q0, self._p_u_prev, self._p_ref, self._p_h = (
            self._params[self._slices[name]] for name in ("q0", "u_prev", "p_ref", "h")
        )
        self._p_m = self._params[self._slices["M"]].reshape(robot.NQ, robot.NQ)
        if config.pose_aware:
            self._p_q_ref, self._p_z_ref = (self._params[self._slices[name]] for name in ("q_ref", "z_ref"))
        self._qd_max = np.array(robot.joint_limits().qd_max)
        self._w_q = np.ones(3)
        self._w_r = np.ones(robot.NQ)
        self._plan = np.zeros((config.horizon, robot.NQ))  # the last successful plan, written in place
        self._compiled_step, self._compiled_context = self._compiled_parts(compiled)
        self.set_weights(self._w_q, self._w_r)
        self.reset()

    def _compiled_parts(self, compiled: bool) -> tuple[ModuleType | None, object]:
        """The compiled control step and its context, or (None, None) for the Python path alone."""
        parts = getattr(self._backend, "compiled_step_parts", None)
        extension = compiled_control_step() if compiled and parts is not None else None
        if extension is None or parts is None:
            return None, None
        offsets = tuple(-1 if name not in self._slices else self._slices[name].start
                        for name in ("q0", "u_prev", "p_ref", "h", "M", "q_ref", "z_ref"))
        context = extension.context(
            (self._params, offsets, self._x0, self._plan, pinocchio.crba, pinocchio.nonLinearEffects, self._pin_model,
             self._pin_data), parts())
        return extension, context

    @property
    def compiled(self) -> bool:
        """Whether the unconstrained control steps run compiled (``control_step.c``)."""
        return self._compiled_step is not None

    def set_weights(self, q_diag: FloatArray, r_diag: FloatArray, *, axis_weight: float = 0.0,
                    posture_weight: float | FloatArray = 0.0) -> None:
        """Set the weights; the solver is not rebuilt.

        Args:
            q_diag: diag(Q), 3 positive values.
            r_diag: diag(R), 6 positive values.
            axis_weight: ``w_axis`` of the nozzle-axis term, >= 0 (pose-aware controllers only;
                others accept 0 alone).
            posture_weight: ``w_posture`` of the posture term, >= 0: one value for every joint
                or 6 (pose-aware controllers only; others accept 0 alone).

        Raises:
            ValueError: On a wrong shape, a non-finite or out-of-range value, or a non-zero
                pose weight for a controller built without ``pose_aware``.
        """
        q_diag = np.asarray(q_diag, dtype=float).reshape(-1)
        r_diag = np.asarray(r_diag, dtype=float).reshape(-1)
        if q_diag.shape != (3,) or r_diag.shape != (robot.NQ,):
            raise ValueError(f"expected diag(Q) of 3 and diag(R) of 6 values, got {q_diag.shape}, {r_diag.shape}")
        if not (np.all(np.isfinite(q_diag)) and np.all(np.isfinite(r_diag))):
            raise ValueError("weights must be finite")
        if np.any(q_diag <= 0.0) or np.any(r_diag <= 0.0):
            raise ValueError("weights must be positive")
        w_axis, w_posture = pose_weights(axis_weight, posture_weight)
        if not self.config.pose_aware and (w_axis != 0.0 or np.any(w_posture != 0.0)):
            raise ValueError(f"axis_weight and posture_weight must be 0 for a controller without pose_aware, got "
                             f"{axis_weight!r} and {posture_weight!r}")
        self._w_q, self._w_r = q_diag.copy(), r_diag.copy()
        self._params[self._slices["w_q"]] = self._w_q
        self._params[self._slices["w_r"]] = self._w_r
        if self.config.pose_aware:
            self._params[self._slices["w_axis"]] = w_axis
            self._params[self._slices["w_posture"]] = w_posture

    @property
    def backend(self) -> str:
        """Name of the solver backend."""
        return self._backend.name

    @property
    def solver_function(self) -> ca.Function:
        """The CasADi solver (shared by every controller with the same configuration)."""
        return self._backend.function

    def reset(self) -> None:
        """Forget the warm start (call at the start of every repetition)."""
        self._plan.fill(0.0)
        self._plan_index = 0
        self._exceptions = 0
        self._backend.reset()

    def solve(self, q0: FloatArray, qd0: FloatArray, u_prev: FloatArray, p_ref: FloatArray,
              q_ref: FloatArray | None = None, z_ref: FloatArray | None = None) -> SolveResult:
        """Compute the command for the measured state.

        Args:
            q0: Measured joint positions, rad.
            qd0: Measured joint velocities, rad/s (for the torque model).
            u_prev: Command applied in the previous step, rad/s.
            p_ref: (N, 3) reference TCP positions for the predicted samples 1..N, m.
            q_ref: (N, 6) planned joint positions of those samples, rad (pose-aware only: required).
            z_ref: (N, 3) unit nozzle axes of ``q_ref`` (pose-aware only: required).

        Returns:
            The command to apply, the solve wall time and whether the fallback was used.

        Raises:
            ValueError: When ``q_ref``/``z_ref`` are missing for a pose-aware controller or given to
                one without ``pose_aware``.
        """
        if self.config.pose_aware:
            if q_ref is None or z_ref is None:
                raise ValueError("a pose_aware controller needs q_ref and z_ref over the horizon")
            self._p_q_ref[:] = np.asarray(q_ref, dtype=float).reshape(-1)
            self._p_z_ref[:] = np.asarray(z_ref, dtype=float).reshape(-1)
        elif q_ref is not None or z_ref is not None:
            raise ValueError("q_ref and z_ref are for a pose_aware controller only")
        if self._compiled_step is not None and type(q0) is np.ndarray and type(qd0) is np.ndarray:
            elapsed = self._compiled_step.unconstrained(self._compiled_context, q0, qd0, u_prev, p_ref, q_ref, z_ref,
                                                        self._plan_index)
            if elapsed is not None:  # every Gauss-Newton step took the unconstrained minimiser
                self._plan_index = 0
                return SolveResult(u=self._plan[0].copy(), solve_time_s=elapsed, failed=False)
        n = self.config.horizon
        q0 = np.asarray(q0, dtype=float)
        qd0 = np.asarray(qd0, dtype=float)
        m_vec = self._p_m
        if math.isfinite(np.add.reduce(q0, axis=None) + np.add.reduce(qd0, axis=None)):  # = ndarray.sum, unwrapped
            # crba fills the upper triangle; mirror it (the same values as np.triu(M) + np.triu(M, 1).T),
            # straight into the parameter vector.
            m_mat = pinocchio.crba(self._pin_model, self._pin_data, q0)
            np.copyto(m_vec, m_mat)
            np.copyto(m_vec, m_mat.T, where=self._strictly_lower)
            self._p_h[:] = pinocchio.nonLinearEffects(self._pin_model, self._pin_data, q0, qd0)
        else:  # let the solver fail and the fallback act, as with IPOPT on a non-finite state
            m_vec.fill(np.nan)
            self._p_h.fill(np.nan)
        self._p_q0[:] = q0
        self._p_u_prev[:] = u_prev
        self._p_ref[:] = np.asarray(p_ref, dtype=float).reshape(-1)
        # Shifted previous plan, the last input held.
        x0 = self._x0.reshape(n, robot.NQ)
        i = self._plan_index
        x0[: n - i - 1] = self._plan[i + 1 :]
        x0[n - i - 1 :] = self._plan[-1]
        try:
            ok, x, elapsed, status = self._backend.solve(self._x0, self._params)
        except Exception as exc:  # a backend bug must cost a counted failure, not the repetition
            self._exceptions += 1
            if self._exceptions == 1:  # once per repetition: the count is in the KPIs (solver_failures)
                logger.warning("NMPC backend %s raised %s: %s; applying the shifted previous plan (further "
                               "exceptions in this repetition are counted, not logged)", self.backend,
                               type(exc).__name__, exc)
            ok, x, elapsed, status = False, self._x0, 0.0, f"exception {type(exc).__name__}"
        if ok:
            self._plan[:] = x.reshape(n, robot.NQ)
            self._plan_index = 0
            return SolveResult(u=self._plan[0].copy(), solve_time_s=elapsed, failed=False)
        logger.debug("NMPC solve failed (%s); applying the shifted previous plan", status)
        self._plan_index = min(self._plan_index + 1, n - 1)
        u = np.clip(self._plan[self._plan_index], -self._qd_max, self._qd_max)
        return SolveResult(u=u, solve_time_s=elapsed, failed=True)
