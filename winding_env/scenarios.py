"""Scenarios: seeded schedules of plant conditions (and products) over the repetitions of an episode.

A :class:`Scenario` is data: a base :class:`~winding_env.conditions.Conditions`, a product, an
episode length and a list of changes. At every ``reset`` the environment draws the episode's
schedule from its seeded generator (:meth:`Scenario.schedule`): one ``(Conditions, product)`` per
repetition, repetition 0 being the one ``reset`` runs. Same seed, same schedule.

The schedule evolves repetition by repetition: repetition 0 starts from the base conditions, and
every change, in the order given, updates the running values at the repetitions it acts on:

* ``{"kind": "step", "at": A, "set" | "scale" | "add": {field: V, ...}, "product": name}``: at
  repetition ``A`` set, multiply or add to the fields (and optionally switch product); ``at: 0``
  acts before the first repetition (that is how ``random`` draws its conditions per reset). A step
  whose earliest repetition lies past the episode's last one (``A > episode_length``) can never
  happen, and is refused, as are jumps of probability or size 0; an env made with a shorter
  ``episode_length`` than its scenario's simply ends before a later change.
* ``{"kind": "drift", "field": F, "rate": V, "low": L, "high": H}``: add ``rate`` at every
  repetition from 1 on, clipped to ``[low, high]``.
* ``{"kind": "ramp", "field": F, "end": V}``: a drift whose rate takes the field from its value at
  repetition 0 to ``end`` at the last repetition.
* ``{"kind": "walk", "field": F, "sigma": S, "low": L, "high": H}``: add a normal step of
  standard deviation ``sigma`` at every repetition from 1 on, clipped.
* ``{"kind": "jumps", "field": F, "probability": P, "size": V, "low": L, "high": H}``: at every
  repetition from 1 on, with probability ``P``, add ``size``, clipped.

A value ``V`` is a number, a list of six numbers (per-joint fields) or ``{"low": a, "high": b}``:
drawn uniformly once per episode (``a``/``b`` numbers or six-lists, drawn joint by joint). ``A`` is
an integer or ``{"low": a, "high": b}``: an integer drawn uniformly in ``[a, b]``. Per-joint fields
(friction, servo bandwidth) accept a number for all joints. ``Scenario.from_dict`` reads this
format (e.g. from JSON), so users define scenarios without code; :data:`PRESETS` holds the named
ones, calibrated on the default task (docs/results/calibration.md): each
drifting preset stays within the ranges documented in :mod:`winding_env.conditions`, makes the
weights that are best at the nominal plant miss the targets at some repetition, and leaves other
tied weights that meet them there (where it does not, docs/results/calibration.md says so):

* ``nominal``: the paper's plant, unchanged, 10 repetitions (``TetraWinding-v0``'s default);
* ``wear``: joint friction rises and the servo bandwidth falls, monotonically, over the episode
  (to a wear level drawn per episode: friction at 50-100 % of the worn levels, bandwidth
  130-160 rad/s). Friction damps the servo loop, so the worn arm still winds at bandwidths
  where the friction-free one would not; the nominal-best weights fail near the end of the
  episodes whose bandwidth ends lowest;
* ``spool``: the robot carries the fibre spool: the payload falls as thread is laid (from a full
  5 kg bobbin on the 1 kg nozzle toward empty), then steps back up at a spool change at a random
  repetition (time-compressed: an episode of 20 parts stands for a spool's life); the nominal-best
  weights fail with a nearly full spool (above about 5.6 kg), stiffer ones meet the targets;
* ``tension``: the thread tension drifts around its 15 N operating point and jumps (tensioner
  adjustments, snags) at random repetitions, within 5-20 N. 20 N is the top of the documented
  operating range and, on this task, about where the last tied weights still meet the max-error
  target (the tension's pull is a lag error that stiffer weights reduce only so far, and stiffer
  weights soon excite the servo); the nominal-best ones fail above about 17 N;
* ``random``: every condition drawn once per ``reset`` from its range (domain randomisation):
  payload 0.5-6 kg, tension 0-20 N, friction up to the worn levels, servo 180-300 rad/s, noise
  up to 5e-5 rad. Servo loss and tension close the window of good weights from opposite sides,
  so some draws (a soft servo with a strong pull) leave no tied weights that meet the targets;
* ``shift``: one abrupt change at a random repetition: a drive replaced and commissioned softer
  (72-78 % of the bandwidth, 180-195 rad/s) and a heavier nozzle fitted (+0.5-2 kg). The tension
  is left alone: combined with a soft servo it closes the window altogether;
* ``changeover``: the line changes product at a random repetition, from the paper's core to the
  same core wound 1.5 times faster (``tetra80-fast``, a shorter cycle), under the cell's 15 N
  operating tension. At the nominal plant (no tension) every product's window contains the
  nominal-best weights; a faster cycle under tension does not.

``TetraWinding-v1`` reads its preset names from a table of its own, :data:`V1_PRESETS` (the env's
``presets`` keyword picks the table: :data:`PRESET_TABLES`). v1's window of good tied weights is
wider, and on its 1-layer task (the held-out comparison's) the magnitudes above seldom take the
plant out of it; :data:`V1_PRESETS` keeps the stories and sets the magnitudes so that, in part of the
repetitions, the nominal-best weights miss and other tied weights meet (docs/results/v1_presets.md):
a fuller spool, a cell at a higher operating tension, a softer drive after ``shift``, the fast
product with its heavier tow after ``changeover``, and a narrower ``random``. ``wear`` and ``nominal``
are v0's: no weights hold ``wear``'s worn end, so it stays a test of robustness and of harm.
"""

from __future__ import annotations

import json
import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from winding_env.conditions import LIMITS, NOMINAL, PER_JOINT_FIELDS, UNITS, Conditions
from winding_env.products import DEFAULT_PRODUCT, get_product

_FIELDS = tuple(f.name for f in fields(Conditions))
KINDS = ("step", "drift", "ramp", "walk", "jumps")
_MODES = ("set", "scale", "add")

#: Default number of repetitions after ``reset`` under a changing scenario (``nominal``: 10).
DEFAULT_EPISODE_LENGTH = 20


def _check_field(name: Any) -> str:
    if name not in _FIELDS:
        raise ValueError(f"unknown condition field {name!r}; known: {', '.join(_FIELDS)}")
    return str(name)


def _is_number(value: Any) -> bool:
    """A finite real number (numpy scalars included; bools and strings are not)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


def _check_value(spec: Any, where: str) -> Any:
    """Validate a value spec (number, six numbers, or a uniform range of either)."""
    if isinstance(spec, Mapping):
        if set(spec) != {"low", "high"}:
            raise ValueError(f"{where}: a range is {{'low': a, 'high': b}}, got keys {sorted(spec)}")
        lo, hi = _check_value(spec["low"], where), _check_value(spec["high"], where)
        if np.shape(lo) != np.shape(hi) or np.any(np.asarray(lo, dtype=float) > np.asarray(hi, dtype=float)):
            raise ValueError(f"{where}: range low must be <= high with the same shape, got {spec}")
        return {"low": lo, "high": hi}
    if isinstance(spec, bool):
        raise ValueError(f"{where}: expected a number, got {spec!r}")
    if isinstance(spec, numbers.Real):
        if not math.isfinite(spec):
            raise ValueError(f"{where}: value must be finite, got {spec!r}")
        return float(spec)
    if isinstance(spec, Sequence | np.ndarray) and not isinstance(spec, str | bytes):
        items = list(spec)
        if len(items) != 6 or not all(_is_number(v) for v in items):
            raise ValueError(f"{where}: a list value needs six finite numbers (one per joint), got {spec!r}")
        return tuple(float(v) for v in items)
    raise ValueError(f"{where}: expected a number, six numbers or {{'low', 'high'}}, got {spec!r}")


def _check_fits(name: str, spec: Any, where: str, limits: tuple[float, float] | None) -> None:
    """A checked value spec fits its field: one number for a scalar field, every value within ``limits``."""
    for v in (spec["low"], spec["high"]) if isinstance(spec, dict) else (spec,):
        if isinstance(v, tuple) and name not in PER_JOINT_FIELDS:
            raise ValueError(f"{where}: {name} takes one number, got {list(v)}")
        if limits is not None and not all(limits[0] <= x <= limits[1] for x in np.atleast_1d(v)):
            raise ValueError(f"{where}: {name} values must lie in [{limits[0]:g}, {limits[1]:g}] {UNITS[name]}, "
                             f"got {v!r}")


def _draw(spec: Any, rng: np.random.Generator) -> Any:
    if isinstance(spec, dict):
        lo, hi = np.asarray(spec["low"], dtype=float), np.asarray(spec["high"], dtype=float)
        v = rng.uniform(lo, hi)
        return float(v) if np.ndim(v) == 0 else tuple(float(x) for x in v)
    return spec


def _check_at(spec: Any, where: str) -> Any:
    if isinstance(spec, Mapping):
        if set(spec) != {"low", "high"}:
            raise ValueError(f"{where}: 'at' is an integer or {{'low': a, 'high': b}}, got {spec}")
        lo, hi = _check_at(spec["low"], where), _check_at(spec["high"], where)
        if lo > hi:
            raise ValueError(f"{where}: 'at' range low must be <= high, got {spec}")
        return {"low": lo, "high": hi}
    if isinstance(spec, bool) or not isinstance(spec, numbers.Integral) or spec < 0:
        raise ValueError(f"{where}: 'at' must be a non-negative integer repetition, got {spec!r}")
    return int(spec)


def _as_array(v: Any, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if name in PER_JOINT_FIELDS:
        return np.broadcast_to(a, (6,)).copy()
    if a.ndim != 0:
        raise ValueError(f"{name} takes one number, got {v!r}")
    return a


@dataclass(frozen=True)
class Change:
    """One change of a scenario (see the module docstring for the kinds and their keys).

    Attributes:
        kind: One of :data:`KINDS`.
        spec: The change's keys (validated; values may be ranges drawn per episode).
    """

    kind: str
    spec: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.kind, str) or self.kind not in KINDS:
            raise ValueError(f"unknown change kind {self.kind!r}; known: {', '.join(KINDS)}")
        if not isinstance(self.spec, Mapping):
            raise ValueError(f"{self.kind} change: spec must be a mapping of its keys, got {self.spec!r}")
        s = dict(self.spec)
        where = f"{self.kind} change"
        allowed = {"step": {"at", "set", "scale", "add", "product"}, "drift": {"field", "rate", "low", "high"},
                   "ramp": {"field", "end"}, "walk": {"field", "sigma", "low", "high"},
                   "jumps": {"field", "probability", "size", "low", "high"}}[self.kind]
        unknown = set(s) - allowed
        if unknown:
            raise ValueError(f"{where}: unknown key(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
        out: dict[str, Any] = {}
        if self.kind == "step":
            if "at" not in s:
                raise ValueError(f"{where}: needs 'at'")
            out["at"] = _check_at(s["at"], where)
            for mode in _MODES:
                if mode in s:
                    if not isinstance(s[mode], Mapping) or not s[mode]:
                        raise ValueError(f"{where}: '{mode}' must be a non-empty mapping of fields to values")
                    out[mode] = {_check_field(k): _check_value(v, f"{where} {mode}.{k}") for k, v in s[mode].items()}
                    for k, v in out[mode].items():  # a set value must be admissible; a scale non-negative
                        limits = {"set": LIMITS[k], "scale": (0.0, math.inf), "add": None}[mode]
                        _check_fits(k, v, f"{where} {mode}.{k}", limits)
            if "product" in s:
                get_product(s["product"])  # validates the name
                out["product"] = s["product"]
            if not any(k in out for k in (*_MODES, "product")):
                raise ValueError(f"{where}: needs at least one of 'set', 'scale', 'add', 'product'")
        else:
            if "field" not in s:
                raise ValueError(f"{where}: needs 'field'")
            out["field"] = _check_field(s["field"])
            required = {"drift": ("rate",), "ramp": ("end",), "walk": ("sigma",), "jumps": ("probability", "size")}
            for key in required[self.kind]:
                if key not in s:
                    raise ValueError(f"{where}: needs '{key}'")
            f = out["field"]
            for key in ("rate", "end", "size", "sigma", "low", "high"):
                if key in s:
                    out[key] = _check_value(s[key], f"{where} {key}")
                    limits = LIMITS[f] if key in ("end", "low", "high") else (0.0, math.inf) if key == "sigma" else None
                    _check_fits(f, out[key], f"{where} {key}", limits)
            if "low" in out and "high" in out:
                lowest = out["low"]["low"] if isinstance(out["low"], dict) else out["low"]
                highest = out["high"]["high"] if isinstance(out["high"], dict) else out["high"]
                if np.any(np.asarray(lowest, dtype=float) > np.asarray(highest, dtype=float)):
                    raise ValueError(f"{where}: low must be <= high, got low {s['low']!r}, high {s['high']!r}")
            if "probability" in s:
                p = s["probability"]
                if not (_is_number(p) and 0.0 <= p <= 1.0):
                    raise ValueError(f"{where}: probability must lie in [0, 1], got {p!r}")
                out["probability"] = float(p)
        object.__setattr__(self, "spec", out)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (the format of :meth:`Scenario.from_dict`)."""
        return json.loads(json.dumps({"kind": self.kind, **self.spec}))


def _never_happens(change: Change, episode_length: int) -> str:
    """Why ``change`` can never take effect in an episode of ``episode_length`` steps (repetitions 0 to
    ``episode_length``), or ``""`` when it can: a step whose earliest repetition lies past the last one, or
    jumps of probability or size 0. (Drifts, ramps and walks act from repetition 1 on, which every episode has.)"""
    spec = change.spec
    if change.kind == "step":
        at = spec["at"]
        earliest = at["low"] if isinstance(at, dict) else at
        if earliest > episode_length:
            return (f"its earliest repetition {earliest} lies past the episode's last one, {episode_length} "
                    f"(episode_length {episode_length})")
        return ""
    if change.kind == "jumps":
        if spec["probability"] == 0.0:
            return "its probability is 0"
        size = spec["size"]
        if all(not np.any(np.asarray(v, dtype=float)) for v in ((size["low"], size["high"]) if isinstance(size, dict)
                                                                  else (size,))):
            return "its size is 0"
    return ""


@dataclass(frozen=True)
class Scenario:
    """A seeded schedule of conditions and products over an episode.

    Attributes:
        name: Name (for tables and files).
        changes: The changes, applied in order (see the module docstring).
        base: Conditions before any change.
        product: Product of repetition 0 (a name of :data:`winding_env.products.PRODUCTS`).
        episode_length: Repetitions after ``reset`` (the env truncates after that many steps).
        description: One line for tables.
    """

    name: str
    changes: tuple[Change, ...] = ()
    base: Conditions = NOMINAL
    product: str = DEFAULT_PRODUCT
    episode_length: int = DEFAULT_EPISODE_LENGTH
    description: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"a scenario name must be a non-empty string, got {self.name!r}")
        if isinstance(self.episode_length, bool) or not isinstance(self.episode_length, int) \
                or not 1 <= self.episode_length <= 10_000:
            raise ValueError(f"episode_length must be an integer in [1, 10000], got {self.episode_length!r}")
        get_product(self.product)
        if not isinstance(self.base, Conditions):
            raise ValueError(f"base must be a winding_env.conditions.Conditions, got {self.base!r}")
        if not isinstance(self.description, str):
            raise ValueError(f"description must be a string, got {self.description!r}")
        if isinstance(self.changes, str | bytes | Mapping) or not hasattr(self.changes, "__iter__"):
            raise ValueError(f"changes must be a sequence of Change objects, got {self.changes!r}")
        object.__setattr__(self, "changes", tuple(self.changes))
        for i, c in enumerate(self.changes):
            if not isinstance(c, Change):
                raise ValueError(f"changes must be Change objects, got {c!r}")
            never = _never_happens(c, self.episode_length)
            if never:
                raise ValueError(f"scenario {self.name!r}, change {i} ({c.kind}): {never}; a change that can never "
                                 "happen is refused")

    # ------------------------------------------------------------------ data
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (the format of :meth:`from_dict`)."""
        return {"name": self.name, "description": self.description, "product": self.product,
                "episode_length": self.episode_length, "base": self.base.to_dict(),
                "changes": [c.to_dict() for c in self.changes]}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Scenario:
        """A scenario from its dict form (e.g. parsed JSON); see the module docstring.

        Raises:
            ValueError: On unknown keys or invalid values.
        """
        if not isinstance(data, Mapping):
            raise ValueError(f"a scenario's dict form must be a mapping, got {data!r}")
        allowed = {"name", "description", "product", "episode_length", "base", "changes"}
        unknown = set(data) - allowed
        if unknown:
            raise ValueError(f"unknown scenario key(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
        changes = []
        if not isinstance(data.get("changes", []), Sequence) or isinstance(data.get("changes"), str):
            raise ValueError(f"a scenario's 'changes' must be a list of changes, got {data.get('changes')!r}")
        for i, c in enumerate(data.get("changes", [])):
            if not isinstance(c, Mapping) or "kind" not in c:
                raise ValueError(f"change {i} must be a mapping with a 'kind', got {c!r}")
            changes.append(Change(str(c["kind"]), {k: v for k, v in c.items() if k != "kind"}))
        return cls(
            name=data.get("name", "custom"), changes=tuple(changes),
            base=Conditions.from_dict(data.get("base", {})),
            product=data.get("product", DEFAULT_PRODUCT),
            episode_length=data.get("episode_length", DEFAULT_EPISODE_LENGTH),
            description=str(data.get("description", "")),
        )

    @classmethod
    def from_json(cls, path: str | Path) -> Scenario:
        """Read a scenario from a JSON file."""
        return cls.from_dict(json.loads(Path(path).read_text()))

    def products(self) -> list[str]:
        """Every product the schedule can use (the base one first)."""
        names = [self.product]
        for c in self.changes:
            p = c.spec.get("product")
            if p is not None and p not in names:
                names.append(p)
        return names

    # ------------------------------------------------------------------ the schedule
    def schedule(self, rng: np.random.Generator, n_repetitions: int | None = None) -> list[tuple[Conditions, str]]:
        """Draw the conditions and product of every repetition of one episode.

        Args:
            rng: The env's seeded generator (nothing is drawn for a scenario without random values).
            n_repetitions: Repetitions to schedule (default ``episode_length + 1``: the reset's and
                every step's).

        Returns:
            ``[(conditions, product name)]``, one per repetition.

        Raises:
            ValueError: If a change drives a condition outside its physical limits.
        """
        return self.draw(rng, n_repetitions)[0]

    def draw(
        self, rng: np.random.Generator, n_repetitions: int | None = None
    ) -> tuple[list[tuple[Conditions, str]], list[bool]]:
        """:meth:`schedule`, and for each repetition whether an abrupt change (a step, a jump, a
        product switch) took effect at it: the change points a benchmark measures recovery from.
        """
        n = self.episode_length + 1 if n_repetitions is None else int(n_repetitions)
        # draw every random parameter once per episode, change by change, in order
        drawn: list[dict[str, Any]] = []
        for c in self.changes:
            d: dict[str, Any] = {}
            for key, val in c.spec.items():
                if key == "at":
                    d[key] = val if not isinstance(val, dict) else int(rng.integers(val["low"], val["high"] + 1))
                elif key in _MODES:
                    d[key] = {f: _draw(v, rng) for f, v in val.items()}
                elif key in ("rate", "end", "size", "sigma", "low", "high"):
                    d[key] = _draw(val, rng)
                else:
                    d[key] = val
            drawn.append(d)
        state = {name: _as_array(getattr(self.base, name), name) for name in _FIELDS}
        product = self.product
        rates: dict[int, np.ndarray] = {}
        out: list[tuple[Conditions, str]] = []
        abrupt: list[bool] = []
        for rep in range(n):
            changed = False
            for i, (c, d) in enumerate(zip(self.changes, drawn, strict=True)):
                if c.kind == "step":
                    if d["at"] != rep:
                        continue
                    changed = rep > 0
                    for f, v in d.get("set", {}).items():
                        state[f] = _as_array(v, f)
                    for f, v in d.get("scale", {}).items():
                        state[f] = state[f] * _as_array(v, f)
                    for f, v in d.get("add", {}).items():
                        state[f] = state[f] + _as_array(v, f)
                    product = d.get("product", product)
                    continue
                f = d["field"]
                if rep == 0:
                    if c.kind == "ramp":
                        span = max(n - 1, 1)
                        rates[i] = (_as_array(d["end"], f) - state[f]) / span
                    continue
                if c.kind in ("drift", "ramp"):
                    step = rates[i] if c.kind == "ramp" else _as_array(d["rate"], f)
                elif c.kind == "walk":
                    step = rng.normal(0.0, 1.0, np.shape(state[f])) * _as_array(d["sigma"], f)
                else:  # jumps
                    hit = rng.random() < d["probability"]
                    size = _draw(c.spec["size"], rng)  # a fresh size for every jump
                    step = _as_array(size, f) if hit else np.zeros_like(state[f])
                    changed = changed or bool(hit)
                lo = _as_array(d.get("low", LIMITS[f][0]), f)
                hi = _as_array(d.get("high", LIMITS[f][1]), f)
                state[f] = np.clip(state[f] + step, lo, hi)
            values: dict[str, Any] = {name: (tuple(float(x) for x in v) if name in PER_JOINT_FIELDS else float(v))
                                      for name, v in state.items()}
            try:
                cond = Conditions(**values)
            except ValueError as exc:
                raise ValueError(f"scenario {self.name!r}, repetition {rep}: {exc}") from exc
            out.append((cond, product))
            abrupt.append(changed)
        return out, abrupt


def _r(low: Any, high: Any) -> dict[str, Any]:
    return {"low": low, "high": high}


#: Joint-friction levels of a worn arm (base, shoulder, elbow, wrists 1-3; see winding_env.conditions).
_WORN_VISCOUS = (6.0, 6.0, 4.0, 1.0, 1.0, 1.0)
_WORN_COULOMB = (8.0, 8.0, 5.0, 1.5, 1.5, 1.5)

#: Operating thread tension of the cell, N, and the band the tensioner keeps it in (winding_env.conditions).
_TENSION = 15.0
_TENSION_BAND = (5.0, 20.0)

#: The named scenarios (see the module docstring; calibrated in docs/results/calibration.md).
PRESETS: dict[str, Scenario] = {
    "nominal": Scenario("nominal", episode_length=10, description="the paper's plant, unchanged"),
    "wear": Scenario(
        "wear",
        changes=(
            Change("ramp", {"field": "viscous_friction", "end": _r([0.5 * v for v in _WORN_VISCOUS],
                                                                      list(_WORN_VISCOUS))}),
            Change("ramp", {"field": "coulomb_friction", "end": _r([0.5 * v for v in _WORN_COULOMB],
                                                                      list(_WORN_COULOMB))}),
            Change("ramp", {"field": "servo_bandwidth", "end": _r(130.0, 160.0)}),
        ),
        description="friction rises and servo bandwidth falls over the episode",
    ),
    "spool": Scenario(
        "spool",
        base=Conditions(payload_mass=6.0),
        changes=(
            Change("ramp", {"field": "payload_mass", "end": 1.5}),
            Change("step", {"at": _r(7, 14), "set": {"payload_mass": 6.0}}),
        ),
        description="payload falls as thread is laid, a full spool at a random repetition",
    ),
    "tension": Scenario(
        "tension",
        base=Conditions(thread_tension=_TENSION),
        changes=(
            Change("walk", {"field": "thread_tension", "sigma": 1.5, "low": _TENSION_BAND[0],
                            "high": _TENSION_BAND[1]}),
            Change("jumps", {"field": "thread_tension", "probability": 0.2, "size": _r(-8.0, 8.0),
                             "low": _TENSION_BAND[0], "high": _TENSION_BAND[1]}),
        ),
        description="thread tension drifts and jumps around 15 N, within 5-20 N",
    ),
    "random": Scenario(
        "random",
        changes=(
            Change("step", {"at": 0, "set": {
                "payload_mass": _r(0.5, 6.0),
                "thread_tension": _r(0.0, _TENSION_BAND[1]),
                "viscous_friction": _r([0.0] * 6, list(_WORN_VISCOUS)),
                "coulomb_friction": _r([0.0] * 6, list(_WORN_COULOMB)),
                "servo_bandwidth": _r(180.0, 300.0),
                "joint_noise_std": _r(0.0, 5e-5),
            }}),
        ),
        description="all conditions drawn once per reset (domain randomisation)",
    ),
    "shift": Scenario(
        "shift",
        changes=(
            Change("step", {"at": _r(5, 15), "scale": {"servo_bandwidth": _r(0.72, 0.78)},
                            "add": {"payload_mass": _r(0.5, 2.0)}}),
        ),
        description="a drive replaced and tuned softer, a heavier nozzle, at a random repetition",
    ),
    "changeover": Scenario(
        "changeover",
        base=Conditions(thread_tension=_TENSION),
        changes=(Change("step", {"at": _r(5, 15), "product": "tetra80-fast"}),),
        description="the line changes product (0.2 -> 0.3 m/s) at a random repetition, at 15 N",
    ),
}


#: The v1 cell's operating thread tension, N, and its tensioner's band (a heavier tow than v0's cell; within the
#: 5-50 N per tow of winding practice, winding_env.conditions).
_V1_TENSION = 22.5
_V1_TENSION_BAND = (15.0, 26.0)

#: A full spool on v1's nozzle, kg (a 5.6 kg bobbin on the 1 kg nozzle), and what is left at the episode's end.
_V1_FULL_SPOOL = 6.6
_V1_SPOOL_END = 3.0

#: The presets of ``TetraWinding-v1`` (its ``presets="v1"``): the stories of :data:`PRESETS`, with magnitudes
#: calibrated on v1's 1-layer task (the held-out comparison's), where the window of good tied weights is wider
#: than v0's and :data:`PRESETS`' magnitudes seldom leave it. Each drifting preset but ``wear`` takes the plant where
#: the nominal-best weights (x = log10(Q/R) = 3.75 there) miss while other tied weights meet the targets, in part
#: of its repetitions (the headroom table of docs/results/v1_presets.md, on training seeds); ``wear`` is v0's,
#: whose worn end no weights hold (a test of robustness and of harm, where only a feedforward correction of the
#: reference gains). ``nominal`` is v0's.
V1_PRESETS: dict[str, Scenario] = {
    "nominal": PRESETS["nominal"],
    "wear": PRESETS["wear"],
    "spool": Scenario(
        "spool",
        base=Conditions(payload_mass=_V1_FULL_SPOOL),
        changes=(
            Change("ramp", {"field": "payload_mass", "end": _V1_SPOOL_END}),
            Change("step", {"at": _r(7, 14), "set": {"payload_mass": _V1_FULL_SPOOL}}),
        ),
        description="payload falls as thread is laid, a full spool (6.6 kg) at a random repetition",
    ),
    "tension": Scenario(
        "tension",
        base=Conditions(thread_tension=_V1_TENSION),
        changes=(
            Change("walk", {"field": "thread_tension", "sigma": 1.5, "low": _V1_TENSION_BAND[0],
                            "high": _V1_TENSION_BAND[1]}),
            Change("jumps", {"field": "thread_tension", "probability": 0.2, "size": _r(-6.0, 6.0),
                             "low": _V1_TENSION_BAND[0], "high": _V1_TENSION_BAND[1]}),
        ),
        description="thread tension drifts and jumps around 22.5 N, within 15-26 N",
    ),
    "random": Scenario(
        "random",
        changes=(
            Change("step", {"at": 0, "set": {
                "payload_mass": _r(0.5, 4.0),
                "thread_tension": _r(15.0, 26.0),
                "viscous_friction": _r([0.0] * 6, list(_WORN_VISCOUS)),
                "coulomb_friction": _r([0.0] * 6, list(_WORN_COULOMB)),
                "servo_bandwidth": _r(230.0, 300.0),
                "joint_noise_std": _r(0.0, 5e-5),
            }}),
        ),
        description="all conditions drawn once per reset (domain randomisation)",
    ),
    "shift": Scenario(
        "shift",
        changes=(
            Change("step", {"at": _r(5, 15), "scale": {"servo_bandwidth": _r(0.64, 0.68)},
                            "add": {"payload_mass": _r(0.5, 1.5)}}),
        ),
        description="a drive replaced and tuned softer (160-170 rad/s), a heavier nozzle, at a random repetition",
    ),
    "changeover": Scenario(
        "changeover",
        base=Conditions(thread_tension=_TENSION),
        changes=(Change("step", {"at": _r(5, 15), "product": "tetra80-fast",
                                 "set": {"thread_tension": _r(22.0, 23.5)}}),),
        description="the line changes product (0.2 -> 0.3 m/s, a heavier tow at 22-23.5 N) at a random repetition",
    ),
}


#: The preset tables by name: the presets an env reads a scenario name from (its ``presets`` keyword;
#: ``TetraWinding-v1`` reads ``"v1"``). Every table holds the same names.
PRESET_TABLES: dict[str, dict[str, Scenario]] = {"v0": PRESETS, "v1": V1_PRESETS}


def preset_table(presets: str) -> dict[str, Scenario]:
    """The preset table ``presets`` (a name of :data:`PRESET_TABLES`).

    Raises:
        ValueError: On an unknown table.
    """
    if not isinstance(presets, str) or presets not in PRESET_TABLES:
        raise ValueError(f"presets must be one of {', '.join(PRESET_TABLES)}, got {presets!r}")
    return PRESET_TABLES[presets]


def get_scenario(scenario: str | Scenario | Mapping[str, Any], presets: str = "v0") -> Scenario:
    """A scenario by preset name (from the table ``presets`` of :data:`PRESET_TABLES`), a :class:`Scenario`, or
    its dict form.

    Raises:
        ValueError: On an unknown name or table, or an invalid definition.
    """
    table = preset_table(presets)
    if isinstance(scenario, Scenario):
        return scenario
    if isinstance(scenario, Mapping):
        return Scenario.from_dict(scenario)
    if not isinstance(scenario, str) or scenario not in table:
        raise ValueError(f"unknown scenario {scenario!r}; presets: {', '.join(table)} "
                         "(or pass a winding_env.scenarios.Scenario or its dict form)")
    return table[scenario]
