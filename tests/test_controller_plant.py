"""Tracking NMPC and PyBullet plant, each on its own and together on the short task."""

import numpy as np
import pytest

from winding_env import robot
from winding_env.kpi import compute_kpis
from winding_env.nmpc import ControllerConfig, TrackingNMPC
from winding_env.plant import PlantConfig, PybulletPlant
from winding_env.reference import TaskConfig, build_reference
from winding_env.rollout import horizon_reference, run_repetition

TASK = TaskConfig(layers=1)


@pytest.fixture(scope="module")
def reference():
    return build_reference(TASK)


@pytest.fixture
def plant():
    p = PybulletPlant(PlantConfig(), np.array(TASK.tcp_offset))
    yield p
    p.close()


def test_weights_are_parameters_not_rebuilds(reference):
    ctrl = TrackingNMPC(ControllerConfig(tcp_offset=TASK.tcp_offset))
    solver = ctrl.solver_function
    k = 150
    args = (reference.q[k], np.zeros(6), reference.u[k - 1], horizon_reference(reference.p, k, 10))
    ctrl.set_weights(np.ones(3), np.ones(6))
    u_soft = ctrl.solve(*args).u
    ctrl.reset()
    ctrl.set_weights(np.full(3, 1e4), np.full(6, 1e-4))
    u_stiff = ctrl.solve(*args).u
    assert ctrl.solver_function is solver
    assert TrackingNMPC(ControllerConfig(tcp_offset=TASK.tcp_offset)).solver_function is solver
    assert np.linalg.norm(u_stiff - u_soft) > 1e-3  # the weights change the answer


def test_nmpc_tracks_on_a_perfect_integrator(reference):
    """On its own prediction model the controller tracks to a small fraction of a millimetre."""
    ctrl = TrackingNMPC(ControllerConfig(tcp_offset=TASK.tcp_offset))
    ctrl.set_weights(np.full(3, 1e4), np.full(6, 1e-4))
    offset = np.array(TASK.tcp_offset)
    q, u_prev, err = reference.q[0].copy(), np.zeros(6), []
    for k in range(200):
        res = ctrl.solve(q, np.zeros(6), u_prev, horizon_reference(reference.p, k, 10))
        assert not res.failed
        q, u_prev = q + 0.008 * res.u, res.u
        pose = robot.flange_pose(q)
        err.append(np.linalg.norm(pose[:3, 3] + pose[:3, :3] @ offset - reference.p[k + 1]))
    assert max(err) < 1e-5


def test_invalid_weights_are_rejected():
    ctrl = TrackingNMPC(ControllerConfig(tcp_offset=TASK.tcp_offset))
    with pytest.raises(ValueError):
        ctrl.set_weights(np.ones(2), np.ones(6))
    with pytest.raises(ValueError):
        ctrl.set_weights(np.ones(3), -np.ones(6))


def test_servo_follows_a_velocity_command(plant, reference):
    plant.reset(reference.q[0])
    cmd = np.array([0.2, -0.1, 0.1, 0.3, -0.3, 0.2])
    for _ in range(10):
        step = plant.step(cmd)
    np.testing.assert_allclose(step.qd, cmd, atol=0.01)
    assert not step.saturated


def test_servo_saturates_honestly(plant, reference):
    plant.reset(reference.q[0])
    lim = robot.joint_limits()
    step = plant.step(lim.qd_max)  # full speed on every joint from rest
    assert step.saturated
    assert np.all(np.abs(step.tau) <= lim.tau_max + 1e-9)
    assert np.any(np.isclose(np.abs(step.tau), lim.tau_max))


def test_plant_tcp_matches_the_model(plant, reference):
    plant.reset(reference.q[40])
    np.testing.assert_allclose(plant.tcp_position(), reference.p[40], atol=1e-6)


def test_closed_plant_refuses_work_and_close_is_idempotent(reference):
    p = PybulletPlant(PlantConfig(), np.array(TASK.tcp_offset))
    p.close()
    p.close()
    with pytest.raises(RuntimeError, match="closed"):
        p.reset(reference.q[0])


def test_failed_solves_fall_back_and_are_counted(reference, plant):
    """With one IPOPT iteration per step every solve fails; the repetition still completes."""
    ctrl = TrackingNMPC(ControllerConfig(tcp_offset=TASK.tcp_offset, solver="ipopt", max_iter=1))
    log, abort = run_repetition(reference, ctrl, plant, np.full(3, 1e4), np.full(6, 1e-4))
    assert abort is None
    kpi = compute_kpis(log)
    assert kpi["n_steps"] == reference.n_samples - 1
    assert kpi["solver_failures"] > 0.5 * kpi["n_steps"]
    assert np.all(np.isfinite(log.u))
