"""The shipped UR10e URDF as data: its path, joint names, the parsed joint chain and the joint limits.

The bottom of the robot package: pure file parsing (standard library and NumPy), no pinocchio and
no CasADi. :mod:`.model` (pinocchio), :mod:`.symbolic` (CasADi) and :mod:`.dh` (the DH table of the
analytic IK) all read the robot from here, so the numbers come from one file.
"""

from __future__ import annotations

import logging
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

_LOG = logging.getLogger(__name__)

#: The UR10e URDF (DH-consistent frames, cylinder shapes, no meshes).
URDF_PATH: Path = Path(__file__).resolve().parent / "ur10e.urdf"

#: Actuated joints in chain order.
JOINT_NAMES: tuple[str, ...] = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)

#: Number of joints (configuration and velocity dimension).
NQ = 6

#: Name of the flange frame.
FLANGE_FRAME = "tool0"

@dataclass(frozen=True)
class JointLimits:
    """Joint limits of the arm, in :data:`JOINT_NAMES` order, each of shape (6,).

    Attributes:
        q_min: Lower position limits, rad.
        q_max: Upper position limits, rad.
        qd_max: Velocity limits (symmetric), rad/s.
        tau_max: Effort limits (symmetric), N m.
    """

    q_min: np.ndarray
    q_max: np.ndarray
    qd_max: np.ndarray
    tau_max: np.ndarray


@lru_cache(maxsize=1)
def joint_limits() -> JointLimits:
    """Joint limits parsed from :data:`URDF_PATH` (cached; arrays are read-only).

    Returns:
        The limits of the six actuated joints.

    Raises:
        ValueError: If the URDF's actuated joints are not :data:`JOINT_NAMES`.
    """
    joints = [record for record in urdf_chain(URDF_PATH, FLANGE_FRAME) if record.is_actuated]
    names = tuple(record.name for record in joints)
    if names != JOINT_NAMES:
        raise ValueError(f"URDF joints {names} differ from JOINT_NAMES {JOINT_NAMES}")

    def _arr(values: list[float]) -> np.ndarray:
        out = np.array(values, dtype=float)
        out.setflags(write=False)
        return out

    return JointLimits(
        q_min=_arr([r.lower for r in joints]),
        q_max=_arr([r.upper for r in joints]),
        qd_max=_arr([r.velocity for r in joints]),
        tau_max=_arr([r.effort for r in joints]),
    )


_SUPPORTED_TYPES = ("revolute", "continuous", "fixed")


@dataclass(frozen=True)
class JointRecord:
    """One joint of the URDF chain, as written in the file.

    Attributes:
        name: Joint name.
        type: URDF joint type (``revolute``, ``continuous`` or ``fixed``).
        parent: Parent link name.
        child: Child link name.
        xyz: Origin translation in the parent link frame, shape (3,), m.
        rpy: Origin roll-pitch-yaw (fixed-axis X, then Y, then Z), shape (3,), rad.
        axis: Unit rotation axis in the joint frame, shape (3,).
        lower: Lower position limit, rad (``-inf`` if absent).
        upper: Upper position limit, rad (``+inf`` if absent).
        velocity: Velocity limit, rad/s (``inf`` if absent).
        effort: Effort limit, N m (``inf`` if absent).
    """

    name: str
    type: str
    parent: str
    child: str
    xyz: np.ndarray
    rpy: np.ndarray
    axis: np.ndarray
    lower: float
    upper: float
    velocity: float
    effort: float

    @property
    def is_actuated(self) -> bool:
        """Whether the joint has a degree of freedom (revolute or continuous)."""
        return self.type != "fixed"


def _floats(text: str | None, default: tuple[float, float, float]) -> np.ndarray:
    if text is None:
        return np.array(default, dtype=float)
    values = np.array([float(v) for v in text.split()], dtype=float)
    if values.shape != (3,):
        raise ValueError(f"expected three numbers, got {text!r}")
    return values


def _parse_joint(elem: ET.Element) -> JointRecord:
    name = elem.get("name", "")
    jtype = elem.get("type", "")
    if jtype not in _SUPPORTED_TYPES:
        raise ValueError(f"joint {name!r}: unsupported type {jtype!r}")
    parent = elem.find("parent")
    child = elem.find("child")
    if parent is None or child is None:
        raise ValueError(f"joint {name!r}: missing parent or child")
    origin = elem.find("origin")
    xyz = _floats(None if origin is None else origin.get("xyz"), (0.0, 0.0, 0.0))
    rpy = _floats(None if origin is None else origin.get("rpy"), (0.0, 0.0, 0.0))
    axis_elem = elem.find("axis")
    axis = _floats(None if axis_elem is None else axis_elem.get("xyz"), (1.0, 0.0, 0.0))
    norm = float(np.linalg.norm(axis))
    if jtype != "fixed" and norm == 0.0:
        raise ValueError(f"joint {name!r}: zero rotation axis")
    axis = axis / norm if norm > 0.0 else axis
    limit = elem.find("limit")

    def _lim(key: str, default: float) -> float:
        text = None if limit is None else limit.get(key)
        return default if text is None else float(text)

    return JointRecord(
        name=name,
        type=jtype,
        parent=parent.get("link", ""),
        child=child.get("link", ""),
        xyz=xyz,
        rpy=rpy,
        axis=axis,
        lower=_lim("lower", -math.inf) if jtype == "revolute" else -math.inf,
        upper=_lim("upper", math.inf) if jtype == "revolute" else math.inf,
        velocity=_lim("velocity", math.inf),
        effort=_lim("effort", math.inf),
    )


@lru_cache(maxsize=8)
def _chain_cached(path: Path, tip: str) -> tuple[JointRecord, ...]:
    root = ET.parse(path).getroot()
    by_child: dict[str, JointRecord] = {}
    for elem in root.findall("joint"):
        record = _parse_joint(elem)
        by_child[record.child] = record
    chain: list[JointRecord] = []
    link = tip
    while link in by_child:
        record = by_child[link]
        chain.append(record)
        link = record.parent
        if len(chain) > len(by_child):
            raise ValueError(f"{path}: kinematic loop detected")
    if not chain:
        raise ValueError(f"{path}: no joint leads to link {tip!r}")
    chain.reverse()
    _LOG.debug("parsed %d joints from %s (root %s -> %s)", len(chain), path, link, tip)
    return tuple(chain)


def urdf_chain(path: Path | str = URDF_PATH, tip: str = "tool0") -> list[JointRecord]:
    """Parse the serial joint chain from the URDF root link down to ``tip``.

    Args:
        path: URDF file.
        tip: Name of the last link of the chain.

    Returns:
        Joint records ordered from the root link to ``tip``.

    Raises:
        ValueError: If ``tip`` is not reached by any joint or a joint type is unsupported.
    """
    return list(_chain_cached(Path(path).resolve(), tip))
