"""The plant conditions of one repetition: what the real winding cell varies and the controller never sees.

A :class:`Conditions` is plain data (a frozen dataclass of floats) handed to the plant at the start
of every repetition. The tracking NMPC predicts with the nominal robot model only: payload,
thread tension, friction and servo tuning are model mismatch, which is what the weights have to
cope with (and what makes re-tuning across repetitions worth anything).

Nominal values are those of ``TetraWinding-v0``'s plant (the paper reproduction): they keep its
results bit-identical. The ranges the scenario presets use (:mod:`winding_env.scenarios`) are
documented per field below, with where they come from. They are orders of magnitude chosen to be
physical for a UR10e (12.5 kg payload, 330/150/56 N m joint torques) and material for the KPIs, not
identified on one robot; docs/conditions.md shows what they do to
the KPIs of the default task (``python scripts/landscape.py --calibrate``).

Fields (SI units):

* ``payload_mass`` (kg, nominal 1.0): unmodelled mass at the TCP, the thread-guide nozzle and
  the spool feed. Range 0.5-7 kg (presets: 0.5-6 kg): a nozzle alone (0.5 kg) up to a nozzle
  carrying a full carbon-fibre bobbin (4-6 kg bobbins are common for 12k tow), well inside the
  UR10e's 12.5 kg. It hangs as a vertical force ``-m g`` at the TCP.
* ``thread_tension`` (N, nominal 0): the pull of the thread on the nozzle, a force at the TCP
  along the free span, from the nozzle toward the core vertex the thread is wrapped around (the
  anchor of the current edge). Fibre winding runs at roughly 5-50 N per tow; the nominal is 0
  because the paper's plant has none (the reproduction keeps it), and the presets work around an
  operating point of 15 N (a typical setting for a 12k carbon tow on a light robot cell: high
  enough to keep the tow straight in the groove, low enough not to crush it at the vertices),
  between 5 and 20 N (0-20 N when drawn at random): the lower part of the 5-50 N band, around
  the operating point. The upper bound is also a measured one: on the default task, 20 N is about
  where the last tied weights still meet the max-error target (the pull is a lag error that
  stiffer weights reduce only until they excite the servo; docs/conditions.md), so a tension preset reaching
  further would test the targets rather than the tuning.
* ``viscous_friction`` (N m s/rad per joint, nominal 0): joint friction proportional to the
  joint speed, ``tau_f = -b qd``. Strain-wave (harmonic drive) joints of UR-class arms identify
  at a few N m s/rad on the base, shoulder and elbow and below 1 on the wrists (published
  identifications of UR5/UR5e/UR10 arms, e.g. Raviola et al., Robotics 10(3) 83, 2021;
  Clochiatti et al., Robotica, 2024). It rises with wear and falls as the joints warm up (cold
  joints show up to 2-3 times the warm friction; Bittencourt et al., IROS 2010). Presets: 0 up to
  a worn level of 6, 6, 4, 1, 1, 1 N m s/rad (base to wrist 3).
* ``coulomb_friction`` (N m per joint, nominal 0): speed-independent friction opposing motion,
  ``|tau_f| <= F_c``; a few N m on the large joints, about 1 N m on the wrists in the same
  identifications; same wear and temperature trends. Presets: 0 up to 8, 8, 5, 1.5, 1.5, 1.5 N m.
* ``servo_bandwidth`` (rad/s per joint, nominal 250): the bandwidth ``omega_v`` of each joint's
  velocity loop (:mod:`winding_env.plant`). Drive retuning, a replaced drive or compliance from
  worn gears lowers it; presets: 130-300 rad/s. Without friction or tension, the nominal-best tied
  weights of the default task stop meeting the targets below about 200 rad/s (195 misses), at
  140 rad/s only the softest still do and at 125 rad/s none; friction damps the loop and lowers
  both bounds (docs/conditions.md).
* ``joint_noise_std`` (rad, nominal 0): standard deviation of the joint-position measurement
  noise seen by the controller (not by the plant); an encoder of 20 bits per turn resolves
  6e-6 rad, so 1e-5 to 1e-4 rad covers quantisation plus electrical noise (presets: 0-5e-5 rad).

The winding speed is not a condition: it changes the reference, so it belongs to the product
(:class:`winding_env.products.Product`), whose references are planned and cached.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

#: Number of joints of the arm.
N_JOINTS = 6

#: Fields holding one value per joint.
PER_JOINT_FIELDS: tuple[str, ...] = ("viscous_friction", "coulomb_friction", "servo_bandwidth")

#: Unit of each field (for tables and error messages).
UNITS: dict[str, str] = {
    "payload_mass": "kg",
    "thread_tension": "N",
    "viscous_friction": "N m s/rad",
    "coulomb_friction": "N m",
    "servo_bandwidth": "rad/s",
    "joint_noise_std": "rad",
}

#: Physically admissible range of each field (a value outside is rejected): wide enough for any
#: scenario a user might define, narrow enough to catch unit mistakes (grams for kilograms, Hz...).
LIMITS: dict[str, tuple[float, float]] = {
    "payload_mass": (0.0, 12.5),  # the UR10e's rated payload
    "thread_tension": (0.0, 200.0),
    "viscous_friction": (0.0, 100.0),
    "coulomb_friction": (0.0, 100.0),
    "servo_bandwidth": (10.0, 2000.0),
    "joint_noise_std": (0.0, 0.01),
}


def _per_joint(name: str, value: Any) -> tuple[float, ...]:
    def number(v: Any) -> float:
        if isinstance(v, bool) or not isinstance(v, numbers.Real):
            raise TypeError(f"not a number: {v!r}")
        return float(v)

    try:
        values = (number(value),) * N_JOINTS if not hasattr(value, "__iter__") else tuple(number(v) for v in value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a number or {N_JOINTS} numbers, got {value!r}") from exc
    if len(values) != N_JOINTS:
        raise ValueError(f"{name} must be a number or {N_JOINTS} numbers (one per joint), got {len(values)}")
    return values


@dataclass(frozen=True)
class Conditions:
    """The plant conditions of one repetition (see the module docstring for meaning, unit and range).

    Per-joint fields accept one number (the same for every joint) or six; they are stored as
    tuples of six floats.

    Raises:
        ValueError: If a value is not finite, has the wrong length or lies outside :data:`LIMITS`.
    """

    payload_mass: float = 1.0
    thread_tension: float = 0.0
    viscous_friction: tuple[float, ...] = (0.0,) * N_JOINTS
    coulomb_friction: tuple[float, ...] = (0.0,) * N_JOINTS
    servo_bandwidth: tuple[float, ...] = (250.0,) * N_JOINTS
    joint_noise_std: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in PER_JOINT_FIELDS:
                values = _per_joint(f.name, value)
                object.__setattr__(self, f.name, values)
            else:
                if isinstance(value, bool) or not isinstance(value, numbers.Real):
                    raise ValueError(f"{f.name} must be a number in {UNITS[f.name]}, got {value!r}")
                object.__setattr__(self, f.name, float(value))
                values = (float(value),)
            lo, hi = LIMITS[f.name]
            for v in values:
                if not math.isfinite(v) or not lo <= v <= hi:
                    raise ValueError(f"{f.name} must lie in [{lo:g}, {hi:g}] {UNITS[f.name]}, got {value!r}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (per-joint fields as lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Conditions:
        """Inverse of :meth:`to_dict`; unknown keys are an error.

        Raises:
            ValueError: On an unknown field name or an invalid value.
        """
        if not isinstance(data, Mapping):
            raise ValueError(f"conditions must be a mapping of condition names to values, got {data!r}")
        names = {f.name for f in fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise ValueError(f"unknown condition(s) {sorted(unknown)}; known: {sorted(names)}")
        return cls(**data)

    def with_values(self, **values: Any) -> Conditions:
        """A copy with some fields changed (validated)."""
        return replace(self, **values)

    def is_nominal_plant(self) -> bool:
        """True when the plant sees no friction and no tension (the reproduction's plant, any payload/servo)."""
        return self.thread_tension == 0.0 and not any(self.viscous_friction) and not any(self.coulomb_friction)


#: The conditions of ``TetraWinding-v0``'s plant.
NOMINAL = Conditions()
