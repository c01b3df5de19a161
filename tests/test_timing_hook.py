"""The rollout's timing hook: it sees every control step, and leaves every result bit-identical."""

import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from loop_parts import SHORT, logs_equal, short_loop_parts

import winding_env  # noqa: F401
from agents.readings.solver_bench import profile_fractions, profile_text
from winding_env.rollout import StepTiming, TimingProfile, run_repetition

GOOD = {"Q": np.full(3, 100.0), "R": np.full(6, 0.01)}


@pytest.fixture(scope="module")
def parts():
    yield from short_loop_parts()



def test_the_hook_sees_every_control_step_and_changes_nothing(parts):
    ref, ctrl, plant = parts
    plain, abort = run_repetition(ref, ctrl, plant, GOOD["Q"], GOOD["R"])
    seen: list[StepTiming] = []
    timed, abort_timed = run_repetition(ref, ctrl, plant, GOOD["Q"], GOOD["R"], on_step=seen.append)
    assert abort is None and abort_timed is None
    logs_equal(plain, timed)
    assert [t.step for t in seen] == list(range(ref.n_samples - 1))
    for t in seen:
        assert 0.0 < t.solve_s <= t.nmpc_s and t.plant_s > 0.0
        assert t.nmpc_s + t.plant_s <= t.total_s and t.parameters_s >= 0.0 and t.loop_s >= 0.0
    # the hook's solve times are the log's
    np.testing.assert_array_equal([t.solve_s for t in seen], timed.solve_time_s)


def test_the_hook_sees_the_step_of_an_abort(parts):
    ref, ctrl, plant = parts
    seen: list[StepTiming] = []
    log, abort = run_repetition(ref, ctrl, plant, np.ones(3), np.ones(6), abort_error=1e-6, on_step=seen.append)
    assert abort is not None and abort.reason == "tcp_error"
    assert [t.step for t in seen] == list(range(abort.step + 1)) == list(range(len(log.u)))


def test_timing_profile_sums_the_steps():
    prof = TimingProfile()
    prof(StepTiming(step=0, nmpc_s=3.0, solve_s=2.0, plant_s=4.0, total_s=10.0))
    prof(StepTiming(step=1, nmpc_s=1.0, solve_s=0.5, plant_s=1.0, total_s=3.0))
    assert prof.steps == 2
    assert prof.split() == {"plant": 5.0, "nmpc_solve": 2.5, "nmpc_parameters": 1.5, "loop": 4.0}
    assert sum(prof.split().values()) == prof.total_s


def test_env_timing_hook_leaves_observations_and_infos_bit_identical():
    env = gym.make("TetraWinding-v0", **SHORT)
    try:
        plain = env.reset(seed=0, options=GOOD)
        with env.unwrapped.timing_hook() as profile:
            timed = env.reset(seed=0, options=GOOD)
        assert env.unwrapped.last_solver_stats == {}  # rti evaluates through Function.buffer: no stats
        after = env.reset(seed=0, options=GOOD)
    finally:
        env.close()
    assert data_equivalence(plain, timed) and data_equivalence(plain, after)
    assert isinstance(profile, TimingProfile)
    assert profile.steps == len(plain[1]["trajectory"]["u"])  # one repetition, every step; none after the block
    assert sum(profile.split().values()) == pytest.approx(profile.total_s)


def test_ipopt_solver_stats_can_be_read_at_every_step():
    env = gym.make("TetraWinding-v0", solver="ipopt", **SHORT)
    try:
        iterations: list[int] = []
        with env.unwrapped.timing_hook(lambda t: iterations.append(env.unwrapped.last_solver_stats["iter_count"])):
            _, info = env.reset(options=GOOD)
    finally:
        env.close()
    assert len(iterations) == len(info["trajectory"]["u"]) and min(iterations) >= 1


def test_solver_bench_profile_splits_one_repetition(capsys):
    from agents.cli import solver_bench

    assert solver_bench.main(["--profile", "--layers", "1", "--repeats", "2", "--json"]) == 0
    out = capsys.readouterr().out
    profile = json.loads(out[out.find("{"):])  # under pytest, qpOASES' banner can land in the captured stdout
    assert profile["backend"] == "rti" and profile["steps"] == 591  # the 1-layer task's control steps
    assert set(profile["seconds"]) == {"plant", "nmpc_solve", "nmpc_parameters", "loop", "outside_loop"}
    assert min(profile["seconds"].values()) > 0.0
    assert sum(profile["seconds"].values()) == pytest.approx(profile["repetition_s"])
    fractions = profile_fractions(profile)
    assert sum(v for k, v in fractions.items() if k != "repetition_s") == pytest.approx(1.0)
    assert "NMPC parameters (M, h, warm start)" in profile_text(profile)
    assert len(profile["rtf_all"]) == 2 and profile["rtf"] == pytest.approx(sum(profile["rtf_all"]) / 2)
    assert min(profile["rtf_all"]) > 0.0
    assert "real-time factor without the timing hook (the compiled loop where it runs): median" in profile_text(profile)
    # the floor: PyBullet's calls alone take part of the plant's time, so their ceiling is above the factor
    assert 0.0 < profile["physics_floor_s"] < profile["seconds"]["plant"]
    assert profile["rtf_ceiling"] > profile["rtf"]
    assert "PyBullet's own calls alone" in profile_text(profile)


def test_the_physics_floor_leaves_the_next_repetition_as_it_was():
    import gymnasium as gym

    env = gym.make("TetraWinding-v0", layers=1, edges=1)
    try:
        before, _ = env.reset(seed=0)
        seconds = env.unwrapped.physics_floor_s(50)
        after, _ = env.reset(seed=0)
        for bad in (0, -3, 2.5, True):
            with pytest.raises(ValueError, match="steps must be a positive integer"):
                env.unwrapped.physics_floor_s(bad)
    finally:
        env.close()
    assert seconds > 0.0
    np.testing.assert_array_equal(before, after)


@pytest.mark.parametrize("repeats", [0, -1, 1.5, True])
def test_the_profile_refuses_a_repeat_count_that_is_not_a_positive_integer(repeats):
    from agents.readings.solver_bench import run_profile

    with pytest.raises(ValueError, match="repeats"):
        run_profile(layers=1, repeats=repeats)
