"""CasADi forward kinematics of the UR10e, read from the same URDF that pinocchio and PyBullet load.

The NMPC needs the flange position as a CasADi expression of the joint angles. We build it here
by parsing ``ur10e.urdf`` with :mod:`xml.etree.ElementTree` and multiplying the chain of joint
origins (``xyz``/``rpy``) and joint rotations (``axis``) ourselves, instead of pulling in
adam-robotics (or ``pinocchio.casadi``, which the ``pin`` wheel does not ship):

* no extra dependency: only the standard library, NumPy and CasADi;
* one source of truth: the numbers come from the very file the simulator and pinocchio load,
  nothing is retyped, so the three models cannot drift apart;
* the code is small (a serial chain of revolute/fixed joints is all we need);
* it is tested against pinocchio and PyBullet in ``tests/test_robot_model.py``.

:func:`numpy_flange_pose` evaluates the same chain numerically, which is handy for tests.
"""

from __future__ import annotations

import logging
import math
from functools import lru_cache
from pathlib import Path
from typing import Any, overload

import casadi
import numpy as np
import numpy.typing as npt

from winding_env.robot.urdf import NQ, URDF_PATH, urdf_chain

_LOG = logging.getLogger(__name__)

def _origin_matrix(xyz: np.ndarray, rpy: np.ndarray) -> np.ndarray:
    """Homogeneous transform of a URDF origin: Rz(yaw) Ry(pitch) Rx(roll), then translation."""
    cr, sr = math.cos(rpy[0]), math.sin(rpy[0])
    cp, sp = math.cos(rpy[1]), math.sin(rpy[1])
    cy, sy = math.cos(rpy[2]), math.sin(rpy[2])
    rot_x = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    rot_y = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rot_z = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    out = np.eye(4)
    out[:3, :3] = rot_z @ rot_y @ rot_x
    out[:3, 3] = xyz
    return out


def _axis_terms(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return (a a^T, [a]x) padded to 4x4 for Rodrigues' formula R = cI + (1-c) aa^T + s[a]x."""
    outer = np.zeros((4, 4))
    outer[:3, :3] = np.outer(axis, axis)
    skew = np.zeros((4, 4))
    skew[:3, :3] = np.array(
        [[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]]
    )
    return outer, skew


_EYE3_PAD = np.diag([1.0, 1.0, 1.0, 0.0])
_CORNER = np.diag([0.0, 0.0, 0.0, 1.0])


@overload
def casadi_flange_pose(q: casadi.SX, path: Path | str = ..., tip: str = ...) -> casadi.SX: ...


@overload
def casadi_flange_pose(q: casadi.MX, path: Path | str = ..., tip: str = ...) -> casadi.MX: ...


def casadi_flange_pose(
    q: casadi.SX | casadi.MX, path: Path | str = URDF_PATH, tip: str = "tool0"
) -> casadi.SX | casadi.MX:
    """Symbolic pose of ``tip`` (the flange by default) in the base frame.

    Args:
        q: Joint angles, a (6, 1) CasADi SX or MX, rad.
        path: URDF file.
        tip: Name of the last link of the chain.

    Returns:
        4x4 homogeneous transform as a CasADi expression of the same type as ``q``.

    Raises:
        ValueError: If ``q`` has the wrong size.
    """
    chain = urdf_chain(path, tip)
    n_act = sum(record.is_actuated for record in chain)
    if q.numel() != n_act:
        raise ValueError(f"q must have {n_act} elements, got shape {q.shape}")
    # Any: CasADi's stubs cannot express "same symbolic type as q" through the products.
    pose: Any = casadi.MX.eye(4) if isinstance(q, casadi.MX) else casadi.SX.eye(4)
    k = 0
    for record in chain:
        pose = casadi.mtimes(pose, casadi.DM(_origin_matrix(record.xyz, record.rpy)))
        if record.is_actuated:
            c: Any = casadi.cos(q[k])
            s: Any = casadi.sin(q[k])
            outer, skew = _axis_terms(record.axis)
            rot: Any = (
                c * casadi.DM(_EYE3_PAD)
                + (1.0 - c) * casadi.DM(outer)
                + s * casadi.DM(skew)
                + casadi.DM(_CORNER)
            )
            pose = casadi.mtimes(pose, rot)
            k += 1
    return pose


def numpy_flange_pose(
    q: npt.ArrayLike, path: Path | str = URDF_PATH, tip: str = "tool0"
) -> np.ndarray:
    """Numerical evaluation of the same URDF chain as :func:`casadi_flange_pose`.

    Args:
        q: Joint angles, shape (6,), rad.
        path: URDF file.
        tip: Name of the last link of the chain.

    Returns:
        (4, 4) homogeneous transform of ``tip`` in the base frame.

    Raises:
        ValueError: If ``q`` has the wrong shape or is not finite.
    """
    chain = urdf_chain(path, tip)
    n_act = sum(record.is_actuated for record in chain)
    q_arr = np.asarray(q, dtype=float)
    if q_arr.shape != (n_act,) or not np.all(np.isfinite(q_arr)):
        raise ValueError(f"q must be a finite array of shape ({n_act},), got {q_arr.shape}")
    pose = np.eye(4)
    k = 0
    for record in chain:
        pose = pose @ _origin_matrix(record.xyz, record.rpy)
        if record.is_actuated:
            c, s = math.cos(q_arr[k]), math.sin(q_arr[k])
            outer, skew = _axis_terms(record.axis)
            pose = pose @ (c * _EYE3_PAD + (1.0 - c) * outer + s * skew + _CORNER)
            k += 1
    return pose


@lru_cache(maxsize=1)
def flange_position_function() -> casadi.Function:
    """CasADi function ``fk_pos: q (6x1) -> p (3x1)``, flange position in the base frame, m.

    Built once per process from :data:`URDF_PATH` with SX symbols (fast to evaluate and to
    differentiate; embed it in MX graphs by calling it on MX arguments).

    Returns:
        ``casadi.Function('fk_pos', [q], [p])``.
    """
    q = casadi.SX.sym("q", NQ)
    pose: Any = casadi_flange_pose(q)
    return casadi.Function("fk_pos", [q], [pose[:3, 3]], ["q"], ["p"])
