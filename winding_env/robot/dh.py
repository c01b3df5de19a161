"""Standard Denavit-Hartenberg parameters of the arm, read from the shipped URDF.

The URDF is the one source of truth for the robot: it was written from Universal Robots'
published DH table, each joint origin being ``Tx(a_i) Rx(alpha_i) Tz(d_{i+1})``
(see the comment at the top of ``ur10e.urdf``). :func:`dh_from_urdf` reads the table back from
those origins, so the closed-form IK and the plain DH product use the same numbers as pinocchio,
CasADi and PyBullet.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from winding_env.robot.urdf import URDF_PATH, urdf_chain

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class DHParameters:
    """Standard Denavit-Hartenberg parameters of a six-joint arm.

    Attributes:
        a: Link lengths ``a_1..a_6`` along the rotated x-axes [m].
        d: Link offsets ``d_1..d_6`` along the previous z-axes [m].
        alpha: Link twists ``alpha_1..alpha_6`` about the rotated x-axes [rad].
    """

    a: tuple[float, ...]
    d: tuple[float, ...]
    alpha: tuple[float, ...]

    def __post_init__(self) -> None:
        """Coerce the fields to 6-tuples of finite floats.

        Raises:
            ValueError: If a field does not hold exactly six finite numbers.
        """
        for name in ("a", "d", "alpha"):
            values = tuple(float(v) for v in getattr(self, name))
            if len(values) != 6:
                raise ValueError(f"DHParameters.{name} needs 6 values, got {len(values)}")
            if not all(math.isfinite(v) for v in values):
                raise ValueError(f"DHParameters.{name} must be finite, got {values}")
            object.__setattr__(self, name, values)


def dh_from_urdf(path: Path | str = URDF_PATH, tip: str = "tool0", tol: float = 1e-12) -> DHParameters:
    """Read the DH table back from a URDF written in DH form.

    Joint 1's origin is ``Tz(d_1)``; joint ``i+1``'s origin is ``Tx(a_i) Rx(alpha_i) Tz(d_{i+1})``,
    i.e. ``xyz = (a_i, -d_{i+1} sin alpha_i, d_{i+1} cos alpha_i)``, ``rpy = (alpha_i, 0, 0)``;
    the fixed flange joint is ``Tx(a_6) Rx(alpha_6)``.

    Raises:
        ValueError: If the chain is not six revolute z-axis joints and a fixed tip in that form.
    """
    chain = urdf_chain(path, tip)
    joints = [j for j in chain if j.is_actuated]
    fixed = [j for j in chain if not j.is_actuated]
    if len(joints) != 6 or len(fixed) != 1 or chain[-1] is not fixed[0]:
        raise ValueError(f"{path}: expected 6 actuated joints followed by the fixed {tip!r} joint")
    origins = [*joints, fixed[0]]
    for j in joints:
        if not np.allclose(j.axis, (0.0, 0.0, 1.0), atol=tol):
            raise ValueError(f"{path}: joint {j.name} does not rotate about its z axis")
    for j in origins:
        if abs(j.rpy[1]) > tol or abs(j.rpy[2]) > tol:
            raise ValueError(f"{path}: joint {j.name} origin is not a pure x rotation (not DH form)")
    first = origins[0]
    if abs(first.xyz[0]) > tol or abs(first.xyz[1]) > tol or abs(first.rpy[0]) > tol:
        raise ValueError(f"{path}: joint {first.name} origin must be Tz(d1)")
    a, alpha, d = [], [], [float(first.xyz[2])]
    for j in origins[1:]:
        al = float(j.rpy[0])
        x, y, z = (float(c) for c in j.xyz)
        a.append(x)
        alpha.append(al)
        if j is not origins[-1]:
            d_next = -y * math.sin(al) + z * math.cos(al)
            if abs(y * math.cos(al) + z * math.sin(al)) > tol:
                raise ValueError(f"{path}: joint {j.name} origin is not Tx(a) Rx(alpha) Tz(d)")
            d.append(d_next)
        elif abs(y) > tol or abs(z) > tol:
            raise ValueError(f"{path}: the {tip!r} joint origin must be Tx(a6) Rx(alpha6)")
    return DHParameters(a=tuple(a), d=tuple(d), alpha=tuple(alpha))


#: The UR10e's DH table, read from the shipped URDF.
UR10E_DH = dh_from_urdf()


def dh_forward(q: ArrayLike, dh: DHParameters = UR10E_DH) -> FloatArray:
    """Flange pose from joint angles by the plain DH product.

    Args:
        q: Joint angles ``(6,)`` [rad].
        dh: DH parameters of the arm.

    Returns:
        The ``(4, 4)`` homogeneous transform of DH frame 6 in DH frame 0.

    Raises:
        ValueError: If ``q`` does not hold six values.
    """
    qv = np.asarray(q, dtype=float).reshape(-1)
    if qv.shape != (6,):
        raise ValueError(f"q must have 6 joint angles, got shape {np.shape(q)}")
    T = np.eye(4)
    for qi, a, d, alpha in zip(qv.tolist(), dh.a, dh.d, dh.alpha, strict=True):
        ct, st = math.cos(qi), math.sin(qi)
        ca, sa = math.cos(alpha), math.sin(alpha)
        link = np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0.0, sa, ca, d],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
        T = T @ link
    return T
