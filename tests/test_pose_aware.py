"""Pose-aware tracking NMPC: the nozzle-axis and posture terms, their switch, keys and bad inputs."""

import gymnasium as gym
import numpy as np
import pytest

import winding_env  # noqa: F401
from winding_env.envs.config import config_from_kwargs
from winding_env.nmpc import ControllerConfig, TrackingNMPC
from winding_env.nmpc import ipopt as nmpc_ipopt
from winding_env.nmpc import rti as nmpc_rti
from winding_env.nmpc.problem import ParameterLayout, build_formulation
from winding_env.plant import PlantConfig, PybulletPlant
from winding_env.reference import TaskConfig, build_reference
from winding_env.rollout import horizon_reference, run_repetition

SHORT = {"layers": 1, "edges": 3}
GOOD = {"Q": [10**1.75] * 3, "R": [10**-1.75] * 6}  # the nominal-best tied weights, x = 3.5


@pytest.fixture(scope="module")
def short_reference():
    task = TaskConfig(layers=1, edges=3)
    ref = build_reference(task)
    axes = np.array([winding_env.robot.flange_pose(q)[:3, 2] for q in ref.q])
    return task, ref, axes


def _window(ref, axes, k, n=10):
    idx = np.minimum(np.arange(k + 1, k + 1 + n), ref.n_samples - 1)
    return horizon_reference(ref.p, k, n), ref.q[idx], axes[idx]


def test_the_switch_adds_parameters_after_the_papers_and_keeps_its_keys():
    off, on = ParameterLayout(horizon=10), ParameterLayout(horizon=10, pose_aware=True)
    assert on.size == off.size + 10 * 6 + 10 * 3 + 1 + 6
    for name, sl in off.slices().items():
        assert on.slices()[name] == sl  # the paper's part of P is where it was
    assert build_formulation(10, 0.008, (0.0, 0.0, 0.1)).p.numel() == off.size
    assert build_formulation(10, 0.008, (0.0, 0.0, 0.1), True).p.numel() == on.size
    base = (10, 0.008, (0.0, 0.0, 0.1))
    for fingerprint in (nmpc_rti._fingerprint, nmpc_ipopt.ipopt_fingerprint):
        assert fingerprint(*base, False) == fingerprint(*base)
        assert fingerprint(*base, True) != fingerprint(*base)
    assert nmpc_rti.artefact_stem(10) == "tracking_nmpc_rti_n10"  # today's file name
    assert nmpc_rti.artefact_stem(10, True) != nmpc_rti.artefact_stem(10)


@pytest.mark.parametrize("solver", ["rti", "ipopt"])
def test_pose_weights_are_parameters_and_pull_toward_the_plan(short_reference, solver):
    task, ref, axes = short_reference
    config = ControllerConfig(tcp_offset=task.tcp_offset, solver=solver, pose_aware=True)
    a, b = TrackingNMPC(config), TrackingNMPC(config)
    assert a.solver_function is b.solver_function  # one build for every weight
    k = 120
    q0 = ref.q[k] + np.array([0.0, 0.0, 0.0, 0.05, -0.05, 0.05])  # off the planned posture
    p_ref, q_ref, z_ref = _window(ref, axes, k)
    out = {}
    for name, (w_axis, w_posture) in {"off": (0.0, 0.0), "axis": (1.0, 0.0), "posture": (0.0, 1.0)}.items():
        a.reset()
        a.set_weights(np.array(GOOD["Q"]), np.array(GOOD["R"]), axis_weight=w_axis, posture_weight=w_posture)
        res = a.solve(q0, np.zeros(6), ref.u[k - 1], p_ref, q_ref, z_ref)
        assert not res.failed
        out[name] = res.u
    toward = ref.q[k + 1] - q0  # the direction back to the plan
    for name in ("axis", "posture"):
        assert np.linalg.norm(out[name] - out["off"]) > 1e-3, name
        assert np.dot(out[name] - out["off"], toward) > 0.0, name


def test_pose_aware_controller_needs_the_planned_joints_and_axes(short_reference):
    task, ref, axes = short_reference
    pose = TrackingNMPC(ControllerConfig(tcp_offset=task.tcp_offset, pose_aware=True))
    plain = TrackingNMPC(ControllerConfig(tcp_offset=task.tcp_offset))
    p_ref, q_ref, z_ref = _window(ref, axes, 50)
    with pytest.raises(ValueError, match="needs q_ref and z_ref"):
        pose.solve(ref.q[50], np.zeros(6), ref.u[49], p_ref)
    with pytest.raises(ValueError, match="pose_aware controller only"):
        plain.solve(ref.q[50], np.zeros(6), ref.u[49], p_ref, q_ref, z_ref)
    plant = PybulletPlant(PlantConfig(), np.array(task.tcp_offset))
    try:
        with pytest.raises(ValueError, match="tool_axis_ref"):
            run_repetition(ref, pose, plant, np.ones(3), np.ones(6), axis_weight=1.0)
        with pytest.raises(ValueError, match="tool_axis_ref"):
            run_repetition(ref, pose, plant, np.ones(3), np.ones(6), tool_axis_ref=axes[:-1])
    finally:
        plant.close()


@pytest.mark.parametrize("kwargs, match", [
    ({"axis_weight": -1.0}, "axis_weight"),
    ({"axis_weight": float("nan")}, "axis_weight"),
    ({"axis_weight": True}, "axis_weight"),
    ({"axis_weight": "1"}, "axis_weight"),
    ({"posture_weight": -0.1}, "posture_weight"),
    ({"posture_weight": float("inf")}, "posture_weight"),
    ({"posture_weight": np.ones(5)}, "posture_weight"),
    ({"posture_weight": [[1.0] * 6]}, "posture_weight"),
    ({"posture_weight": False}, "posture_weight"),
])
def test_bad_pose_weights_are_refused_by_the_controller(kwargs, match):
    ctrl = TrackingNMPC(ControllerConfig(pose_aware=True))
    with pytest.raises(ValueError, match=match):
        ctrl.set_weights(np.ones(3), np.ones(6), **kwargs)


def test_a_controller_without_the_switch_refuses_pose_weights():
    ctrl = TrackingNMPC(ControllerConfig())
    ctrl.set_weights(np.ones(3), np.ones(6), axis_weight=0.0, posture_weight=np.zeros(6))  # zero is the paper's
    for kwargs in ({"axis_weight": 0.1}, {"posture_weight": 0.1}):
        with pytest.raises(ValueError, match="without pose_aware"):
            ctrl.set_weights(np.ones(3), np.ones(6), **kwargs)
    ctrl = TrackingNMPC(ControllerConfig(pose_aware=True))
    ctrl.set_weights(np.ones(3), np.ones(6), axis_weight=2.0, posture_weight=np.arange(6.0))  # per joint too


@pytest.mark.parametrize("kwargs, match", [
    ({"pose_aware": "yes"}, "pose_aware"),
    ({"pose_aware": 1}, "pose_aware"),
    ({"axis_weight": 0.1}, "need pose_aware=True"),
    ({"posture_weight": 0.1}, "need pose_aware=True"),
    ({"pose_aware": True, "axis_weight": -1e-3}, "axis_weight"),
    ({"pose_aware": True, "axis_weight": 2e6}, "axis_weight"),
    ({"pose_aware": True, "axis_weight": None}, "axis_weight"),
    ({"pose_aware": True, "posture_weight": float("nan")}, "posture_weight"),
    ({"pose_aware": True, "posture_weight": [0.1] * 6}, "posture_weight"),
])
def test_bad_env_keywords_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make("TetraWinding-v0", **SHORT, **kwargs)
    if set(kwargs) == {"pose_aware"}:
        with pytest.raises(ValueError, match=match):
            ControllerConfig(pose_aware=kwargs["pose_aware"])


def test_env_keywords_reach_the_controller():
    config = config_from_kwargs(pose_aware=True, axis_weight=0.5, posture_weight=0.25, **SHORT)
    assert config.controller.pose_aware and (config.axis_weight, config.posture_weight) == (0.5, 0.25)
    assert not config_from_kwargs(**SHORT).controller.pose_aware


def _tilt(axis_weight: float) -> dict[str, float]:
    env = gym.make("TetraWinding-v0", pose_aware=True, axis_weight=axis_weight, **SHORT)
    try:
        return env.reset(seed=0, options=GOOD)[1]["kpi"]
    finally:
        env.close()


def test_the_nozzle_term_lowers_tilt():
    """Only the nozzle-axis weight differs (posture weight 0): the tilt must fall, the tracking stay."""
    free, held = _tilt(0.0), _tilt(0.1)
    assert free["tilt_max_deg"] > 2.0  # the position-only problem lets the nozzle drift ...
    assert held["tilt_max_deg"] < 0.3 * free["tilt_max_deg"]  # ... the axis term holds it
    assert held["tilt_rms_deg"] < 0.3 * free["tilt_rms_deg"]
    assert held["rmse_mm"] < 1.0 and held["max_error_mm"] < 2.0
