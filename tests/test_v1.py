"""TetraWinding-v1, the winding-complete task, through the Gymnasium API (one edge of one layer)."""

import dataclasses
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import winding_env
from winding_env.envs.weights import AXIS_BOUNDS, POSTURE_BOUNDS, V0_MAP, V1_MAP, ActionMap
from winding_env.geometry import TetrahedralCore
from winding_env.kpi import (
    CLEARANCE_TARGET_MM,
    PART_ERROR_NAMES,
    V1_TILT_TARGET_DEG,
    clearance_error,
    error_names,
    targets_met,
)

V1 = "TetraWinding-v1"
#: One edge of one layer: the nozzle-aware plan of the default product's first edge (91 samples).
TINY = {"layers": 1, "edges": 1}
GOOD = {"Q": [10**1.75] * 3, "R": [10**-1.75] * 6, "pose": [0.1, 1.0]}


@pytest.fixture(scope="module")
def env():
    e = gym.make(V1, **TINY)
    # Reset once before any test: Gymnasium 1.4's passive checker keeps the first reset's data to compare
    # with the first step, and fails on a later step when that first reset raised (a bad-option test).
    e.reset(seed=0)
    yield e
    e.close()


def test_v1_is_registered_with_the_winding_complete_defaults(env):
    u = env.unwrapped
    assert env.spec.id == V1 and u.config.controller.pose_aware and u.config.pose_action and u.config.part_errors
    assert u.config.planner.nozzle is not None  # the planner keeps the nozzle body clear of the core
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (11,), np.float32)
    assert env.observation_space.shape == (6,)
    assert u.action_map == V1_MAP and u.action_map.names[-2:] == ("w_axis", "w_posture")
    assert u.config.winding_targets.tilt_max_deg == V1_TILT_TARGET_DEG
    assert u.config.winding_targets.core_clearance_mm == CLEARANCE_TARGET_MM
    assert winding_env.version_kwargs(V1)["tilt_target_deg"] == V1_TILT_TARGET_DEG
    assert u.config.initial_weights() == {"Q": [1.0] * 3, "R": [1.0] * 6, "pose": [0.1, 1.0]}
    with pytest.raises(ValueError, match="env id"):
        winding_env.version_kwargs("TetraWinding-v9")


def test_v0_keeps_the_papers_spaces_and_weights():
    config = winding_env.EnvConfig()
    assert config.action_map == V0_MAP and config.action_map.n == 9 and config.n_errors == 4
    assert config.initial_weights() == {"Q": [1.0] * 3, "R": [1.0] * 6}
    assert winding_env.version_kwargs("TetraWinding-v0") == {}


def test_make_and_both_checkers_with_warnings_as_errors():
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        e = gym.make(V1, **TINY)
        check_env(e.unwrapped, skip_render_check=True)
        sb3_check_env(e.unwrapped, warn=True)
    e.close()


def test_stable_baselines3_check_env(env):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    sb3_check_env(env.unwrapped, warn=True)


def test_action_map_round_trips_and_refuses_bad_weights():
    rng = np.random.default_rng(0)
    for m in (V0_MAP, V1_MAP):
        a = rng.uniform(-1, 1, m.n)
        np.testing.assert_allclose(m.to_action(m.to_weights(a)), a, atol=1e-12)
    np.testing.assert_allclose(V1_MAP.to_weights(np.zeros(11))["pose"], [0.1, 1.0], rtol=1e-12)
    lo, hi = V1_MAP.bounds()
    np.testing.assert_allclose([lo[9], hi[9], lo[10], hi[10]], [*AXIS_BOUNDS, *POSTURE_BOUNDS])
    with pytest.raises(ValueError, match="keys"):
        V0_MAP.to_action(GOOD)  # a pose on v0
    with pytest.raises(ValueError, match="keys"):
        V1_MAP.to_action({"Q": GOOD["Q"], "R": GOOD["R"]})  # no pose on v1
    with pytest.raises(ValueError, match="w_axis"):
        V1_MAP.to_action({**GOOD, "pose": [1e3, 1.0]})
    with pytest.raises(ValueError, match="2 numbers"):
        V1_MAP.to_action({**GOOD, "pose": [0.1]})
    with pytest.raises(ValueError, match="11 elements"):
        ActionMap(pose=True).to_weights(np.zeros(9))


def test_the_pose_weights_of_the_action_reach_the_repetition(env):
    u = env.unwrapped
    obs, info = env.reset(seed=0, options={"pose": [0.5, 2.0]})
    assert info["weights"]["pose"] == [0.5, 2.0]
    a = u.action_map.to_action(GOOD)
    obs, reward, terminated, truncated, info = env.step(a)
    np.testing.assert_allclose(info["weights"]["pose"], GOOD["pose"], rtol=1e-12)
    np.testing.assert_allclose(info["weights"]["Q"], GOOD["Q"], rtol=1e-12)
    # the pose weights of the action carry the repetition: the same step with both terms at their floor tilts more
    off = u.action_map.to_action({**GOOD, "pose": [AXIS_BOUNDS[0], POSTURE_BOUNDS[0]]})
    _, _, _, _, loose = env.step(off)
    assert loose["kpi"]["tilt_max_deg"] > info["kpi"]["tilt_max_deg"]


def test_e_holds_tilt_and_clearance_against_their_targets(env):
    env.reset(seed=0)
    _, _, _, _, info = env.step(env.unwrapped.action_map.to_action(GOOD))
    kpi, e = info["kpi"], info["e"]
    assert tuple(e) == error_names(False, True) and tuple(e)[-2:] == PART_ERROR_NAMES
    rate = max(0.025, env.unwrapped.task_data.planned_rms_du)  # the loop may be as rough as its path
    assert info["targets"]["rms_du"] == rate
    assert e["e_du"] == pytest.approx((kpi["rms_du"] - rate) / rate, rel=1e-6)
    assert e["e_tilt"] == pytest.approx((kpi["tilt_max_deg"] - 5.0) / 5.0, rel=1e-6)
    assert e["e_clear"] == pytest.approx(clearance_error(kpi["core_clearance_min_mm"], 1.0), rel=1e-6)
    assert info["targets_met"] == (max(e.values()) <= 0.0 and info["collision"] is None)


def test_the_rate_target_follows_the_planned_path_only_where_it_asks_for_more():
    from winding_env.envs.config import config_from_kwargs
    from winding_env.envs.score import repetition_targets

    v1 = config_from_kwargs(**winding_env.version_kwargs(V1))
    assert repetition_targets(v1, 0.054).rms_du == 0.054
    assert repetition_targets(v1, 0.01) is v1.targets  # never below the paper's 0.025 rad/s
    assert repetition_targets(config_from_kwargs(), 0.054).rms_du == 0.025  # v0: the paper's target


def test_clearance_error_is_a_floor_at_twice_the_target_and_grows_with_penetration():
    assert clearance_error(1.0, 1.0) == 0.0
    assert clearance_error(5.0, 1.0) == clearance_error(2.0, 1.0) == -1.0
    assert clearance_error(0.5, 1.0) == 0.5
    assert clearance_error(-3.0, 1.0) == 4.0
    assert not targets_met(np.full(6, -0.5), collision=True)
    assert targets_met(np.full(6, -0.5))


def _core_on_the_nozzle(u):
    """A core of the same size placed on the planned nozzle body at the path's middle sample."""
    from winding_env import robot

    ref = u.reference
    k = ref.q.shape[0] // 2
    pose = robot.flange_pose(ref.q[k])
    body = pose[:3, 3] + pose[:3, :3] @ np.array([0.0, 0.0, 0.05])  # 50 mm down the nozzle body
    return TetrahedralCore(center=tuple(body), edge_length=u.core.edge_length)


@pytest.mark.parametrize("env_id", ["TetraWinding-v0", V1])
def test_a_collision_never_meets_the_spec_on_v1_while_v0_keeps_the_papers_four(env_id):
    e = gym.make(env_id, **TINY)
    try:
        u = e.unwrapped
        e.reset(seed=0)
        # put a core in the tool's way (as a product whose core sits there would, without planning one)
        name = u._current
        task = u._tasks[name]
        u._tasks[name] = dataclasses.replace(task, task=dataclasses.replace(task.task, core=_core_on_the_nozzle(u)))
        weights = GOOD if env_id == V1 else {"Q": GOOD["Q"], "R": GOOD["R"]}
        _, _, _, _, info = e.step(u.action_map.to_action(weights))
    finally:
        e.close()
    assert info["collision"] is not None and info["collision"]["worst"]["depth_mm"] > 0.0
    tracking = [info["e"][k] for k in ("e_rmse", "e_du", "e_sat", "e_max")]
    assert max(tracking) <= 0.0  # the tracking targets are met: only the collision can fail the part
    if env_id == V1:
        assert info["e"]["e_clear"] > 1.0 and not info["targets_met"]
    else:
        assert info["targets_met"]  # v0 is the paper's reproduction: its four targets only


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"pose_action": "yes"}, "pose_action"),
    ({"part_errors": 1}, "part_errors"),
    ({"nozzle_planner": "on"}, "nozzle_planner"),
    ({"winding_errors": True}, "exclude each other"),
    ({"clearance_target_mm": 0.0}, "clearance_target_mm"),
    ({"clearance_target_mm": float("nan")}, "clearance_target_mm"),
    ({"clearance_target_mm": 500.0}, "clearance_target_mm"),
    ({"tilt_target_deg": 0.0}, "tilt_target_deg"),
    ({"axis_weight": 0.0}, "axis_weight"),  # the initial w_axis must lie in the action's bounds
    ({"axis_weight": 1e3}, "axis_weight"),
    ({"posture_weight": 1e-4}, "posture_weight"),
    ({"posture_weight": True}, "posture_weight"),
    ({"pose_aware": False}, "pose_action"),
    ({"reward_weights": [1.0] * 4}, "reward_weights"),
])
def test_bad_new_keywords_are_refused_before_anything_runs(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make(V1, **TINY, **kwargs)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"pose_action": True}, "pose_action"),
    ({"part_errors": True, "winding_errors": True}, "exclude each other"),
])
def test_bad_new_keywords_are_refused_on_v0(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gym.make("TetraWinding-v0", **TINY, **kwargs)


def test_bad_reset_pose_options_are_refused(env):
    with pytest.raises(ValueError, match="pose"):
        env.reset(seed=0, options={"pose": [0.0, 1.0]})
    with pytest.raises(ValueError, match="pose"):
        env.reset(seed=0, options={"pose": "stiff"})
    with pytest.raises(ValueError, match="excludes"):
        env.reset(options={"snapshot": {}, "pose": [0.1, 1.0]})
    with pytest.raises(ValueError, match="shape"):
        env.reset(seed=0)
        env.step(np.zeros(9))
    v0 = gym.make("TetraWinding-v0", **TINY)
    try:
        with pytest.raises(ValueError, match="unknown reset options"):
            v0.reset(seed=0, options={"pose": [0.1, 1.0]})
    finally:
        v0.close()


def test_v1_pickles_snapshots_and_resumes_bit_identically(env):
    u = env.unwrapped
    a = u.action_map.to_action(GOOD)
    env.reset(seed=3)
    env.step(np.zeros(11))
    clone = pickle.loads(pickle.dumps(env))
    snap = u.snapshot()
    fresh = gym.make(V1, **TINY)
    try:
        fresh.reset(options={"snapshot": snap})
        obs1, r1, *_ = env.step(a)
        obs2, r2, *_ = clone.step(a)
        obs3, r3, *_ = fresh.step(a)
    finally:
        clone.close()
        fresh.close()
    np.testing.assert_array_equal(obs1, obs2)
    np.testing.assert_array_equal(obs1, obs3)
    assert r1 == r2 == r3


def test_v1_vector_env_runs_a_step():
    vec = gym.make_vec(V1, num_envs=2, vectorization_mode="sync", **TINY)
    try:
        obs, _ = vec.reset(seed=0)
        assert obs.shape == (2, 6)
        obs, rew, term, trunc, info = vec.step(np.zeros((2, 11), dtype=np.float32))
    finally:
        vec.close()
    assert obs.shape == (2, 6) and rew.shape == (2,)
    np.testing.assert_array_equal(obs[0], obs[1])


@pytest.mark.parametrize("scenario", ["wear", "changeover"])
def test_changing_scenarios_and_product_switches_run_on_v1(scenario):
    # wear drifts the conditions; changeover switches to the faster product, planned nozzle-aware too
    e = gym.make(V1, scenario=scenario, episode_length=20, **TINY)
    try:
        obs, info = e.reset(seed=1)
        seen, products = {str(info["conditions"])}, {info["product"]}
        for _ in range(20):
            obs, _, _, truncated, info = e.step(np.zeros(11))
            seen.add(str(info["conditions"]))
            products.add(info["product"])
    finally:
        e.close()
    assert obs.shape == (6,) and truncated
    if scenario == "changeover":  # the conditions stay, the product changes
        assert products == {"tetra80", "tetra80-fast"}
    else:
        assert len(seen) > 1 and products == {"tetra80"}
