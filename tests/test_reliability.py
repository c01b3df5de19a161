"""Failure cases forced for real, one per handler: a diverging repetition, a non-finite simulated state, an NMPC
backend that raises, and a PyBullet client that dies (before a repetition and in the middle of one).

Every test breaks the system the way it breaks in the field (weights past the stability limit of a weak servo, NaN
gains in the servo, exceptions from the solver, a disconnected physics server) and checks what the env promises
afterwards: the repetition's outcome, a finite observation, the reward ordering, and that the next repetition is
exactly what a healthy env computes. All on the short task (``layers=1, edges=2``). Last, the soak checks of
``scripts/soak.py`` (:mod:`agents.readings.soak`: no client, thread or file descriptor left by make/close cycles;
a flat RSS over a long run) at a small scale, and a planted leak that they must see.
"""

from __future__ import annotations

import json
import logging
import math

import gymnasium as gym
import numpy as np
import pybullet as pb
import pytest

import winding_env  # noqa: F401  (registers the id)
from agents.cli import soak as soak_cli
from agents.readings import soak
from winding_env.plant import PlantError

SHORT = {"layers": 1, "edges": 2}
IDENTITY = ([1.0] * 3, [1.0] * 6)
GOOD = ([100.0] * 3, [0.01] * 6)
STIFF = ([1e6] * 3, [1e-6] * 6)  # Q/R = 1e12: far past the stability limit of the servo loop
KPIS = ("rmse_mm", "max_error_mm", "mean_error_mm", "rms_du", "sat_ratio", "control_effort", "solver_failures",
        "n_steps")


def _action(env: gym.Env, weights: tuple[list[float], list[float]]) -> np.ndarray:
    return env.unwrapped.weights_to_action(*weights)


def _kpis(info: dict) -> dict:
    return {k: info["kpi"][k] for k in KPIS}


def _fresh_step_kpis(weights: tuple[list[float], list[float]], **kwargs: object) -> dict:
    """KPIs of one step with ``weights`` in a new, healthy env of the same configuration."""
    env = gym.make("TetraWinding-v0", **kwargs)
    try:
        env.reset(seed=0)
        return _kpis(env.step(_action(env, weights))[4])
    finally:
        env.close()


def _assert_abort_observation(env: gym.Env, obs: np.ndarray, bound_mm: float) -> None:
    """The observation of an aborted repetition: finite, inside the space, tracking errors at the bound."""
    assert obs.dtype == np.float32 and np.all(np.isfinite(obs))
    assert env.observation_space.contains(obs)
    targets = env.unwrapped.config.targets
    np.testing.assert_allclose(obs[0], (bound_mm - targets.rmse_mm) / targets.rmse_mm, rtol=1e-6)
    np.testing.assert_allclose(obs[3], (bound_mm - targets.max_error_mm) / targets.max_error_mm, rtol=1e-6)
    np.testing.assert_allclose(obs[1:3], env.observation_space.high[1:3])  # rms_du and sat at their largest values


# ---------------------------------------------------------------------------------------------- divergence
@pytest.fixture(scope="module")
def weak_servo():
    """A soft servo (40 rad/s) and a 100 mm bound: identity and Q/R = 10 complete, the stiff weights diverge."""
    env = gym.make("TetraWinding-v0", **SHORT, servo_bandwidth=40.0, abort_error_mm=100.0)
    yield env
    env.close()


def test_an_unstable_setting_on_a_weak_servo_aborts_on_the_tcp_error(weak_servo):
    env = weak_servo
    obs0, info0 = env.reset(seed=0)  # identity weights: lags the path but stays within the bound
    assert info0["aborted"] is None
    completed = [float(sum(info0["reward_terms"].values()))]
    _, r, _, _, info = env.step(_action(env, ([10.0] * 3, [1.0] * 6)))
    assert info["aborted"] is None
    completed.append(r)

    obs, r_abort, terminated, truncated, info = env.step(_action(env, STIFF))
    aborted = info["aborted"]
    assert aborted is not None and aborted["reason"] == "tcp_error"
    assert aborted["error_mm"] > 100.0 and math.isfinite(aborted["error_mm"])
    n_full = info0["kpi"]["n_steps"]
    assert aborted["step"] + 1 == info["kpi"]["n_steps"] < n_full  # stopped early, the log cut after that step
    assert len(info["trajectory"]["t"]) == info["kpi"]["n_steps"] + 1
    _assert_abort_observation(env, obs, 100.0)
    assert r_abort < min(completed)
    assert sum(info["reward_terms"].values()) == pytest.approx(r_abort)  # what a tuner reads after a reset
    assert info["targets_met"] is False and not terminated and not truncated

    # the env is ready: the next repetition is the one a healthy env runs (identity again: the reset's)
    obs_next, r_next, _, _, info_next = env.step(_action(env, IDENTITY))
    assert info_next["aborted"] is None
    np.testing.assert_array_equal(obs_next, obs0)
    assert _kpis(info_next) == _kpis(info0)
    assert r_next > r_abort


def test_an_aborted_repetition_ranks_below_every_completed_one_whatever_the_targets():
    """Targets near the abort bound and a reward weight of zero (both accepted): the ordering still holds.

    With the saturation target at 1 and a zero weight on ``e_du``, an abort's error vector has components whose
    square is below what a completed repetition with small errors gets (``e_i`` near -1); the reward of an abort
    must bound every completed repetition's from below anyway.
    """
    env = gym.make("TetraWinding-v0", **SHORT, rmse_target_mm=5.0, max_error_target_mm=9.0, sat_target=1.0,
                   reward_weights=(1.0, 0.0, 1.0, 1.0), abort_error_mm=10.0)
    try:
        env.reset(seed=0)
        _, r_good, _, _, info = env.step(_action(env, GOOD))  # sub-millimetre errors: every e_i near -1
        assert info["aborted"] is None and info["targets_met"]
        _, r_abort, _, _, info = env.step(_action(env, IDENTITY))  # lags the path by more than 10 mm
        assert info["aborted"] is not None and info["aborted"]["reason"] == "tcp_error"
        assert r_abort < r_good
    finally:
        env.close()


# ---------------------------------------------------------------------------------------------- non-finite state
@pytest.fixture(scope="module")
def env():
    e = gym.make("TetraWinding-v0", **SHORT)
    yield e
    e.close()


def test_a_non_finite_state_aborts_the_repetition_and_the_env_recovers(env, monkeypatch):
    plant = env.unwrapped._plant
    obs0, info0 = env.reset(seed=0)
    healthy_reward = float(sum(info0["reward_terms"].values()))
    original_reset = plant.reset

    def reset_with_nan_gains(q0, conditions):  # a servo whose gains are NaN: the simulation itself turns NaN
        original_reset(q0, conditions)
        plant._kp = np.full(6, np.nan)
        plant._ki = np.full(6, np.nan)

    monkeypatch.setattr(plant, "reset", reset_with_nan_gains)
    obs, reward, _, _, info = env.step(_action(env, IDENTITY))
    assert info["aborted"] is not None and info["aborted"]["reason"] == "non_finite_state"
    assert math.isnan(info["aborted"]["error_mm"])
    assert not plant.state_is_finite()  # the simulator's state really is NaN, nothing was mocked downstream
    _assert_abort_observation(env, obs, env.unwrapped.config.abort_error_mm)
    assert reward < healthy_reward and info["targets_met"] is False

    monkeypatch.undo()
    obs_next, _, _, _, info_next = env.step(_action(env, IDENTITY))  # the same PyBullet server, reset from NaN
    assert info_next["aborted"] is None
    np.testing.assert_array_equal(obs_next, obs0)
    assert _kpis(info_next) == _kpis(info0)


# ---------------------------------------------------------------------------------------------- solver exceptions
def test_a_backend_that_raises_costs_counted_failures_and_one_warning_per_repetition(env, monkeypatch, caplog):
    env.reset(seed=0)
    _, _, _, _, clean = env.step(_action(env, GOOD))
    assert clean["kpi"]["solver_failures"] == 0
    backend = env.unwrapped._controller._backend
    original_solve = backend.solve
    calls = {"n": 0, "raised": 0}

    def flaky_solve(x0, params):
        calls["n"] += 1
        if calls["n"] % 7 == 3:
            calls["raised"] += 1
            raise RuntimeError("simulated solver crash")
        return original_solve(x0, params)

    monkeypatch.setattr(backend, "solve", flaky_solve)
    # every sample through the backend's solve, none through the compiled control step (which never raises)
    monkeypatch.setattr(env.unwrapped._controller, "_compiled_step", None)
    caplog.set_level(logging.WARNING, logger="winding_env.nmpc.controller")
    infos = []
    for _ in range(2):
        before = calls["raised"]
        _, reward, _, _, info = env.step(_action(env, GOOD))
        infos.append(info)
        assert info["aborted"] is None and math.isfinite(reward)
        assert info["kpi"]["n_steps"] == clean["kpi"]["n_steps"]  # the repetition ran to its end
        assert info["kpi"]["solver_failures"] == calls["raised"] - before > 10
    warnings = [r for r in caplog.records if r.name == "winding_env.nmpc.controller" and r.levelno == logging.WARNING]
    assert len(warnings) == 2  # once per repetition, not once per exception
    assert all("simulated solver crash" in r.getMessage() for r in warnings)
    # the fallback (the shifted previous plan) keeps the TCP on the path: the KPIs stay close to the clean run's
    assert infos[0]["kpi"]["max_error_mm"] < 5.0 * clean["kpi"]["max_error_mm"]


# ---------------------------------------------------------------------------------------------- dead physics server
def test_a_client_disconnected_between_repetitions_is_restarted(caplog):
    kwargs = {**SHORT, "coulomb_friction": 3.0}  # friction lives in the server's motors: it must come back too
    expected = _fresh_step_kpis(GOOD, **kwargs)
    env = gym.make("TetraWinding-v0", **kwargs)
    try:
        env.reset(seed=0)
        old = env.unwrapped._plant.client_id
        pb.disconnect(physicsClientId=old)
        assert not pb.isConnected(physicsClientId=old)
        caplog.set_level(logging.WARNING, logger="winding_env.plant")
        _, _, _, _, info = env.step(_action(env, GOOD))
        assert pb.isConnected(physicsClientId=env.unwrapped._plant.client_id)
        assert any("disconnected" in r.getMessage() for r in caplog.records if r.name == "winding_env.plant")
        assert info["aborted"] is None
        assert _kpis(info) == expected
    finally:
        env.close()


def test_a_client_that_dies_mid_repetition_is_restarted_and_the_repetition_rerun(caplog):
    kwargs = {**SHORT, "coulomb_friction": 3.0, "joint_noise_std": 1e-5}  # noise: the rerun must redraw it
    expected = _fresh_step_kpis(GOOD, **kwargs)
    env = gym.make("TetraWinding-v0", **kwargs)
    try:
        env.reset(seed=0)
        plant = env.unwrapped._plant
        original_step = plant.step
        calls = {"n": 0}

        def dying_step(u_cmd, anchor=None):
            calls["n"] += 1
            if calls["n"] == 40:  # the server dies once, 40 control steps into the repetition
                pb.disconnect(physicsClientId=plant.client_id)
            return original_step(u_cmd, anchor)

        plant.step = dying_step
        plant.compiled_loop = lambda *args: None  # the Python loop's steps (the compiled loop: the test below)
        caplog.set_level(logging.WARNING)
        _, _, _, _, info = env.step(_action(env, GOOD))
        assert calls["n"] == 40 + info["kpi"]["n_steps"]  # the repetition was run again from its start
        messages = [r.getMessage() for r in caplog.records]
        assert any("PyBullet failed during a repetition" in m for m in messages)
        assert info["aborted"] is None
        assert _kpis(info) == expected
        # and the episode goes on normally
        _, _, _, _, info2 = env.step(_action(env, GOOD))
        assert info2["aborted"] is None and info2["kpi"]["n_steps"] == expected["n_steps"]
    finally:
        env.close()


def test_a_client_that_dies_inside_the_compiled_loop_is_restarted_and_the_repetition_rerun(caplog):
    expected = _fresh_step_kpis(GOOD, **SHORT)
    env = gym.make("TetraWinding-v0", **SHORT)  # the compiled loop runs the repetition
    try:
        env.reset(seed=0)
        plant, controller = env.unwrapped._plant, env.unwrapped._controller
        if plant.compiled_loop() is None:
            pytest.skip("the compiled physics steps or PyBullet's C API are not available here")
        original_solve = controller.solve
        calls = {"n": 0}

        def dying_solve(*args):  # the loop calls the controller between its physics steps
            calls["n"] += 1
            if calls["n"] == 40:
                pb.disconnect(physicsClientId=plant.client_id)
            return original_solve(*args)

        controller.solve = dying_solve
        caplog.set_level(logging.WARNING)
        _, _, _, _, info = env.step(_action(env, GOOD))
        assert calls["n"] == 40 + info["kpi"]["n_steps"]  # the repetition was run again from its start
        assert any("PyBullet failed during a repetition" in r.getMessage() for r in caplog.records)
        assert info["aborted"] is None and _kpis(info) == expected
    finally:
        env.close()


@pytest.mark.parametrize("loop", ["python", "compiled"])
def test_a_pybullet_error_with_a_live_client_is_not_retried_forever(env, monkeypatch, loop):
    env.reset(seed=0)
    plant = env.unwrapped._plant

    def broken(*args):
        raise pb.error("simulated failure of a live server")

    if loop == "python":
        monkeypatch.setattr(plant, "compiled_loop", lambda *args: None)
        monkeypatch.setattr(plant, "step", broken)
    else:  # raised inside the compiled loop, from the controller it calls
        monkeypatch.setattr(env.unwrapped._controller, "solve", broken)
    with pytest.raises(PlantError, match="still connected"):
        env.step(_action(env, GOOD))
    monkeypatch.undo()
    _, _, _, _, info = env.step(_action(env, GOOD))  # the env is still usable
    assert info["aborted"] is None


# ---------------------------------------------------------------------------------------------- long runs
def test_soak_at_a_small_scale_leaks_nothing(tmp_path):
    """``scripts/soak.py`` at a tenth of its scale (the full 50 cycles and 500 repetitions take about 40 s).

    The RSS bound is the full run's 20 MB scaled to 60 repetitions.
    """
    out = tmp_path / "soak.json"
    status = soak_cli.main(["--cycles", "10", "--repetitions", "60", "--warmup", "5", "--rss-limit-mb", "2.4",
                        "--json", str(out)])
    data = json.loads(out.read_text())
    cycles, run = data["lifecycle"], data["long_run"]
    assert cycles["fds_after"] <= cycles["fds_before"] and cycles["threads_after"] <= cycles["threads_before"]
    assert cycles["still_connected"] == [] and len(cycles["clients_after"]) <= len(cycles["clients_before"])
    assert len(cycles["client_ids_used"]) <= 2  # ids are recycled: a leak would make them grow
    assert run["repetitions"] == 60 and run["rss_growth_mb"] < 2.4
    assert run["fds_after"] <= run["fds_before"] and run["threads_after"] <= run["threads_before"]
    assert status == 0 and data["ok"]


def test_the_soak_check_sees_a_leaked_client(monkeypatch):
    """The lifecycle check is not blind: envs whose close() leaves the client connected are reported."""
    from winding_env.envs.tetra_winding import TetraWindingEnv

    leaked: list[int] = []
    monkeypatch.setattr(TetraWindingEnv, "close", lambda self: leaked.append(self._plant.client_id))
    try:
        result = soak.lifecycle_check(3, {"layers": 1, "edges": 1})
    finally:
        monkeypatch.undo()
        for cid in leaked:
            if pb.isConnected(physicsClientId=cid):
                pb.disconnect(physicsClientId=cid)
    assert len(leaked) == 4  # the unmeasured first cycle and three measured ones
    assert not result["ok"]
    assert result["still_connected"] == sorted(leaked[1:])
    # each env holds two clients, the plant's and its clearance scene's
    assert len(result["clients_after"]) == len(result["clients_before"]) + 2 * 3
