"""The clearance truth of winding_env.clearance: PyBullet bodies of the robot, the nozzle and the core.

Hand-computed placements (the tool into the core, the tool above the apex, a folded elbow), the
bounds that spare queries against the queries themselves, the pruned search against the full
one, determinism, and the env's KPIs and infos on TetraWinding-v0.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import winding_env  # noqa: F401  (registers the ids)
from winding_env import robot
from winding_env.clearance import SKIPPED_PAIRS, ClearanceScene, search, shapes
from winding_env.clearance.scene import SLACK
from winding_env.geometry import Nozzle, TetrahedralCore, contact_waypoints
from winding_env.kpi import CLEARANCE_KPIS, clearance_kpis
from winding_env.reference import Q_HOME, TOOL_DOWN, tcp_to_flange

CORE = TetrahedralCore()
TCP = (0.0, 0.0, 0.1)


@pytest.fixture(scope="module")
def scene():
    s = ClearanceScene(Nozzle(), TCP)
    yield s
    s.close()


def tool_down_at(tcp: np.ndarray) -> np.ndarray:
    """Joint angles that put the TCP at ``tcp`` with the nozzle pointing down."""
    pose = tcp_to_flange(np.asarray(tcp, dtype=float), np.array(TCP), np.array(TOOL_DOWN))[0]
    lim = robot.joint_limits()
    q = robot.ik_closest(pose, np.array(Q_HOME), q_min=lim.q_min, q_max=lim.q_max)
    assert q is not None
    return q


APEX_CONTACT = contact_waypoints(CORE, [0], 0.015)[0]  # the TCP 15 mm above the apex, where winding starts
Q_CLEAR = tool_down_at(APEX_CONTACT)
Q_INTO_CORE = tool_down_at(np.array(CORE.center))  # TCP at the core's centroid: the nozzle runs up through the apex
Q_FOLDED = np.array([0.0, -np.pi / 2, 3.0, -np.pi / 2, -np.pi / 2, 0.0])  # elbow folded: wrist 1 into the upper arm


def test_tool_placed_into_the_core_is_caught_and_the_nozzle_named(scene):
    report = scene.check(Q_INTO_CORE[None], CORE.vertices)
    assert report.core < -0.005  # the body runs 15-49 mm above the centroid, inside the solid
    assert report.core_link == "nozzle"
    assert report.first_collision is not None and report.worst_collision is not None
    assert (report.first_collision.link, report.first_collision.other) == ("nozzle", "core")
    assert report.worst_collision.depth == pytest.approx(-report.core)
    assert report.tip < 0.0  # the tip is inside too: reported, but it is not what names the collision
    # the geometry agrees: a point of the body's axis lies inside the solid
    flange = robot.flange_pose(Q_INTO_CORE)
    assert CORE.contains(flange[:3, 3] + flange[:3, :3] @ np.array([0.0, 0.0, 0.06]))[0]


def test_tool_above_the_apex_is_clear_by_the_hand_computed_distances(scene):
    report = scene.check(Q_CLEAR[None], CORE.vertices)
    # TCP 15 mm straight above the apex; the body ends 15 mm above the TCP (the 10 mm radius rim
    # is farther from the apex than the end face's centre): 30 mm and 15 mm.
    assert report.core == pytest.approx(0.030, abs=2e-5)
    assert report.core_link == "nozzle"
    assert report.tip == pytest.approx(0.015, abs=2e-5)
    assert report.first_collision is None and report.worst_collision is None
    assert report.self_clearance > 0.02


def test_the_cylinders_rims_are_sharp(scene):
    # The core moved 13 mm sideways: its apex is 3 mm outside the body's rim (radius 10 mm) and
    # 30 mm below it, and 10 mm outside the tip's (radius 3 mm), 15 mm below its end.
    c = CORE.center
    moved = TetrahedralCore(center=(c[0] + 0.013, c[1], c[2]))
    report = scene.check(Q_CLEAR[None], moved.vertices)
    assert report.core == pytest.approx(np.hypot(0.003, 0.030), abs=2e-5)
    assert report.tip == pytest.approx(np.hypot(0.010, 0.015), abs=2e-5)


def test_folded_elbow_overlaps_upper_arm_and_wrist(scene):
    report = scene.check(Q_FOLDED[None], CORE.vertices)
    assert report.self_clearance < -0.02
    assert set(report.self_pair) == {"upper_arm_link", "wrist_1_link"}
    assert report.first_collision is not None
    assert {report.first_collision.link, report.first_collision.other} == {"upper_arm_link", "wrist_1_link"}
    assert scene.check(np.array([Q_HOME]), CORE.vertices).self_clearance > 0.05  # unfolded: clear


def test_checked_pairs_are_the_non_neighbours_outside_the_wrist(scene):
    names = scene.link_names
    pairs = {frozenset((names[a], names[b])) for a, b in scene.pairs}
    assert len(pairs) == 21 and not pairs & SKIPPED_PAIRS
    assert frozenset(("upper_arm_link", "nozzle")) in pairs and frozenset(("forearm_link", "nozzle")) in pairs
    assert all(abs(names.index(a) - names.index(b)) > 1 for a, b in map(tuple, pairs))


def _path() -> np.ndarray:
    """40 samples from the clear placement into the core and on to the folded elbow."""
    s = np.linspace(0.0, 1.0, 20)[:, None]
    return np.vstack([Q_CLEAR + s * (Q_INTO_CORE - Q_CLEAR), Q_INTO_CORE + s * (Q_FOLDED - Q_INTO_CORE)])


def test_pruned_search_equals_every_query_bit_for_bit(scene):
    q = _path()
    report = scene.check(q, CORE.vertices)
    full = scene.distances(q, CORE.vertices)
    k, i = np.unravel_index(np.argmin(full["core"]), full["core"].shape)
    assert (report.core, report.core_sample) == (full["core"][k, i], k)
    assert report.core_link == scene.link_names[scene.core_items[i]]
    assert (report.tip, report.tip_sample) == (full["tip"].min(), int(np.argmin(full["tip"])))
    ks, js = np.unravel_index(np.argmin(full["self"]), full["self"].shape)
    assert (report.self_clearance, report.self_sample) == (full["self"][ks, js], ks)
    first = min(int(np.flatnonzero(np.any(full["core"] < 0, axis=1))[0]),
                int(np.flatnonzero(np.any(full["self"] < 0, axis=1))[0]))
    assert report.first_collision is not None and report.first_collision.sample == first
    assert report.queries < full["core"].size + full["tip"].size + full["self"].size


def test_results_are_deterministic_across_scenes_and_query_histories(scene):
    q = _path()
    first = scene.check(q, CORE.vertices)
    scene.check(q[::-1], CORE.vertices)  # another history in between
    other = ClearanceScene(Nozzle(), TCP)
    try:
        assert scene.check(q, CORE.vertices) == first == other.check(q, CORE.vertices)
    finally:
        other.close()


def test_every_bound_is_below_the_engine_distance(scene):
    rng = np.random.default_rng(3)
    lim = robot.joint_limits()
    q = rng.uniform(np.maximum(lim.q_min, -np.pi), np.minimum(lim.q_max, np.pi), (60, 6))
    q = np.vstack([q, _path()])
    # cores put near the flange of each sample, so that the near bounds are exercised
    full = {}
    for k, qk in enumerate(q):
        flange = robot.flange_pose(qk)
        core = TetrahedralCore(center=tuple(flange[:3, 3] + flange[:3, :3] @ np.array([0.03, 0.0, 0.12])))
        d = scene.distances(qk[None], core.vertices)
        seg = shapes.segments(qk[None], scene.cylinders)
        radii = scene.radii
        items = list(scene.core_items) + [scene.tip_item]
        exact = np.concatenate([d["core"][0], d["tip"]])
        one = seg[0, items]
        for bound in (shapes.sphere_core_bounds(seg, radii, core.vertices)[0, items],
                      shapes.fixed_core_bounds(one, radii[items], core.vertices),
                      shapes.refined_core_bounds(one, radii[items], core.vertices)):
            assert np.all(bound <= exact + SLACK), k
        full[k] = d["self"][0]
    seg = shapes.segments(q, scene.cylinders)
    exact = np.array([full[k] for k in range(len(q))])
    ia, ib = [p[0] for p in scene.pairs], [p[1] for p in scene.pairs]
    sa, sb = seg[:, ia].reshape(-1, 2, 3), seg[:, ib].reshape(-1, 2, 3)
    ra, rb = np.tile(scene.radii[ia], len(q)), np.tile(scene.radii[ib], len(q))
    refined = shapes.refined_pair_bounds(sa, ra, sb, rb).reshape(exact.shape)
    for bound in (shapes.sphere_pair_bounds(seg, scene.radii, scene.pairs),
                  shapes.capsule_pair_bounds(sa, ra, sb, rb).reshape(exact.shape), refined):
        assert np.all(bound <= exact + SLACK)
    assert np.median(exact - refined) < 1e-3  # and the refined bound is tight


def test_search_returns_the_brute_force_minimum_and_first_crossing():
    rng = np.random.default_rng(0)
    for _ in range(20):
        exact = rng.normal(0.5, 0.3, (50, 7)).round(2)  # ties on purpose
        bounds = exact - rng.uniform(0.0, 0.4, exact.shape)
        calls = []

        def value(k, i, calls=calls, exact=exact):
            calls.append((k, i))
            return float(exact[k, i])

        hit = search.minimum(bounds, value, 0.0)
        k, i = np.unravel_index(np.argmin(exact), exact.shape)
        assert (hit.value, hit.sample, hit.item) == (exact[k, i], k, i)
        assert len(calls) < exact.size
        below = search.first_below(bounds, value, 0.1, 0.0)
        rows = np.flatnonzero(np.any(exact < 0.1, axis=1))
        if rows.size:
            assert (below.sample, below.value) == (rows[0], exact[rows[0]].min())
        else:
            assert below is None
    with pytest.raises(ValueError, match="slack"):
        search.minimum(np.zeros((2, 2)), value, -1.0)


def test_link_frames_match_pinocchio_and_the_nozzle_ends_at_the_tcp():
    q = np.vstack([Q_CLEAR, Q_FOLDED, Q_INTO_CORE])
    frames = shapes.link_frames(q)
    seg = shapes.segments(q, shapes.robot_cylinders(Nozzle(), TCP))
    for k, qk in enumerate(q):
        pose = robot.flange_pose(qk)
        np.testing.assert_allclose(frames["tool0"][k], pose, atol=1e-12)
        np.testing.assert_allclose(seg[k, -1, 1], pose[:3, 3] + pose[:3, :3] @ np.array(TCP), atol=1e-12)
        np.testing.assert_allclose(seg[k, -2, 0], pose[:3, 3], atol=1e-12)  # the body starts at the flange
    assert Nozzle().body_length(TCP) == pytest.approx(0.085)


def test_cylinders_sit_where_pybullet_puts_the_urdf_links(tmp_path):
    import pybullet as pb

    cylinders = shapes.robot_cylinders(Nozzle(), TCP)
    path = tmp_path / "ur10e_nozzle.urdf"
    path.write_text(shapes.tool_urdf(Nozzle(), TCP))
    cid = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(str(path), useFixedBase=True, flags=pb.URDF_USE_IMPLICIT_CYLINDER, physicsClientId=cid)
        n = pb.getNumJoints(body, physicsClientId=cid)
        infos = [pb.getJointInfo(body, j, physicsClientId=cid) for j in range(n)]
        link = {"base_link": -1} | {info[12].decode(): info[0] for info in infos}
        joints = [info[0] for info in infos if info[1].decode() in robot.JOINT_NAMES]
        for q in np.random.default_rng(5).uniform(-3.0, 3.0, (10, 6)):
            for j, qj in zip(joints, q, strict=True):
                pb.resetJointState(body, j, float(qj), physicsClientId=cid)
            seg = shapes.segments(q[None], cylinders)[0]
            for i, cyl in enumerate(cylinders):
                index = link[cyl.link]
                frame = (pb.getBasePositionAndOrientation(body, physicsClientId=cid) if index < 0 else
                         pb.getLinkState(body, index, computeForwardKinematics=True, physicsClientId=cid)[:2])
                shape = pb.getCollisionShapeData(body, index, physicsClientId=cid)[0]
                centre, turn = pb.multiplyTransforms(*frame, shape[5], shape[6])
                half = 0.5 * shape[3][0] * np.array(pb.getMatrixFromQuaternion(turn)).reshape(3, 3)[:, 2]
                ends = np.array([np.array(centre) - half, np.array(centre) + half])
                assert shape[2] == pb.GEOM_CYLINDER and shape[3][1] == pytest.approx(cyl.radius)
                assert min(np.abs(ends - seg[i]).max(), np.abs(ends[::-1] - seg[i]).max()) < 1e-6
    finally:
        pb.disconnect(physicsClientId=cid)


@pytest.mark.parametrize("kwargs", [{"radius": 0.0}, {"tip_length": float("nan")}, {"tip_radius": 0.02},
                                    {"radius": "1"}, {"tip_length": 0.2}])
def test_bad_nozzles_are_refused(kwargs):
    with pytest.raises(ValueError, match="Nozzle"):
        Nozzle(**kwargs)


def test_bad_scene_arguments_are_refused(scene):
    with pytest.raises(ValueError, match="tcp_offset"):
        ClearanceScene(Nozzle(), (0.0, 0.1))
    with pytest.raises(ValueError, match="nozzle"):
        ClearanceScene("nozzle", TCP)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="longer than the nozzle tip"):
        ClearanceScene(Nozzle(tip_length=0.1), TCP)
    with pytest.raises(ValueError, match=r"\(K, 6\)"):
        scene.check(np.zeros(6), CORE.vertices)
    with pytest.raises(ValueError, match="finite row"):
        scene.check(np.full((3, 6), np.nan), CORE.vertices)
    # a non-finite row (an aborted repetition's last sample) is skipped, not queried
    q = np.vstack([Q_CLEAR, np.full(6, np.nan)])
    assert scene.check(q, CORE.vertices).core == scene.check(Q_CLEAR[None], CORE.vertices).core


def test_clearance_kpis_are_millimetres_of_the_minima():
    assert clearance_kpis(-0.0015, 0.25) == {"core_clearance_min_mm": -1.5, "self_clearance_min_mm": 250.0}
    assert tuple(clearance_kpis(0.0, 0.0)) == CLEARANCE_KPIS


def test_v0_reports_clearances_and_its_repetition_is_untouched():
    from winding_env.nmpc import TrackingNMPC
    from winding_env.plant import PybulletPlant
    from winding_env.rollout import run_repetition

    env = gym.make("TetraWinding-v0", layers=1, edges=2)
    try:
        obs, info = env.reset(seed=0, options={"Q": [10**1.75] * 3, "R": [10**-1.75] * 6})
        base = env.unwrapped
        ref = base.reference
        plant = PybulletPlant(base.config.plant, np.array(base.config.task.tcp_offset))
        try:
            log, _ = run_repetition(ref, TrackingNMPC(base.config.controller), plant, np.full(3, 10**1.75),
                                    np.full(6, 10**-1.75))
        finally:
            plant.close()
    finally:
        env.close()
    assert obs.shape == (4,)  # the paper's error vector: the clearances are reported, not observed
    for key in ("q", "u", "p_meas", "tau"):
        assert np.array_equal(info["trajectory"][key], getattr(log, key))  # the check leaves the plant alone
    kpi, clr = info["kpi"], info["clearance"]
    assert kpi["core_clearance_min_mm"] == clr["core_mm"] and kpi["self_clearance_min_mm"] == clr["self_mm"]
    scene = ClearanceScene(Nozzle(), TCP)
    try:
        again = scene.check(log.q, base.core.vertices)
        planned = scene.check(ref.q, base.core.vertices)
    finally:
        scene.close()
    assert kpi["core_clearance_min_mm"] == 1e3 * again.core
    assert clr["planned"]["core_mm"] == 1e3 * planned.core and clr["planned"]["self_mm"] == 1e3 * planned.self_clearance
    if again.first_collision is None:
        assert info["collision"] is None
    else:
        assert info["collision"]["first"] == again.first_collision.to_dict()
