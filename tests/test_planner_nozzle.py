"""The planner's optional nozzle-body constraint: a conservative smooth bound, the cache keys, the plan."""

from __future__ import annotations

import dataclasses
from dataclasses import asdict

import casadi as ca
import numpy as np
import pytest

from winding_env import geometry, robot
from winding_env.clearance import ClearanceScene
from winding_env.geometry import Nozzle, TetrahedralCore
from winding_env.planner import PlannerConfig, collision, nlp, plan_with_report
from winding_env.planner import cache as plan_cache
from winding_env.reference import TaskConfig

TASK = TaskConfig(layers=1, edges=3)


def test_smooth_nozzle_bound_is_below_the_engine_clearance():
    nozzle, offset = Nozzle(), TASK.tcp_offset
    fractions, radius = collision.nozzle_spheres(nozzle, offset)
    flange, tcp = ca.SX.sym("f", 3), ca.SX.sym("t", 3)
    dirs, supports = ca.SX.sym("w", 14, 3), ca.SX.sym("h", 14)
    f = ca.Function("dn", [flange, tcp, dirs, supports],
                    [collision.smooth_nozzle_clearance(flange, tcp, fractions, radius, dirs, supports)])
    rng = np.random.default_rng(2)
    lim = robot.joint_limits()
    scene = ClearanceScene(nozzle, offset)
    try:
        body = scene.link_names.index("nozzle")
        near = 0
        for _ in range(80):
            q = rng.uniform(np.maximum(lim.q_min, -np.pi), np.minimum(lim.q_max, np.pi))
            pose = robot.flange_pose(q)
            p = pose[:3, 3] + pose[:3, :3] @ np.array(offset)
            centre = pose[:3, 3] + pose[:3, :3] @ rng.uniform([-0.06, -0.06, 0.03], [0.06, 0.06, 0.12])
            core = TetrahedralCore(center=tuple(centre), yaw=float(rng.uniform(0, 2 * np.pi)))
            w, h = geometry.tetrahedron_directions(core.vertices)
            smooth = float(f(pose[:3, 3], p, w, h))
            scene.set_q(q)
            exact = scene.core_distance(body, core.vertices)
            # a lower bound of the clearance, and negative whenever the body enters the core
            assert smooth <= exact + 1e-6 if exact >= 0.0 else smooth < 0.0
            planner_check = collision.nozzle_body_clearance(pose[:3, 3], p, nozzle, core.vertices)[0]
            # axis points 1 mm apart: at most 0.5 mm high outside, and not clear when the body is in
            assert planner_check <= max(exact, 0.0) + 5e-4
            near += abs(exact) < 0.02
        assert near > 10  # the placements exercise the bound near the core
    finally:
        scene.close()


def test_tetrahedron_directions_give_separating_gaps():
    core = TetrahedralCore()
    w, h = geometry.tetrahedron_directions(core.vertices)
    np.testing.assert_allclose(np.linalg.norm(w, axis=1), 1.0)
    rng = np.random.default_rng(0)
    for p in core.vertices.mean(axis=0) + rng.normal(scale=0.05, size=(200, 3)):
        assert np.max(w @ p - h) <= collision.point_tetrahedron_distance(p, core.vertices) + 1e-12


def test_without_a_nozzle_the_cache_key_and_the_problem_are_the_old_ones():
    # the planner settings as they were before the nozzle existed
    old = {k: v for k, v in asdict(PlannerConfig()).items() if k not in ("nozzle", "d_min_nozzle")}
    legacy = dataclasses.make_dataclass("PlannerConfig", [(k, type(v), dataclasses.field(default=v))
                                                          for k, v in old.items()], frozen=True)
    assert plan_cache.cache_key(TASK, PlannerConfig()) == plan_cache.cache_key(TASK, legacy())
    assert plan_cache.cache_key(TASK, PlannerConfig(d_min_nozzle=0.005)) == plan_cache.cache_key(TASK, PlannerConfig())
    with_nozzle = plan_cache.cache_key(TASK, PlannerConfig(nozzle=Nozzle()))
    assert with_nozzle != plan_cache.cache_key(TASK, PlannerConfig())
    assert with_nozzle != plan_cache.cache_key(TASK, PlannerConfig(nozzle=Nozzle(), d_min_nozzle=0.005))
    assert with_nozzle != plan_cache.cache_key(TASK, PlannerConfig(nozzle=Nozzle(radius=0.012)))
    spheres = collision.nozzle_spheres(Nozzle(), TASK.tcp_offset)
    plain = nlp.build_step_problem(10, 0.008, TASK.tcp_offset, 0.05, 100, 1e-8)
    constrained = nlp.build_step_problem(10, 0.008, TASK.tcp_offset, 0.05, 100, 1e-8, spheres)
    assert constrained.n_con == plain.n_con + len(nlp.nozzle_stages(10)) == plain.n_con + 2
    assert constrained.n_param == plain.n_param + 42 + 14
    lo, _ = nlp.constraint_bounds(10, np.zeros(6), np.ones(6), 0.003, 0.02, 0.001)
    assert len(lo) == constrained.n_con and np.count_nonzero(lo == 0.001) == 2
    assert len(nlp.constraint_bounds(10, np.zeros(6), np.ones(6), 0.003, 0.02)[0]) == plain.n_con


@pytest.mark.parametrize("kwargs", [{"nozzle": "10 mm"}, {"d_min_nozzle": -0.001}, {"d_min_nozzle": float("inf")}])
def test_bad_nozzle_settings_are_refused(kwargs):
    with pytest.raises(ValueError, match="nozzle"):
        PlannerConfig(**kwargs)


@pytest.mark.slow
def test_planned_nozzle_body_clears_the_core_only_with_the_constraint(tmp_path):
    """Three edges of the default task: the paper's planner brings the body within 1 mm, the constrained one not."""
    scene = ClearanceScene(Nozzle(), TASK.tcp_offset)
    try:
        plain, _ = plan_with_report(TASK, PlannerConfig(), cache_dir=tmp_path)
        ref, report = plan_with_report(TASK, PlannerConfig(nozzle=Nozzle()), cache_dir=tmp_path)
        before = scene.check(plain.q, TASK.core.vertices)
        after = scene.check(ref.q, TASK.core.vertices)
    finally:
        scene.close()
    assert before.core < 0.001 <= after.core
    assert report.feasible and report.min_nozzle_body_clearance is not None
    assert report.min_nozzle_body_clearance >= 0.001
    assert report.max_vertex_deviation < 2e-4  # still passes every waypoint
