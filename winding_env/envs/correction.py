"""A feedforward correction of the reference: what the NMPC is asked to track instead of the true path.

The env always winds the true path: a correction changes only the reference handed to the controller
(``p* + dp``, ``q* + dq``, built with :func:`dataclasses.replace`), never the KPIs, which are measured
against the true reference (:meth:`ReferenceCorrection.apply` returns the corrected copy; the env keeps the
original for the log). A learner (``agents.feedforward``) sets one with
:meth:`~winding_env.envs.tetra_winding.TetraWindingEnv.set_correction` or ``reset(options={"correction": c})``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from winding_env.reference import Reference

FloatArray = NDArray[np.float64]

#: Largest TCP offset a correction may ask for, m: ten times the max-error target, far above what a
#: drifting plant leaves behind (a few mm) and well inside the abort bound.
MAX_TCP_OFFSET = 0.05

#: Largest joint offset a correction may ask for, rad (about 11 degrees).
MAX_JOINT_OFFSET = 0.2


@dataclass(frozen=True, eq=False)
class ReferenceCorrection:
    """Offsets added to the reference the NMPC tracks, one row per reference sample.

    Attributes:
        tcp: (K, 3) TCP position offsets, m, each within :data:`MAX_TCP_OFFSET`.
        joints: (K, 6) joint offsets, rad, each within :data:`MAX_JOINT_OFFSET` (the planned joints the
            pose-aware NMPC's posture term pulls toward), or None: the joints are left alone.

    The first sample's offsets are not applied: a repetition starts at rest on the true first sample.

    Raises:
        ValueError: If an array has the wrong shape, a non-finite element or an offset beyond its bound.
    """

    tcp: FloatArray
    joints: FloatArray | None = None

    def __post_init__(self) -> None:
        tcp = _checked("tcp", self.tcp, 3, MAX_TCP_OFFSET, "m")
        object.__setattr__(self, "tcp", tcp)
        if self.joints is not None:
            joints = _checked("joints", self.joints, 6, MAX_JOINT_OFFSET, "rad")
            if joints.shape[0] != tcp.shape[0]:
                raise ValueError(f"ReferenceCorrection: tcp has {tcp.shape[0]} samples and joints {joints.shape[0]}")
            object.__setattr__(self, "joints", joints)

    @property
    def n_samples(self) -> int:
        """Number of samples K (that of the reference it applies to)."""
        return int(self.tcp.shape[0])

    @classmethod
    def zeros(cls, n_samples: int, joints: bool = True) -> ReferenceCorrection:
        """No correction, as an object: zero offsets for a reference of ``n_samples`` samples."""
        return cls(np.zeros((n_samples, 3)), np.zeros((n_samples, 6)) if joints else None)

    def apply(self, reference: Reference) -> Reference:
        """``reference`` with the offsets added (the first sample left as it is; ``u`` the differences of ``q``).

        Raises:
            ValueError: If the correction has another number of samples than ``reference``.
        """
        if self.n_samples != reference.n_samples:
            raise ValueError(f"the correction has {self.n_samples} samples, the reference {reference.n_samples}")
        p = np.array(reference.p, dtype=float)
        p[1:] += self.tcp[1:]
        q = np.array(reference.q, dtype=float)
        u = np.array(reference.u, dtype=float)
        if self.joints is not None:
            q[1:] += self.joints[1:]
            dt = float(reference.t[1] - reference.t[0]) if reference.n_samples > 1 else 1.0
            u[:-1] = np.diff(q, axis=0) / dt
        for arr in (p, q, u):
            arr.setflags(write=False)
        return dataclasses.replace(reference, p=p, q=q, u=u)

    def summary(self) -> dict[str, float]:
        """The size of the offsets, for ``info["correction"]``: ``tcp_max_mm``, ``tcp_rms_mm``, ``joints_max_rad``."""
        norm = np.linalg.norm(self.tcp, axis=1)
        return {"tcp_max_mm": float(1e3 * np.max(norm)) if norm.size else 0.0,
                "tcp_rms_mm": float(1e3 * np.sqrt(np.mean(norm**2))) if norm.size else 0.0,
                "joints_max_rad": float(np.max(np.abs(self.joints))) if self.joints is not None
                and self.joints.size else 0.0}


def _checked(name: str, value: Any, columns: int, bound: float, unit: str) -> FloatArray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"ReferenceCorrection.{name} must be a (K, {columns}) array of numbers: {exc}") from exc
    if arr.ndim != 2 or arr.shape[1] != columns or arr.shape[0] < 1:
        raise ValueError(f"ReferenceCorrection.{name} must have shape (K, {columns}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"ReferenceCorrection.{name} has non-finite elements")
    worst = float(np.max(np.abs(arr)))
    if worst > bound:
        raise ValueError(f"ReferenceCorrection.{name}: an offset of {worst:g} {unit} exceeds the bound of "
                         f"{bound:g} {unit}")
    arr.setflags(write=False)
    return arr


def as_correction(value: Any) -> ReferenceCorrection | None:
    """``value`` as a correction: None, a :class:`ReferenceCorrection`, or its dict form ``{"tcp", "joints"}``.

    Raises:
        ValueError: If ``value`` is none of these, or its arrays are invalid.
    """
    if value is None or isinstance(value, ReferenceCorrection):
        return value
    if isinstance(value, dict) and set(value) <= {"tcp", "joints"} and "tcp" in value:
        return ReferenceCorrection(value["tcp"], value.get("joints"))
    raise ValueError(f"a correction must be None, a ReferenceCorrection or a dict with 'tcp' (and 'joints'), "
                     f"got {type(value).__name__}")
