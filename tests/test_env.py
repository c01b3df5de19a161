"""TetraWinding-v0 through the Gymnasium API, on the short task (layers=1)."""

import gc
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pybullet as pb
import pytest
from gymnasium.utils.env_checker import check_env

import winding_env.envs  # registers the id

SHORT = {"layers": 1}
# The checkers run some thirty repetitions with random weights: one edge of one layer keeps them quick.
CHECK = {"layers": 1, "edges": 1}
GOOD = ([100.0] * 3, [0.01] * 6)  # Q/R = 1e4
AGGRESSIVE = ([1e3] * 3, [1e-2] * 6)  # Q/R = 1e5: past the stability limit of the servo loop
from winding_env.kpi import WALL_CLOCK_KPIS as TIMING_KPIS  # noqa: E402  (machine-dependent)


@pytest.fixture(scope="module")
def env():
    e = gym.make("TetraWinding-v0", **SHORT)
    yield e
    e.close()


def test_make_and_both_checkers_with_warnings_as_errors():
    """The design's headline call warns of nothing, and both checkers pass with warnings as errors (v1 too:
    tests/test_v1.py). check_env compares the infos of repeated steps: the defaults keep wall-clock solve
    times out of them."""
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        e = gym.make("TetraWinding-v0", **CHECK)
        check_env(e.unwrapped, skip_render_check=True)
        sb3_check_env(e.unwrapped, warn=True)
    e.close()
    assert gym.spec("TetraWinding-v1").id == "TetraWinding-v1"  # v1 stays registered beside it


def test_spaces_and_weight_mapping(env):
    u = env.unwrapped
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (9,), np.float32)
    assert env.observation_space.shape == (4,) and env.observation_space.dtype == np.float32
    q, r = np.array([1.0, 3.3e2, 1e6]), np.array([1e-6, 1e-5, 2e-3, 0.1, 0.5, 1.0])
    a = u.weights_to_action(q, r)
    np.testing.assert_allclose(a[[0, 2, 3, 8]], [-1.0, 1.0, -1.0, 1.0])
    q2, r2 = u.action_to_weights(a)
    np.testing.assert_allclose(q2, q, rtol=1e-12)
    np.testing.assert_allclose(r2, r, rtol=1e-12)
    np.testing.assert_allclose(u.weights_to_action(*u.action_to_weights(np.linspace(-1, 1, 9))), np.linspace(-1, 1, 9))
    with pytest.raises(ValueError, match="bounds"):
        u.weights_to_action([0.5, 1, 1], [1e-3] * 6)


def test_reset_runs_a_real_repetition_with_identity_weights(env):
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    assert info["weights"] == {"Q": [1.0] * 3, "R": [1.0] * 6}
    kpi = info["kpi"]
    for key in ("rmse_mm", "max_error_mm", "mean_error_mm", "rms_du", "sat_ratio", "control_effort",
                "solver_failures", "tilt_rms_deg", "tilt_max_deg", "alignment_rms_deg", "alignment_max_deg"):
        assert key in kpi
    # wall-clock figures are kept out of info (not a function of seed and actions), in last_timing
    assert not set(kpi) & TIMING_KPIS
    timing = env.unwrapped.last_timing
    assert set(timing) == TIMING_KPIS and 0.0 < timing["solve_time_ms_mean"] <= timing["solve_time_ms_max"]
    assert info["aborted"] is None and info["conditions"]["payload_mass"] == 1.0 and info["product"] == "tetra80"
    np.testing.assert_allclose(obs[0], (kpi["rmse_mm"] - 1.0) / 1.0, rtol=1e-6)
    np.testing.assert_allclose(obs[3], (kpi["max_error_mm"] - 2.0) / 2.0, rtol=1e-6)
    traj = info["trajectory"]
    n = kpi["n_steps"]
    assert traj["p_ref"].shape == (n + 1, 3) and traj["q"].shape == (n + 1, 6) and traj["u"].shape == (n, 6)
    obs2, _ = env.reset(options={"Q": GOOD[0], "R": GOOD[1]})
    assert obs2[0] < obs[0]


def test_landscape_weights_matter_in_both_directions(env):
    """Identity misses the RMSE target, a good setting meets all targets, an aggressive one degrades."""
    _, info_id = env.reset(seed=0)
    u = env.unwrapped
    _, r_good, term_good, _, info_good = env.step(u.weights_to_action(*GOOD))
    _, r_aggr, _, _, info_aggr = env.step(u.weights_to_action(*AGGRESSIVE))
    k_id, k_good, k_aggr = info_id["kpi"], info_good["kpi"], info_aggr["kpi"]
    assert k_id["rmse_mm"] > 1.0
    assert term_good and info_good["targets_met"]
    assert k_good["rmse_mm"] <= 1.0 and k_good["max_error_mm"] <= 2.0
    assert k_aggr["rms_du"] > 0.025 or k_aggr["sat_ratio"] > 0.01
    assert k_aggr["rms_du"] > 2 * k_good["rms_du"] or k_aggr["sat_ratio"] > k_good["sat_ratio"] + 0.01
    assert r_good > r_aggr


def test_bad_actions(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(8))
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.array([0.0] * 8 + [np.nan]))
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.array([np.inf] + [0.0] * 8))
    a = env.unwrapped.weights_to_action(*GOOD)
    a[0] = 1.7
    _, _, _, _, info = env.step(a)
    assert info["action_clipped"]
    assert info["weights"]["Q"][0] == pytest.approx(1e6)
    _, _, _, _, info = env.step(env.unwrapped.weights_to_action(*GOOD))
    assert not info["action_clipped"]


def test_bad_constructor_and_reset_arguments():
    with pytest.raises(ValueError, match="render_mode"):
        winding_env.envs.TetraWindingEnv(render_mode="human", **SHORT)
    with pytest.raises(ValueError, match="edges"):
        gym.make("TetraWinding-v0", layers=1, edges=9)
    with pytest.raises(ValueError, match="bounds"):
        gym.make("TetraWinding-v0", initial_q=(0.5, 1.0, 1.0), **SHORT)
    e = gym.make("TetraWinding-v0", **SHORT)
    with pytest.raises(ValueError, match="unknown reset options"):
        e.reset(options={"q": [1, 1, 1]})
    e.close()


def _run(seed, actions):
    e = gym.make("TetraWinding-v0", **SHORT)
    obs, info = e.reset(seed=seed)
    out = [(obs, {k: v for k, v in info["kpi"].items() if k not in TIMING_KPIS})]
    for a in actions:
        obs, _, _, _, info = e.step(a)
        out.append((obs, {k: v for k, v in info["kpi"].items() if k not in TIMING_KPIS}))
    e.close()
    return out


def test_seeded_determinism_bit_identical():
    from gymnasium.utils.env_checker import data_equivalence

    actions = [np.linspace(-0.5, 0.5, 9)]
    first, second = _run(7, actions), _run(7, actions)
    assert data_equivalence(first, second, exact=True)


def test_measurement_noise_is_seeded():
    def noisy(seed):
        e = gym.make("TetraWinding-v0", joint_noise_std=1e-4, **SHORT)
        obs, _ = e.reset(seed=seed)
        e.close()
        return obs

    a, b, c = noisy(1), noisy(1), noisy(2)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_env_pickles_and_keeps_working(env):
    env.reset(seed=5)
    clone = pickle.loads(pickle.dumps(env))
    a = env.unwrapped.weights_to_action(*GOOD)
    obs1, r1, *_ = env.step(a)
    obs2, r2, *_ = clone.step(a)
    np.testing.assert_array_equal(obs1, obs2)
    assert r1 == r2
    clone.close()


def test_async_vector_env_runs_a_step():
    vec = gym.make_vec("TetraWinding-v0", num_envs=2, vectorization_mode="async", layers=1)
    obs, _ = vec.reset(seed=0)
    assert obs.shape == (2, 4)
    obs, rew, term, trunc, info = vec.step(np.zeros((2, 9), dtype=np.float32))
    assert obs.shape == (2, 4) and rew.shape == (2,)
    np.testing.assert_array_equal(obs[0], obs[1])  # same weights, same deterministic task
    vec.close()


def test_render_rgb_array():
    e = gym.make("TetraWinding-v0", render_mode="rgb_array", **SHORT)
    e.reset(seed=0)
    img = e.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert img.std() > 5  # not a blank canvas
    e.close()


def test_make_close_releases_physics_clients():
    ids = []
    for _ in range(50):
        e = gym.make("TetraWinding-v0", **SHORT)
        ids.append(e.unwrapped._plant.client_id)
        e.close()
    gc.collect()
    assert all(not pb.isConnected(physicsClientId=i) for i in ids)
    # ids are recycled once released: a leak would make them grow without bound
    assert len(set(ids)) <= 2
