"""The log of one closed-loop repetition: what the KPIs and the figures are computed from."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RepetitionLog:
    """Everything recorded during one repetition of K control steps.

    Samples ``0..K`` are the states at the control instants (sample 0 is the start); step ``k``
    applies ``u[k]`` between samples ``k`` and ``k + 1``.

    Attributes:
        t: (K+1,) time of each sample, s.
        p_ref: (K+1, 3) reference TCP positions, m.
        p_meas: (K+1, 3) measured TCP positions (from the plant), m.
        q_ref: (K+1, 6) reference joint positions, rad.
        q: (K+1, 6) measured joint positions, rad.
        qd: (K+1, 6) measured joint velocities, rad/s.
        u: (K, 6) joint-velocity commands applied, rad/s.
        u_initial: (6,) the command held before step 0, rad/s.
        tau: (K, 6) servo torque of the last physics substep of each step, N m.
        saturated: (K,) True where any joint hit a velocity or torque limit during the step.
        solve_time_s: (K,) NMPC wall time per step, s.
        solver_failed: (K,) True where the solve failed and the fallback plan was applied.
        tool_axis: (K+1, 3) measured unit nozzle axis (flange z) at each sample, or None if not
            recorded.
    """

    t: FloatArray
    p_ref: FloatArray
    p_meas: FloatArray
    q_ref: FloatArray
    q: FloatArray
    qd: FloatArray
    u: FloatArray
    u_initial: FloatArray
    tau: FloatArray
    saturated: NDArray[np.bool_]
    solve_time_s: FloatArray
    solver_failed: NDArray[np.bool_]
    tool_axis: FloatArray | None = None

    def __post_init__(self) -> None:
        n = self.u.shape[0]
        expected = {
            "t": (n + 1,),
            "p_ref": (n + 1, 3),
            "p_meas": (n + 1, 3),
            "q_ref": (n + 1, 6),
            "q": (n + 1, 6),
            "qd": (n + 1, 6),
            "u": (n, 6),
            "u_initial": (6,),
            "tau": (n, 6),
            "saturated": (n,),
            "solve_time_s": (n,),
            "solver_failed": (n,),
            "tool_axis": (n + 1, 3),
        }
        for name, shape in expected.items():
            if getattr(self, name) is None:
                continue
            actual = np.shape(getattr(self, name))
            if actual != shape:
                raise ValueError(f"RepetitionLog.{name} has shape {actual}, expected {shape}")

    def as_dict(self) -> dict[str, FloatArray]:
        """The arrays by name (copies), e.g. for ``info["trajectory"]`` or saving with numpy."""
        return {name: np.array(getattr(self, name)) for name in self.__dataclass_fields__
                if getattr(self, name) is not None}
