"""Numerical UR10e model: pinocchio kinematics and dynamics of the shipped URDF.

Everything here is derived from ``ur10e.urdf`` (shipped next to this module). The pinocchio
model is built once per process and never mutated; each call allocates its own
``pinocchio.Data`` (cheap for six joints), so several environments in one process, or threads,
can call these functions concurrently and results are deterministic.

Conventions: base frame = ``base_link`` = UR DH frame 0, flange = ``tool0`` = DH frame 6,
gravity (0, 0, -9.81) m/s^2, SI units throughout (m, rad, rad/s, N m).
"""

from __future__ import annotations

import logging
from functools import lru_cache

import numpy as np
import numpy.typing as npt
import pinocchio

from winding_env.robot.urdf import FLANGE_FRAME, JOINT_NAMES, NQ, URDF_PATH

_LOG = logging.getLogger(__name__)

#: Gravity used by the dynamics, m/s^2 (pinocchio's default).
GRAVITY = np.array([0.0, 0.0, -9.81])


@lru_cache(maxsize=1)
def pinocchio_model() -> pinocchio.Model:
    """The pinocchio model of :data:`URDF_PATH` (built once per process; never mutate it).

    Callers that evaluate it in a loop keep their own ``model.createData()`` workspace.
    """
    model = pinocchio.buildModelFromUrdf(str(URDF_PATH))
    if model.nq != NQ or model.nv != NQ:
        raise ValueError(f"{URDF_PATH} has nq={model.nq}, nv={model.nv}; expected {NQ}")
    names = tuple(model.names[1:])
    if names != JOINT_NAMES:
        raise ValueError(f"pinocchio joint order {names} differs from {JOINT_NAMES}")
    model.gravity.linear = GRAVITY.copy()
    _LOG.debug("loaded pinocchio model %s from %s", model.name, URDF_PATH)
    return model


@lru_cache(maxsize=1)
def _frame_ids() -> tuple[int, tuple[int, ...]]:
    """Frame ids of tool0 and of the seven skeleton points base_link, joints 1-5, tool0."""
    model = pinocchio_model()
    flange = model.getFrameId(FLANGE_FRAME)
    if flange >= model.nframes:
        raise ValueError(f"frame {FLANGE_FRAME!r} not found in {URDF_PATH}")
    names = ("base_link", *JOINT_NAMES[:5], FLANGE_FRAME)
    skeleton = tuple(model.getFrameId(name) for name in names)
    return flange, skeleton


def _check_vector(x: npt.ArrayLike, name: str) -> np.ndarray:
    """Return ``x`` as a float64 (6,) array, or raise ValueError."""
    try:
        arr = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array of shape ({NQ},)") from exc
    if arr.shape != (NQ,):
        raise ValueError(f"{name} must have shape ({NQ},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr}")
    return arr


def _placed_frames(q: npt.ArrayLike) -> pinocchio.Data:
    """A fresh pinocchio Data with every frame placed at the checked joint angles ``q``."""
    model = pinocchio_model()
    data = model.createData()
    pinocchio.framesForwardKinematics(model, data, _check_vector(q, "q"))
    return data


def flange_pose(q: npt.ArrayLike) -> np.ndarray:
    """Pose of the flange ``tool0`` in the base frame.

    Args:
        q: Joint angles, shape (6,), rad.

    Returns:
        (4, 4) homogeneous transform; equals the product of the UR DH link transforms.

    Raises:
        ValueError: If ``q`` is not a finite array of shape (6,).
    """
    flange, _ = _frame_ids()
    return np.array(_placed_frames(q).oMf[flange].homogeneous)


def link_positions(q: npt.ArrayLike) -> np.ndarray:
    """Joint origins from base to flange, for drawing a skeleton.

    Rows, in the base frame: 0 the base_link origin (on the floor), 1-5 the origins of
    shoulder_pan, shoulder_lift, elbow, wrist_1 and wrist_2, 6 the flange ``tool0``. The
    wrist_3 origin coincides with ``tool0`` (d6 is applied before joint 6 and a6 = 0), and the
    shoulder_lift origin coincides with shoulder_pan's (d2 = 0, a1 = 0), so consecutive rows
    may repeat a point.

    Args:
        q: Joint angles, shape (6,), rad.

    Returns:
        (7, 3) positions, m.

    Raises:
        ValueError: If ``q`` is not a finite array of shape (6,).
    """
    _, skeleton = _frame_ids()
    data = _placed_frames(q)
    return np.array([data.oMf[fid].translation for fid in skeleton])


def flange_jacobian(q: npt.ArrayLike) -> np.ndarray:
    """Geometric Jacobian of the flange, LOCAL_WORLD_ALIGNED.

    Args:
        q: Joint angles, shape (6,), rad.

    Returns:
        (6, 6) matrix mapping qd to (vx, vy, vz, wx, wy, wz) of the flange origin, expressed in
        base-frame axes (m/s and rad/s).

    Raises:
        ValueError: If ``q`` is not a finite array of shape (6,).
    """
    q = _check_vector(q, "q")
    model = pinocchio_model()
    data = model.createData()
    flange, _ = _frame_ids()
    jac = pinocchio.computeFrameJacobian(
        model, data, q, flange, pinocchio.ReferenceFrame.LOCAL_WORLD_ALIGNED
    )
    return np.array(jac)


def mass_matrix(q: npt.ArrayLike) -> np.ndarray:
    """Joint-space mass matrix M(q) (symmetric positive definite).

    Args:
        q: Joint angles, shape (6,), rad.

    Returns:
        (6, 6) matrix, kg m^2.

    Raises:
        ValueError: If ``q`` is not a finite array of shape (6,).
    """
    q = _check_vector(q, "q")
    model = pinocchio_model()
    data = model.createData()
    upper = np.array(pinocchio.crba(model, data, q))
    return np.triu(upper) + np.triu(upper, 1).T


def gravity_torques(q: npt.ArrayLike) -> np.ndarray:
    """Gravity torques g(q) (torques that hold the arm still).

    Args:
        q: Joint angles, shape (6,), rad.

    Returns:
        (6,) torques, N m.

    Raises:
        ValueError: If ``q`` is not a finite array of shape (6,).
    """
    q = _check_vector(q, "q")
    model = pinocchio_model()
    data = model.createData()
    return np.array(pinocchio.computeGeneralizedGravity(model, data, q))


def nonlinear_effects(q: npt.ArrayLike, qd: npt.ArrayLike) -> np.ndarray:
    """Coriolis, centrifugal and gravity torques C(q, qd) qd + g(q).

    Args:
        q: Joint angles, shape (6,), rad.
        qd: Joint velocities, shape (6,), rad/s.

    Returns:
        (6,) torques, N m.

    Raises:
        ValueError: If an input is not a finite array of shape (6,).
    """
    q = _check_vector(q, "q")
    qd = _check_vector(qd, "qd")
    model = pinocchio_model()
    data = model.createData()
    return np.array(pinocchio.nonLinearEffects(model, data, q, qd))


def rnea(q: npt.ArrayLike, qd: npt.ArrayLike, qdd: npt.ArrayLike) -> np.ndarray:
    """Inverse dynamics tau = M(q) qdd + C(q, qd) qd + g(q) (recursive Newton-Euler).

    Args:
        q: Joint angles, shape (6,), rad.
        qd: Joint velocities, shape (6,), rad/s.
        qdd: Joint accelerations, shape (6,), rad/s^2.

    Returns:
        (6,) joint torques, N m.

    Raises:
        ValueError: If an input is not a finite array of shape (6,).
    """
    q = _check_vector(q, "q")
    qd = _check_vector(qd, "qd")
    qdd = _check_vector(qdd, "qdd")
    model = pinocchio_model()
    data = model.createData()
    return np.array(pinocchio.rnea(model, data, q, qd, qdd))
