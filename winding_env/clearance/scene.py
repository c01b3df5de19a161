"""The PyBullet kinematic scene that measures clearances along a joint path: robot, nozzle and cores.

A :class:`ClearanceScene` owns its own PyBullet DIRECT client (no gravity, never stepped): one
cylinder body per collision cylinder of the shipped URDF (base to wrist 3) and two for the
nozzle's body and tip on ``tool0`` (:func:`.shapes.robot_cylinders`), and one convex-hull body
per core (the tetrahedron of its vertices). :meth:`ClearanceScene.check` replays a joint path,
putting each cylinder where the URDF's kinematics place it at a sample (:func:`.shapes.segments`,
``resetBasePositionAndOrientation``; ``tests/test_clearance.py`` holds these placements to
PyBullet's own of the URDF), and answers from ``pybullet.getClosestPoints``:

* **core clearance**: the smallest signed distance (negative: penetration depth) from any robot
  link or the nozzle body to the core, with its sample and link;
* **tip clearance**: the same for the thread-contact tip, which works next to the core by design
  (reported, never a collision);
* **self clearance**: the smallest signed distance over :data:`SELF_PAIRS`;
* the **first** and the **worst** collision: the first sample at which a link or the body
  penetrates the core or two checked links overlap, and the deepest penetration.

Only the queries that a cheap lower bound cannot rule out are made (:mod:`.shapes`,
:mod:`.search`); the results are those of querying every sample, bit for bit
(``tests/test_clearance.py`` holds them equal). The collision margins are set to zero, so the
shapes are the exact cylinders and tetrahedra (Bullet's default 1 mm margin would inflate the
hull and round the cylinders' rims, and it cannot be changed on a URDF link's shape: hence
bodies, not a loaded robot); the test holds hand-computed distances to 20 um.

Checked pairs: every pair of links with a collision shape that are not neighbours in the
chain, except seven pairs inside the wrist, whose coarse cylinders (60 mm housings on 0.12 m
wrist links) sit against each other by construction whatever the task does: forearm-wrist 2,
wrist 1-wrist 3, and wrist 1, wrist 2 and wrist 3 against the nozzle and its tip (the
planner's capsules leave out the same kind of pair). 21 pairs remain.
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pybullet as pb
from numpy.typing import NDArray

from winding_env.clearance import search
from winding_env.clearance.shapes import (
    NOZZLE_LINK,
    TIP_LINK,
    capsule_pair_bounds,
    fixed_core_bounds,
    refined_core_bounds,
    refined_pair_bounds,
    robot_cylinders,
    segments,
    sphere_core_bounds,
    sphere_pair_bounds,
)
from winding_env.geometry import Nozzle

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)

#: Query range, m: every body of the scene is nearer than this, so every query returns its distance.
FAR = 10.0
#: Allowance for the GJK tolerance when a bound rules a query out, m.
SLACK = 1e-4

_WRIST = ("wrist_1_link", "wrist_2_link", "wrist_3_link")
#: Link pairs left out of the self clearance (see the module docstring).
SKIPPED_PAIRS: frozenset[frozenset[str]] = frozenset(
    [frozenset(("forearm_link", "wrist_2_link")), frozenset(("wrist_1_link", "wrist_3_link"))]
    + [frozenset((w, tool)) for w in _WRIST for tool in (NOZZLE_LINK, TIP_LINK)
       if (w, tool) != ("wrist_3_link", NOZZLE_LINK)]
)


@dataclass(frozen=True)
class Collision:
    """A penetration.

    Attributes:
        sample: Sample index in the joint path.
        link: The penetrating link (``"nozzle"`` for the nozzle body).
        other: ``"core"``, or the other link of a self-collision.
        depth: Penetration depth, m (positive).
    """

    sample: int
    link: str
    other: str
    depth: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready, the depth in mm."""
        return {"sample": self.sample, "link": self.link, "with": self.other, "depth_mm": 1e3 * self.depth}


@dataclass(frozen=True)
class ClearanceReport:
    """The clearances of one joint path (distances in m, negative inside; samples index the path).

    Attributes:
        core: Smallest distance from a link or the nozzle body to the core.
        core_sample: Its sample.
        core_link: Its link.
        tip: Smallest distance from the thread-contact tip to the core.
        tip_sample: Its sample.
        self_clearance: Smallest distance over the checked link pairs.
        self_sample: Its sample.
        self_pair: Its two links.
        first_collision: The first penetration (core before self at the same sample), or None.
        worst_collision: The deepest penetration, or None.
        queries: PyBullet closest-point queries made.
    """

    core: float
    core_sample: int
    core_link: str
    tip: float
    tip_sample: int
    self_clearance: float
    self_sample: int
    self_pair: tuple[str, str]
    first_collision: Collision | None
    worst_collision: Collision | None
    queries: int

    def to_info(self) -> dict[str, Any]:
        """JSON-ready summary, distances in mm."""
        return {"core_mm": 1e3 * self.core, "core_link": self.core_link, "core_sample": self.core_sample,
                "tip_core_mm": 1e3 * self.tip, "tip_sample": self.tip_sample,
                "self_mm": 1e3 * self.self_clearance, "self_pair": list(self.self_pair),
                "self_sample": self.self_sample}


def _core_bound(bound: Callable[..., FloatArray], seg: FloatArray, radii: FloatArray, vertices: FloatArray,
                where: tuple[NDArray[np.intp], ...], level: float) -> FloatArray:
    extra = {"level": level} if bound is refined_core_bounds else {}
    return bound(seg[where], radii[where[1]], vertices, **extra)


def _pair_bound(bound: Callable[..., FloatArray], sa: FloatArray, ra: FloatArray, sb: FloatArray, rb: FloatArray,
                where: tuple[NDArray[np.intp], ...], level: float) -> FloatArray:
    extra = {"level": level} if bound is refined_pair_bounds else {}
    return bound(sa[where], ra[where[1]], sb[where], rb[where[1]], **extra)


def _poses(seg: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Centres (..., 3) and quaternions (..., 4, PyBullet's x y z w) of cylinders along the axes ``seg`` (..., 2, 3).

    A PyBullet cylinder lies along its z axis; the quaternion turns z onto the axis (half-way
    vector), by half a turn about x where the axis points down.
    """
    u = seg[..., 1, :] - seg[..., 0, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        u = u / np.linalg.norm(u, axis=-1, keepdims=True)
    quat = np.stack([-u[..., 1], u[..., 0], np.zeros_like(u[..., 0]), 1.0 + u[..., 2]], axis=-1)
    norm = np.linalg.norm(quat, axis=-1, keepdims=True)
    flip = np.broadcast_to(np.array([1.0, 0.0, 0.0, 0.0]), quat.shape)
    with np.errstate(invalid="ignore", divide="ignore"):
        quat = np.where(norm > 1e-9, quat / norm, flip)
    return 0.5 * (seg[..., 0, :] + seg[..., 1, :]), quat


class ClearanceScene:
    """Robot, nozzle and cores in a PyBullet client of their own (see the module docstring).

    Args:
        nozzle: The tool's collision geometry (None: :class:`~winding_env.geometry.Nozzle`'s defaults).
        tcp_offset: TCP in the flange frame, m (the nozzle runs from the flange to it).

    Raises:
        ValueError: On a ``nozzle`` that is not a :class:`~winding_env.geometry.Nozzle`, a
            ``tcp_offset`` that is not three finite numbers, or one not longer than the tip.
    """

    def __init__(self, nozzle: Nozzle | None = None, tcp_offset: tuple[float, ...] = (0.0, 0.0, 0.1)) -> None:
        self.nozzle = Nozzle() if nozzle is None else nozzle
        if not isinstance(self.nozzle, Nozzle):
            raise ValueError(f"nozzle must be a winding_env.geometry.Nozzle, got {nozzle!r}")
        offset = np.asarray(tcp_offset, dtype=float)
        if offset.shape != (3,) or not np.all(np.isfinite(offset)):
            raise ValueError(f"tcp_offset must be three finite coordinates in m, got {tcp_offset!r}")
        self.tcp_offset: tuple[float, float, float] = (float(offset[0]), float(offset[1]), float(offset[2]))
        self.cylinders = robot_cylinders(self.nozzle, self.tcp_offset)
        self.radii = np.array([c.radius for c in self.cylinders])
        names = [c.link for c in self.cylinders]
        self.link_names: tuple[str, ...] = tuple(names)
        self.tip_item = names.index(TIP_LINK)
        self.core_items = tuple(i for i in range(len(names)) if i != self.tip_item)
        self.pairs: tuple[tuple[int, int], ...] = tuple(
            (i, j) for i in range(len(names)) for j in range(i + 2, len(names))
            if frozenset((names[i], names[j])) not in SKIPPED_PAIRS)
        self._client: int | None = None
        self._connect()

    # ------------------------------------------------------------------ PyBullet
    def _connect(self) -> None:
        cid = pb.connect(pb.DIRECT)
        if cid < 0:
            raise RuntimeError("could not start a PyBullet DIRECT client for the clearance scene")
        self._client = cid
        self._bodies = []
        for cyl in self.cylinders:
            shape = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=cyl.radius,
                                            height=float(np.linalg.norm(np.subtract(cyl.end, cyl.start))),
                                            physicsClientId=cid)
            body = pb.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape, physicsClientId=cid)
            # exact shapes: Bullet's default 1 mm margin rounds a cylinder's rims (and inflates a hull)
            pb.changeDynamics(body, -1, collisionMargin=0.0, physicsClientId=cid)
            self._bodies.append(body)
        self._cores: dict[bytes, int] = {}
        self._posed: list[tuple[int, int] | None] = [None] * len(self._bodies)
        self._path = 0  # which placement the bodies' poses come from, with _poses

    def _require_client(self) -> int:
        if self._client is None:
            raise RuntimeError("the clearance scene is closed")
        if not pb.isConnected(physicsClientId=self._client):
            logger.warning("the clearance scene's PyBullet client %d died: starting a new one", self._client)
            self._connect()
        assert self._client is not None
        return self._client

    def _core(self, vertices: FloatArray) -> int:
        """The core body of ``vertices`` (made on first use)."""
        cid = self._require_client()
        key = np.ascontiguousarray(vertices, dtype=float).tobytes()
        if key not in self._cores:
            shape = pb.createCollisionShape(pb.GEOM_MESH, vertices=np.asarray(vertices, dtype=float).tolist(),
                                            physicsClientId=cid)
            body = pb.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape, physicsClientId=cid)
            pb.changeDynamics(body, -1, collisionMargin=0.0, physicsClientId=cid)
            self._cores[key] = body
        return self._cores[key]

    def _load_path(self, seg: FloatArray) -> None:
        """Take the cylinders' axes ``seg`` (K, n, 2, 3) as the placements that :meth:`_place` puts bodies at."""
        self._path += 1
        self._centres, self._quaternions = _poses(seg)

    def _place(self, item: int, k: int) -> None:
        if self._posed[item] != (self._path, k):
            pb.resetBasePositionAndOrientation(self._bodies[item], self._centres[k, item].tolist(),
                                               self._quaternions[k, item].tolist(),
                                               physicsClientId=self._require_client())
            self._posed[item] = (self._path, k)

    def set_q(self, q: FloatArray) -> None:
        """Put every body at the joint positions ``q`` (6,)."""
        self._load_path(segments(np.asarray(q, dtype=float).reshape(1, 6), self.cylinders))
        for item in range(len(self._bodies)):
            self._place(item, 0)

    def _closest(self, body_a: int, body_b: int) -> float:
        points = pb.getClosestPoints(body_a, body_b, FAR, physicsClientId=self._require_client())
        return min(p[8] for p in points) if points else math.inf

    def core_distance(self, item: int, vertices: FloatArray) -> float:
        """Signed distance from cylinder ``item`` to the core at the current placement, m."""
        return self._closest(self._bodies[item], self._core(vertices))

    def pair_distance(self, pair: tuple[int, int]) -> float:
        """Signed distance between the cylinders of ``pair`` at the current placement, m."""
        return self._closest(self._bodies[pair[0]], self._bodies[pair[1]])

    # ------------------------------------------------------------------ joint paths
    def distances(self, q: FloatArray, vertices: FloatArray) -> dict[str, FloatArray]:
        """Every distance at every sample (no pruning): ``core`` (K, n_core), ``tip`` (K,), ``self`` (K, n_pairs)."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        out = {"core": np.full((len(q), len(self.core_items)), np.nan), "tip": np.full(len(q), np.nan),
               "self": np.full((len(q), len(self.pairs)), np.nan)}
        finite = np.all(np.isfinite(q), axis=1)
        self._load_path(segments(np.where(finite[:, None], q, 0.0), self.cylinders))
        for k in np.flatnonzero(finite).tolist():
            for item in range(len(self._bodies)):
                self._place(item, k)
            out["core"][k] = [self.core_distance(i, vertices) for i in self.core_items]
            out["tip"][k] = self.core_distance(self.tip_item, vertices)
            out["self"][k] = [self.pair_distance(p) for p in self.pairs]
        return out

    def check(self, q: FloatArray, vertices: FloatArray) -> ClearanceReport:
        """The clearances and collisions of the joint path ``q`` (K, 6) around the core ``vertices`` (4, 3).

        Raises:
            ValueError: If ``q`` is not (K, 6) with K >= 1 or ``vertices`` not (4, 3), or no row of
                ``q`` is finite.
        """
        q = np.asarray(q, dtype=float)
        vertices = np.asarray(vertices, dtype=float)
        if q.ndim != 2 or q.shape[1] != 6 or q.shape[0] < 1:
            raise ValueError(f"q must be a (K, 6) joint path, got shape {q.shape}")
        if vertices.shape != (4, 3) or not np.all(np.isfinite(vertices)):
            raise ValueError(f"vertices must be a finite (4, 3) array, got shape {vertices.shape}")
        finite = np.all(np.isfinite(q), axis=1)
        if not np.any(finite):
            raise ValueError("the joint path has no finite row")
        seg = segments(np.where(finite[:, None], q, 0.0), self.cylinders)
        self._load_path(seg)
        seg[~finite] = np.nan  # their bounds are nan, read as +inf: never queried
        memo: dict[tuple[int, int, int], float] = {}
        items = {0: list(self.core_items), 1: [self.tip_item]}

        def exact(kind: int) -> Callable[[int, int], float]:
            def value(k: int, i: int) -> float:
                if (kind, k, i) not in memo:
                    bodies = self.pairs[i] if kind == 2 else (items[kind][i],)
                    for item in bodies:
                        self._place(item, k)
                    memo[kind, k, i] = (self.pair_distance(self.pairs[i]) if kind == 2
                                        else self.core_distance(items[kind][i], vertices))
                return memo[kind, k, i]
            return value

        lower = sphere_core_bounds(seg, self.radii, vertices)
        found = {}
        for kind, cols in items.items():
            sub, radii = seg[:, cols], self.radii[cols]
            found[kind] = self._search(lower[:, cols], exact(kind), [
                functools.partial(_core_bound, bound, sub, radii, vertices)
                for bound in (fixed_core_bounds, refined_core_bounds)])
        ia, ib = [p[0] for p in self.pairs], [p[1] for p in self.pairs]
        sa, sb, ra, rb = seg[:, ia], seg[:, ib], self.radii[ia], self.radii[ib]
        found[2] = self._search(sphere_pair_bounds(seg, self.radii, self.pairs), exact(2), [
            functools.partial(_pair_bound, bound, sa, ra, sb, rb)
            for bound in (capsule_pair_bounds, refined_pair_bounds)])
        (core, core_lb), (tip, _), (own, own_lb) = found[0], found[1], found[2]
        names = self.link_names

        def link(i: int) -> str:
            return names[self.core_items[i]]

        def pair(i: int) -> tuple[str, str]:
            return names[self.pairs[i][0]], names[self.pairs[i][1]]

        hits: list[tuple[int, int, Collision]] = []
        if core.value < 0.0:
            first = search.first_below(core_lb, exact(0), 0.0, SLACK)
            assert first is not None  # the minimum is below 0
            hits.append((first.sample, 0, Collision(first.sample, link(first.item), "core", -first.value)))
        if own.value < 0.0:
            first = search.first_below(own_lb, exact(2), 0.0, SLACK)
            assert first is not None
            hits.append((first.sample, 1, Collision(first.sample, *pair(first.item), -first.value)))
        worst = None
        if min(core.value, own.value) < 0.0:
            worst = (Collision(core.sample, link(core.item), "core", -core.value) if core.value <= own.value
                     else Collision(own.sample, *pair(own.item), -own.value))
        return ClearanceReport(
            core=core.value, core_sample=core.sample, core_link=link(core.item), tip=tip.value,
            tip_sample=tip.sample, self_clearance=own.value, self_sample=own.sample, self_pair=pair(own.item),
            first_collision=min(hits, key=lambda h: h[:2])[2] if hits else None, worst_collision=worst,
            queries=len(memo),
        )

    @staticmethod
    def _search(lower: FloatArray, exact: Callable[[int, int], float],
                refiners: list[Callable[..., FloatArray]]) -> tuple[search.Hit, FloatArray]:
        """The exact minimum under the cheap bounds ``lower``, tightened where they leave a doubt.

        Before each refiner, the entry of the smallest bound so far is queried: no entry whose
        bound exceeds that value (plus :data:`SLACK`, the level) can hold the minimum, so only the
        others get the tighter (and dearer) bounds of the refiner, called with the ``(samples,
        items)`` index arrays of those entries and the level.

        Returns:
            The minimum and the bounds used (for :func:`search.first_below`).
        """
        lower = np.where(np.isnan(lower), math.inf, lower)
        for refine in refiners:
            k0, i0 = np.unravel_index(int(np.argmin(lower)), lower.shape)
            level = exact(int(k0), int(i0)) + SLACK
            doubt: tuple[NDArray[np.intp], ...] = np.nonzero(lower <= level)
            lower[doubt] = np.maximum(lower[doubt], refine(doubt, level))
        hit = search.minimum(lower, exact, SLACK)
        assert hit is not None  # some row is finite
        return hit, lower

    def close(self) -> None:
        """Disconnect the client (idempotent)."""
        if self._client is not None:
            if pb.isConnected(physicsClientId=self._client):
                pb.disconnect(physicsClientId=self._client)
            self._client = None
