"""UR10e robot model: URDF and joint limits (urdf), pinocchio dynamics (model), CasADi FK (symbolic), analytic IK.

Layering inside the package: ``urdf`` at the bottom; ``model``, ``symbolic`` and ``dh`` read it;
``ik`` reads ``dh``. None imports another sideways."""

from __future__ import annotations

from winding_env.robot.ik import ik_closest, inverse_kinematics, select_ik_solution
from winding_env.robot.model import (
    GRAVITY,
    flange_jacobian,
    flange_pose,
    gravity_torques,
    link_positions,
    mass_matrix,
    nonlinear_effects,
    pinocchio_model,
    rnea,
)
from winding_env.robot.symbolic import casadi_flange_pose, flange_position_function, numpy_flange_pose
from winding_env.robot.urdf import (
    FLANGE_FRAME,
    JOINT_NAMES,
    NQ,
    URDF_PATH,
    JointLimits,
    JointRecord,
    joint_limits,
    urdf_chain,
)

__all__ = [
    "FLANGE_FRAME",
    "GRAVITY",
    "JOINT_NAMES",
    "NQ",
    "URDF_PATH",
    "JointLimits",
    "JointRecord",
    "casadi_flange_pose",
    "flange_jacobian",
    "flange_pose",
    "flange_position_function",
    "gravity_torques",
    "ik_closest",
    "inverse_kinematics",
    "joint_limits",
    "link_positions",
    "mass_matrix",
    "nonlinear_effects",
    "numpy_flange_pose",
    "pinocchio_model",
    "rnea",
    "select_ik_solution",
    "urdf_chain",
]
