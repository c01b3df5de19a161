"""The two ways of computing a repetition's clearances, timed against each other on the same repetitions.

(a) **In the plant's own client, at every control sample.** The core and the nozzle are added to
the plant's PyBullet world (static bodies that collide with nothing, so the dynamics are left
alone: :func:`time_methods` checks the joint trajectory stays bit-identical), and after every
control step the nozzle is put on the flange and every distance is queried: each robot link,
the nozzle body and the tip to the core, and every checked pair (:data:`.scene.SKIPPED_PAIRS`).
The plant's links are the convex hulls PyBullet makes of the URDF's cylinders.

(b) **In a kinematic client of its own, replaying the logged joint path**
(:class:`.scene.ClearanceScene`), either querying every distance at every sample (*full*) or
only those a bound cannot rule out (*pruned*, :meth:`.scene.ClearanceScene.check`, whose
results equal the full query's).

(a) is timed as the plant replaying the repetition's commands with the queries minus the same
replay without them; (b) as the scene's calls. Wall-clock medians over the repetitions, in ms
per repetition; a loaded machine inflates all of them alike.

Run::

    python -c "from agents.readings.clearance_timing import time_methods; print(time_methods())"
"""

from __future__ import annotations

import time
from typing import Any

import gymnasium as gym
import numpy as np
import pybullet as pb
from numpy.typing import NDArray

import winding_env  # noqa: F401  (registers the ids)
from winding_env.clearance.scene import ClearanceScene
from winding_env.clearance.shapes import robot_cylinders
from winding_env.geometry import Nozzle
from winding_env.plant import PlantConfig, PybulletPlant

FloatArray = NDArray[np.float64]


class _PlantProbe:
    """Way (a): the core and the nozzle in a plant's client, every distance queried at its current state."""

    def __init__(self, plant: PybulletPlant, scene: ClearanceScene, vertices: FloatArray) -> None:
        cid = plant.client_id
        assert cid is not None
        self._cid = cid
        bodies = [pb.getBodyUniqueId(i, physicsClientId=cid) for i in range(pb.getNumBodies(physicsClientId=cid))]
        self._robot = next(b for b in bodies if pb.getBodyInfo(b, physicsClientId=cid)[1] == b"ur10e")
        names = {pb.getJointInfo(self._robot, j, physicsClientId=cid)[12].decode(): j
                 for j in range(pb.getNumJoints(self._robot, physicsClientId=cid))} | {"base_link": -1}
        self._flange = names["tool0"]
        core = pb.createMultiBody(0.0, pb.createCollisionShape(pb.GEOM_MESH, vertices=vertices.tolist(),
                                                               physicsClientId=cid), physicsClientId=cid)
        self._core = core
        self._tool = []
        for cyl in robot_cylinders(scene.nozzle, scene.tcp_offset)[-2:]:
            start, end = np.array(cyl.start), np.array(cyl.end)
            shape = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=cyl.radius,
                                            height=float(np.linalg.norm(end - start)),
                                            collisionFramePosition=(0.5 * (start + end)).tolist(), physicsClientId=cid)
            self._tool.append(pb.createMultiBody(0.0, shape, physicsClientId=cid))
        for body in (core, *self._tool):  # collide with nothing: the plant's dynamics stay as they are
            pb.setCollisionFilterGroupMask(body, -1, 0, 0, physicsClientId=cid)
        self._links = [names[n] for n in scene.link_names[:-2]]
        link_names = scene.link_names
        self._pairs = [(link_names[a], link_names[b]) for a, b in scene.pairs]
        self._ids = {n: names[n] for n in link_names[:-2]}

    def query(self) -> float:
        """Every distance at the plant's state; returns their minimum (to keep the work honest)."""
        cid = self._cid
        state = pb.getLinkState(self._robot, self._flange, computeForwardKinematics=True, physicsClientId=cid)
        for body in self._tool:
            pb.resetBasePositionAndOrientation(body, state[4], state[5], physicsClientId=cid)
        values = []
        for link in self._links:
            values += [p[8] for p in pb.getClosestPoints(self._robot, self._core, 10.0, linkIndexA=link,
                                                          physicsClientId=cid)]
        for body in self._tool:
            values += [p[8] for p in pb.getClosestPoints(body, self._core, 10.0, physicsClientId=cid)]
        tool = dict(zip(("nozzle", "nozzle_tip"), self._tool, strict=True))
        for a, b in self._pairs:
            if b in tool:
                points = pb.getClosestPoints(tool[b], self._robot, 10.0, linkIndexB=self._ids[a], physicsClientId=cid)
            else:
                points = pb.getClosestPoints(self._robot, self._robot, 10.0, linkIndexA=self._ids[a],
                                             linkIndexB=self._ids[b], physicsClientId=cid)
            values += [p[8] for p in points]
        return min(values)


def _replay(plant: PybulletPlant, q0: FloatArray, u: FloatArray, probe: _PlantProbe | None) -> tuple[FloatArray, float]:
    plant.reset(q0)
    q = np.empty((len(u) + 1, 6))
    q[0] = plant.q
    start = time.perf_counter()
    for k, uk in enumerate(u):
        q[k + 1] = plant.step(uk).q
        if probe is not None:
            probe.query()
    return q, time.perf_counter() - start


def time_methods(repetitions: int = 3, q_weight: float = 10**1.75, r_weight: float = 10**-1.75,
                 env_kwargs: dict[str, Any] | None = None) -> dict[str, Any]:
    """Time (a) and (b) on ``repetitions`` runs of the same repetition (nominal conditions, seed 0).

    Returns:
        Medians in ms per repetition: ``repetition`` (the closed loop itself, for scale),
        ``a_in_plant`` (way a), ``b_full`` and ``b_pruned`` (way b); ``samples``; and
        ``a_keeps_dynamics`` (the replays with and without the queries give the logged joints
        bit for bit).

    Raises:
        ValueError: If ``repetitions`` < 1.
    """
    if repetitions < 1:
        raise ValueError(f"repetitions must be >= 1, got {repetitions}")
    env = gym.make("TetraWinding-v0", **(env_kwargs or {}))
    scene = ClearanceScene(Nozzle(), env.unwrapped.task_data.task.tcp_offset)  # type: ignore[attr-defined]
    plant = PybulletPlant(PlantConfig(), np.array(scene.tcp_offset))
    times: dict[str, list[float]] = {"repetition": [], "a_in_plant": [], "b_full": [], "b_pruned": []}
    same = True
    try:
        vertices = env.unwrapped.core.vertices  # type: ignore[attr-defined]
        probe = _PlantProbe(plant, scene, vertices)
        for _ in range(repetitions):
            start = time.perf_counter()
            _, info = env.reset(seed=0, options={"Q": [q_weight] * 3, "R": [r_weight] * 6})
            times["repetition"].append(time.perf_counter() - start)
            traj = info["trajectory"]
            q_plain, plain = _replay(plant, traj["q"][0], traj["u"], None)
            q_probed, probed = _replay(plant, traj["q"][0], traj["u"], probe)
            same = same and np.array_equal(q_plain, traj["q"]) and np.array_equal(q_probed, traj["q"])
            times["a_in_plant"].append(probed - plain)
            start = time.perf_counter()
            scene.distances(traj["q"], vertices)
            times["b_full"].append(time.perf_counter() - start)
            start = time.perf_counter()
            scene.check(traj["q"], vertices)
            times["b_pruned"].append(time.perf_counter() - start)
    finally:
        plant.close()
        scene.close()
        env.close()
    out: dict[str, Any] = {name: 1e3 * float(np.median(values)) for name, values in times.items()}
    out["samples"] = int(len(traj["q"]))
    out["a_keeps_dynamics"] = bool(same)
    return out
