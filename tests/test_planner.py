"""The open-loop NMPC path planner: constraints, tracking, alignment, exact geometry, cache."""

from __future__ import annotations

import json
import logging
import shutil
import time
from dataclasses import replace

import casadi as ca
import numpy as np
import pytest

from winding_env import geometry, robot
from winding_env.planner import PlannerConfig, PlanningError, collision, nlp, plan_reference, plan_with_report, thread
from winding_env.planner import cache as plan_cache
from winding_env.reference import Reference, TaskConfig, build_reference

TASK = TaskConfig(layers=1, edges=3)
CACHE_TASK = TaskConfig(layers=1, edges=1)  # ~80 samples: cheap to rebuild
VERTEX_TOL = 2e-4  # m: the planned TCP passes every waypoint within 0.2 mm
DEVIATION_TOL = 3e-3  # m: time-synchronous deviation from the geometric path stays below 3 mm


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("planner_cache")


@pytest.fixture(scope="module")
def planned(cache_dir):
    return plan_with_report(TASK, PlannerConfig(), cache_dir=cache_dir)


# ----------------------------------------------------------------------------- exact geometry


def test_point_tetrahedron_distance_hand_values():
    core = geometry.TetrahedralCore(edge_length=0.08, center=(0.0, 0.0, 0.0))
    v = core.vertices
    a = core.edge_length
    inradius = a / np.sqrt(24.0)
    assert collision.point_tetrahedron_distance(v.mean(axis=0), v) == pytest.approx(-inradius, abs=1e-12)
    assert collision.point_tetrahedron_distance(v[0] + [0, 0, 0.01], v) == pytest.approx(0.01, abs=1e-12)
    normals, offsets = core.face_planes
    face_centre = v[1:].mean(axis=0)  # face opposite the apex (the base)
    assert collision.point_tetrahedron_distance(face_centre + 0.007 * normals[0], v) == pytest.approx(0.007, abs=1e-12)
    mid = 0.5 * (v[1] + v[2])
    out = mid - v.mean(axis=0)
    assert collision.point_tetrahedron_distance(mid + 0.005 * out / np.linalg.norm(out), v) == pytest.approx(0.005)
    assert collision.point_tetrahedron_distance(v[2], v) == pytest.approx(0.0, abs=1e-12)


def test_point_triangle_regions():
    a, b, c = np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    assert collision.point_triangle_distance(np.array([0.2, 0.2, 0.5]), a, b, c) == pytest.approx(0.5)
    assert collision.point_triangle_distance(np.array([-1.0, -1.0, 0]), a, b, c) == pytest.approx(np.sqrt(2))
    assert collision.point_triangle_distance(np.array([0.5, -2.0, 0]), a, b, c) == pytest.approx(2.0)
    assert collision.point_triangle_distance(np.array([1.0, 1.0, 0]), a, b, c) == pytest.approx(np.sqrt(0.5))


def test_segment_segment_distance_hand_values():
    z = np.zeros(3)
    ex, ey, ez = np.eye(3)
    assert collision.segment_segment_distance(z, ex, z + 0.3 * ez, ey + 0.3 * ez) == pytest.approx(0.3)
    assert collision.segment_segment_distance(-ex, ex, -ey + 0.2 * ez, ey + 0.2 * ez) == pytest.approx(0.2)
    assert collision.segment_segment_distance(z, ex, 2 * ex + ey, 3 * ex + ey) == pytest.approx(np.sqrt(2))
    assert collision.segment_segment_distance(z, ex, 0.5 * ex + ey, 0.7 * ex + ey) == pytest.approx(1.0)
    assert collision.segment_segment_distance(z, z, ey, ey) == pytest.approx(1.0)


def test_smooth_core_clearance_is_a_lower_bound():
    core = TASK.core
    normals, offsets = core.face_planes
    rng = np.random.default_rng(0)
    c = core.vertices.mean(axis=0)
    pts = c + rng.normal(scale=0.06, size=(300, 3))
    for p in pts:
        exact = collision.point_tetrahedron_distance(p, core.vertices)
        if exact > 0.0:
            assert collision.numpy_core_clearance(p, normals, offsets) <= exact + 1e-12


def test_sphere_soft_min_bounds_the_capsule_clearance():
    offset = np.array(TASK.tcp_offset)
    kin = nlp.kinematics_function(tuple(TASK.tcp_offset))
    q_sym = ca.SX.sym("q", 6)
    pts, _ = kin(q_sym)
    f = ca.Function("ds", [q_sym], [collision.smooth_self_clearance([pts[:, i] for i in range(7)],
                                                                     collision.capsule_lengths(offset))])
    rng = np.random.default_rng(1)
    lim = robot.joint_limits()
    for _ in range(20):
        q = rng.uniform(np.maximum(lim.q_min, -np.pi), np.minimum(lim.q_max, np.pi))
        exact = float(np.min(collision.capsule_distances(q, offset)))
        assert float(f(q)) <= exact + 1e-9
        np.testing.assert_allclose(np.asarray(kin(q)[0]).T, collision.skeleton_points(q, offset), atol=1e-12)


def test_thread_penalty_is_smooth_bounded_and_zero_when_aligned():
    eps = 0.05
    a, t = np.zeros(3), np.array([1.0, 0.0, 0.0])
    assert thread.thread_penalty(np.array([0.03, 0, 0]), a, t, eps)[0] == pytest.approx(0.0)
    assert thread.thread_penalty(a, a, t, eps)[0] == 0.0  # finite at the anchor
    far = thread.thread_penalty(np.array([[0, 1e3, 0], [0, 1e-3, 0]]), a, t, eps)
    assert far[0] <= eps**2 and far[0] == pytest.approx(eps**2, rel=1e-6)
    assert far[1] == pytest.approx(1e-6, rel=1e-3)  # ~ squared distance from the groove line


def test_vertex_taper_peaks_at_waypoints():
    phi, nearest = thread.vertex_taper(30, np.array([0, 10, 29]), n_taper=4)
    assert phi[[0, 10, 29]].tolist() == [1.0, 1.0, 1.0]
    assert phi[4] == 0.0 and phi[12] == pytest.approx(0.5)
    assert nearest[12] == 1 and nearest[25] == 2


# ----------------------------------------------------------------------------- the planned reference


def test_reference_shape_and_model(planned):
    ref, report = planned
    geo = build_reference(TASK)
    assert isinstance(ref, Reference)
    assert ref.n_samples == geo.n_samples == report.n_samples
    np.testing.assert_array_equal(ref.t, geo.t)
    np.testing.assert_array_equal(ref.waypoints, geo.waypoints)
    np.testing.assert_array_equal(ref.waypoint_samples, geo.waypoint_samples)
    np.testing.assert_allclose(np.diff(ref.q, axis=0), TASK.dt * ref.u[:-1], atol=1e-14)
    assert np.all(ref.u[-1] == 0.0)
    assert report.failed_solves == 0 and report.feasible and not report.violations


def test_tcp_is_the_forward_kinematics_of_q(planned):
    ref, _ = planned
    offset = np.array(TASK.tcp_offset)
    for k in range(ref.n_samples):
        pose = robot.flange_pose(ref.q[k])
        np.testing.assert_allclose(pose[:3, 3], ref.p[k] - pose[:3, :3] @ offset, atol=1e-9)


def test_joint_position_and_velocity_limits_hold(planned):
    ref, _ = planned
    lim = robot.joint_limits()
    cfg = PlannerConfig()
    assert np.all(ref.q >= lim.q_min) and np.all(ref.q <= lim.q_max)
    assert np.all(np.abs(ref.u) <= cfg.velocity_fraction * lim.qd_max + 1e-12)


def test_exact_core_clearance_and_self_collision_hold(planned):
    ref, report = planned
    cfg = PlannerConfig()
    clearance = [collision.point_tetrahedron_distance(p, TASK.core.vertices) for p in ref.p]
    assert min(clearance) >= cfg.d_min
    assert min(clearance) == pytest.approx(report.min_clearance)
    self_d = [np.min(collision.capsule_distances(q, np.array(TASK.tcp_offset))) for q in ref.q]
    assert min(self_d) >= cfg.d_min_self
    assert min(self_d) == pytest.approx(report.min_self_distance)


def test_passes_every_vertex_and_reports_its_deviation(planned):
    ref, report = planned
    geo = build_reference(TASK)
    err = np.linalg.norm(ref.p[ref.waypoint_samples] - ref.waypoints, axis=1)
    assert np.all(err <= VERTEX_TOL)
    dev = np.linalg.norm(ref.p - geo.p, axis=1)
    assert report.max_deviation == pytest.approx(dev.max())
    assert report.rms_deviation == pytest.approx(np.sqrt(np.mean(dev**2)))
    assert 0.0 < report.max_deviation <= DEVIATION_TOL
    assert report.max_path_distance <= report.max_deviation


def test_alignment_penalty_improves_alignment(planned):
    _, report = planned
    _, report0 = plan_with_report(TASK, PlannerConfig(w_align=0.0), use_cache=False)
    assert report.alignment < report0.alignment
    assert report.alignment < report.geometric_alignment


# ----------------------------------------------------------------------------- cache


def test_cache_key_depends_on_task_and_planner():
    k0 = plan_cache.cache_key(TASK, PlannerConfig())
    assert k0 == plan_cache.cache_key(TaskConfig(layers=1, edges=3), PlannerConfig())
    assert k0 != plan_cache.cache_key(replace(TASK, contact_offset=0.016), PlannerConfig())
    assert k0 != plan_cache.cache_key(TASK, PlannerConfig(w_align=10.0))


def test_second_call_loads_from_cache(planned, cache_dir):
    ref, _ = planned
    start = time.perf_counter()
    ref2, report2 = plan_with_report(TASK, PlannerConfig(), cache_dir=cache_dir)
    assert time.perf_counter() - start < 0.5
    assert report2.from_cache
    for name in ("t", "p", "q", "u", "waypoints", "waypoint_samples"):
        np.testing.assert_array_equal(getattr(ref2, name), getattr(ref, name))
    assert not ref2.q.flags.writeable


@pytest.fixture(scope="module")
def planned_entry(tmp_path_factory):
    """CACHE_TASK planned once into a directory of its own: its reference and its entry's files."""
    directory = tmp_path_factory.mktemp("planned_entry")
    ref = plan_reference(CACHE_TASK, cache_dir=directory)
    paths = plan_cache.entry_paths(directory, plan_cache.cache_key(CACHE_TASK, PlannerConfig()))
    assert all(path.exists() for path in paths)
    return ref, paths


@pytest.fixture()
def cached_entry(tmp_path, planned_entry):
    """A cache directory holding a valid entry of CACHE_TASK (a copy of the files its planning wrote)."""
    ref, paths = planned_entry
    for path in paths:
        shutil.copyfile(path, tmp_path / path.name)
    npz, manifest = plan_cache.entry_paths(tmp_path, plan_cache.cache_key(CACHE_TASK, PlannerConfig()))
    assert plan_with_report(CACHE_TASK, cache_dir=tmp_path)[1].from_cache  # valid as it stands
    return tmp_path, ref, npz, manifest


def _reload_is_rebuild(directory, ref, caplog, needle):
    with caplog.at_level(logging.WARNING, logger="winding_env.planner.cache"):
        ref2, report2 = plan_with_report(CACHE_TASK, cache_dir=directory)
    assert not report2.from_cache
    assert needle in caplog.text
    np.testing.assert_allclose(ref2.q, ref.q, atol=1e-9)
    assert plan_with_report(CACHE_TASK, cache_dir=directory)[1].from_cache  # rebuilt entry is valid


def test_corrupted_file_is_rebuilt(cached_entry, caplog):
    directory, ref, npz, _ = cached_entry
    npz.write_bytes(npz.read_bytes()[:200] + b"garbage")
    _reload_is_rebuild(directory, ref, caplog, "does not match its manifest")


def test_stale_manifest_is_rebuilt(cached_entry, caplog):
    directory, ref, _, manifest = cached_entry
    doc = json.loads(manifest.read_text())
    doc["format"] = plan_cache.FORMAT_VERSION - 1
    manifest.write_text(json.dumps(doc))
    _reload_is_rebuild(directory, ref, caplog, "stale")


def test_non_finite_arrays_and_shape_mismatch_are_rebuilt(cached_entry, caplog):
    directory, ref, npz, manifest = cached_entry
    arrays = {n: np.array(getattr(ref, n)) for n in ("t", "p", "q", "u", "waypoints", "waypoint_samples")}
    arrays["q"][3, 2] = np.nan
    doc = json.loads(manifest.read_text())
    plan_cache.store(directory, doc["key"], replace(ref, q=arrays["q"]), doc["report"])
    _reload_is_rebuild(directory, ref, caplog, "non-finite")
    caplog.clear()
    doc = json.loads(manifest.read_text())
    doc["shapes"]["p"] = [1, 3]
    manifest.write_text(json.dumps(doc))
    _reload_is_rebuild(directory, ref, caplog, "shape")


def test_unreadable_manifest_is_rebuilt(cached_entry, caplog):
    directory, ref, _, manifest = cached_entry
    manifest.write_text("{not json")
    _reload_is_rebuild(directory, ref, caplog, "unreadable")


def test_planner_config_validation():
    with pytest.raises(ValueError):
        PlannerConfig(horizon=0)
    with pytest.raises(ValueError):
        PlannerConfig(q_bar=(1.0, 1.0))
    with pytest.raises(ValueError):
        PlannerConfig(velocity_fraction=1.5)
    with pytest.raises(ValueError, match="method must be one of ipopt, gauss-newton"):
        PlannerConfig(method="sqp")


def test_failed_solves_do_not_abort_planning():
    ref, report = plan_with_report(CACHE_TASK, PlannerConfig(max_iter=1, strict=False), use_cache=False)
    assert report.failed_solves > 0
    assert ref.n_samples == report.n_samples and np.all(np.isfinite(ref.q))


def test_violated_constraint_is_raised():
    with pytest.raises(PlanningError, match="core clearance"):
        plan_with_report(CACHE_TASK, PlannerConfig(d_min=0.012, max_iter=5), use_cache=False)


# ----------------------------------------------------------------------------- the Gauss-Newton step solver


def test_few_active_qp_hand_values():
    """min 1/2 |d|^2 + g^T d, g = (-2, -3): the free minimiser (2, 3); with d_0 <= 1 the solution is (1, 3)."""
    from winding_env.planner.gauss_newton import few_active_qp

    h, g = np.eye(2), np.array([-2.0, -3.0])
    c, lo, hi = np.eye(2), np.array([-10.0, -10.0]), np.array([1.0, 10.0])
    np.testing.assert_allclose(few_active_qp(h, g, c, lo, hi), [1.0, 3.0], atol=1e-12)
    # both bounds active; then a bound that the free minimiser crosses but the solution leaves (d_0 + d_1 >= 5)
    np.testing.assert_allclose(few_active_qp(h, g, c, lo, np.array([1.0, 2.0])), [1.0, 2.0], atol=1e-12)
    both = np.vstack([np.eye(2), [[1.0, 1.0]]])
    np.testing.assert_allclose(few_active_qp(h, g, both, np.array([-10, -10, 6.0]), np.array([10, 10, 10.0])),
                               [2.5, 3.5], atol=1e-12)
    assert few_active_qp(h, g, c, lo, hi, max_changes=0) is None  # one change needed, none allowed


def test_gauss_newton_plans_the_ipopt_reference(planned):
    """The same minimiser step by step: the TCP within 1e-6 mm, the joints within 1e-6 rad of IPOPT's, feasible."""
    ref, report = planned
    gn_ref, gn_report = plan_with_report(TASK, PlannerConfig(method="gauss-newton"), use_cache=False)
    assert gn_report.feasible and gn_report.failed_solves == 0
    assert np.max(np.abs(np.asarray(gn_ref.q) - np.asarray(ref.q))) < 1e-6
    assert np.max(np.linalg.norm(np.asarray(gn_ref.p) - np.asarray(ref.p), axis=1)) < 1e-9
    limits = PlannerConfig()
    assert gn_report.min_clearance >= limits.d_min and gn_report.min_self_distance >= limits.d_min_self


def test_the_step_solver_enters_the_key_only_when_not_the_default():
    default = plan_cache.cache_key(TASK, PlannerConfig())
    assert plan_cache.cache_key(TASK, PlannerConfig(method="ipopt")) == default
    assert plan_cache.cache_key(TASK, PlannerConfig(method="gauss-newton")) != default
