"""The feedforward learner: the law's parts, the env's correction (the KPIs always against the true path), the
error norm falling under a fixed drift, the safeguard, and the tuner that pairs it with any weight tuner."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import winding_env  # noqa: F401  (registers the ids)
from agents.base import Tuner
from agents.feedforward import (
    FeedforwardConfig,
    FeedforwardLearner,
    FeedforwardTuner,
    lead_shift,
    moving_average,
    p_type_update,
    q_filter,
)
from agents.fixed import FixedWeightsTuner
from agents.runs.log import RunLog
from winding_env.envs.correction import MAX_TCP_OFFSET, ReferenceCorrection
from winding_env.reference import Reference

#: The worn end of the ``wear`` preset: the worn friction levels, the servo at 145 rad/s.
WORN = {"viscous_friction": [6.0, 6.0, 4.0, 1.0, 1.0, 1.0], "coulomb_friction": [8.0, 8.0, 5.0, 1.5, 1.5, 1.5],
        "servo_bandwidth": 145.0}
SHORT = {"layers": 1, "edges": 2}
X = 3.75  # the nominal-best tied weights
WEIGHTS = {"Q": [10 ** (X / 2)] * 3, "R": [10 ** (-X / 2)] * 6}


# ---------------------------------------------------------------------------------------------- the law
def test_lead_shift_takes_the_error_of_a_later_sample_and_holds_the_last():
    e = np.arange(5.0)[:, None]
    np.testing.assert_array_equal(lead_shift(e, 2)[:, 0], [2.0, 3.0, 4.0, 4.0, 4.0])
    np.testing.assert_array_equal(lead_shift(e, 0), e)


def test_the_moving_average_is_centred_so_it_delays_nothing():
    impulse = np.zeros((21, 1))
    impulse[10] = 1.0
    out = moving_average(impulse, 5)[:, 0]
    np.testing.assert_allclose(out[8:13], 0.2)
    assert np.sum(np.abs(out)) == pytest.approx(1.0) and np.all(out[:8] == 0.0) and np.all(out[13:] == 0.0)
    ramp = np.arange(30.0)[:, None]
    np.testing.assert_allclose(moving_average(ramp, 9)[4:-4], ramp[4:-4])  # a line passes unchanged
    np.testing.assert_allclose(moving_average(np.full((7, 2), 3.0), 5), 3.0)  # the ends padded by their values


def test_the_butterworth_filter_passes_a_slow_sine_without_a_phase_shift_and_cuts_a_fast_one():
    dt = 0.008
    t = np.arange(0.0, 4.0, dt)[:, None]
    slow = np.sin(2 * np.pi * 1.0 * t)
    out = q_filter(slow, "butterworth", 9, 8.0, dt)
    middle = slice(100, -100)
    assert np.max(np.abs(out[middle] - slow[middle])) < 0.01  # no delay (one sample of delay: 0.05)
    fast = np.sin(2 * np.pi * 40.0 * t)
    assert np.max(np.abs(q_filter(fast, "butterworth", 9, 8.0, dt)[middle])) < 0.01


def test_one_p_type_update_by_hand():
    c = np.zeros((6, 3))
    e = np.tile(np.arange(6.0)[:, None], (1, 3))
    out = p_type_update(c, e, gain=0.5, lead=1, kind="moving-average", window=1)
    np.testing.assert_allclose(out[:, 0], 0.5 * np.array([1.0, 2.0, 3.0, 4.0, 5.0, 5.0]))
    out = p_type_update(np.ones((6, 3)), e, gain=0.5, lead=0, kind="moving-average", window=3)
    np.testing.assert_allclose(out[1:5, 0], 1.0 + 0.5 * np.arange(1.0, 5.0))  # the centred window keeps a line


# ---------------------------------------------------------------------------------------------- the correction
def _reference(k: int = 5) -> Reference:
    t = 0.008 * np.arange(k)
    q = np.tile(np.linspace(0.0, 0.1, k)[:, None], (1, 6))
    u = np.vstack([np.diff(q, axis=0) / 0.008, np.zeros((1, 6))])
    return Reference(t=t, p=np.zeros((k, 3)), q=q, u=u, waypoints=np.zeros((2, 3)),
                     waypoint_samples=np.array([0, k - 1]), tcp_speed=0.2)


def test_a_correction_shifts_every_sample_but_the_first_and_leaves_the_reference_alone():
    ref = _reference()
    corr = ReferenceCorrection(np.full((5, 3), 0.001), np.full((5, 6), 0.01))
    out = corr.apply(ref)
    np.testing.assert_array_equal(out.p[0], ref.p[0])
    np.testing.assert_array_equal(out.q[0], ref.q[0])
    np.testing.assert_allclose(out.p[1:], 0.001)
    np.testing.assert_allclose(out.q[1:], ref.q[1:] + 0.01)
    np.testing.assert_allclose(out.u[:-1], np.diff(out.q, axis=0) / 0.008)
    assert np.all(ref.p == 0.0) and out.t is ref.t  # the true reference untouched
    assert corr.summary()["tcp_max_mm"] == pytest.approx(1e3 * 0.001 * np.sqrt(3))
    with pytest.raises(ValueError, match="6 samples, the reference 5"):
        ReferenceCorrection(np.zeros((6, 3))).apply(ref)
    with pytest.raises(ValueError, match="exceeds the bound"):
        ReferenceCorrection(np.full((5, 3), 2 * MAX_TCP_OFFSET))


@pytest.fixture(scope="module")
def worn_env():
    env = gym.make("TetraWinding-v0", **SHORT, **WORN)
    yield env
    env.close()


def test_the_kpis_are_measured_against_the_true_path_not_the_corrected_one(worn_env):
    env = worn_env.unwrapped
    true = env.reference
    offset = np.zeros((true.n_samples, 3))
    offset[:, 2] = 0.003  # ask for a path 3 mm above the true one
    _, info = worn_env.reset(seed=0, options={**WEIGHTS, "correction": ReferenceCorrection(offset)})
    traj, err = info["trajectory"], info["tracking_error"]
    np.testing.assert_array_equal(traj["p_ref"], true.p)  # the log holds the true path
    np.testing.assert_array_equal(traj["q_ref"], true.q)
    np.testing.assert_array_equal(err["tcp"], traj["p_meas"] - true.p)
    np.testing.assert_array_equal(err["joints"], traj["q"] - true.q)
    d_true = 1e3 * np.linalg.norm(traj["p_meas"] - true.p, axis=1)
    assert info["kpi"]["rmse_mm"] == pytest.approx(float(np.sqrt(np.mean(d_true**2))), rel=1e-12)
    assert info["kpi"]["max_error_mm"] == pytest.approx(float(np.max(d_true)), rel=1e-12)
    # the arm followed the raised path: measured against it, the error would be far smaller than the KPI says
    assert np.median(1e3 * err["tcp"][:, 2]) > 2.0
    d_corrected = 1e3 * np.linalg.norm(traj["p_meas"] - (true.p + offset), axis=1)
    assert np.sqrt(np.mean(d_corrected[1:] ** 2)) < 0.5 * info["kpi"]["rmse_mm"]
    assert info["correction"]["tcp_max_mm"] == pytest.approx(3.0)


def test_a_zero_correction_winds_the_same_part_as_none_and_reset_clears_a_correction(worn_env):
    env = worn_env.unwrapped
    plain_obs, plain = worn_env.reset(seed=0, options=WEIGHTS)
    assert plain["correction"] is None and env.correction is None
    zero = ReferenceCorrection.zeros(env.reference.n_samples)
    obs, info = worn_env.reset(seed=0, options={**WEIGHTS, "correction": zero})
    np.testing.assert_array_equal(obs, plain_obs)
    assert info["kpi"] == plain["kpi"] and info["correction"] == {"tcp_max_mm": 0.0, "tcp_rms_mm": 0.0,
                                                                   "joints_max_rad": 0.0}
    action = env.action_map.to_action(WEIGHTS)
    *_, stepped = worn_env.step(action)
    assert stepped["correction"] is not None  # kept from step to step until replaced
    env.set_correction(None)
    *_, stepped = worn_env.step(action)
    assert stepped["correction"] is None
    env.set_correction({"tcp": np.zeros((env.reference.n_samples, 3))})  # the dict form
    worn_env.reset(seed=0, options=WEIGHTS)
    assert env.correction is None  # a reset without the option clears it


def test_a_correction_of_another_reference_is_not_applied(worn_env):
    env = worn_env.unwrapped
    plain_obs, _ = worn_env.reset(seed=0, options=WEIGHTS)
    other = ReferenceCorrection(np.full((env.reference.n_samples + 1, 3), 0.003))
    obs, info = worn_env.reset(seed=0, options={**WEIGHTS, "correction": other})
    assert info["correction"] is None
    np.testing.assert_array_equal(obs, plain_obs)


# ---------------------------------------------------------------------------------------------- convergence, safeguard
def test_the_error_norm_falls_from_repetition_to_repetition_under_a_fixed_drift(worn_env):
    """The worn arm on the short task: each correction lowers the TCP error norm, until a floor it keeps."""
    tuner = FeedforwardTuner(FixedWeightsTuner(WEIGHTS["Q"], WEIGHTS["R"]))
    result = tuner.run(worn_env, budget=6, seed=0)
    norms = [h["norm_mm"] for h in tuner.learner.history]
    rmse = [ev.kpi["rmse_mm"] for ev in result.evaluations]
    np.testing.assert_allclose(norms, rmse, rtol=1e-9)  # the norm the safeguard watches is the KPI's
    assert all(b < a for a, b in zip(norms[:4], norms[1:4], strict=False)), norms
    assert all(n <= 1.05 * min(norms[:i + 1]) for i, n in enumerate(norms)), norms
    assert norms[-1] < 0.75 * norms[0]
    assert tuner.learner.resets == 0 and tuner.learner.backoffs == 0
    assert [ev.info.get("correction") is not None for ev in result.evaluations] == [False] + [True] * 5
    filtered = [h["filtered_mm"] for h in tuner.learner.history]
    assert filtered[3] < 0.5 * filtered[0]  # inside the Q-filter's band the error falls the most


def test_the_safeguard_resets_a_diverging_correction(worn_env):
    """No Q-filter, no lead and a gain near 2: the update diverges; the safeguard falls back to no correction."""
    config = FeedforwardConfig(gain=1.9, lead=0, window=1, max_backoffs=0)
    tuner = FeedforwardTuner(FixedWeightsTuner(WEIGHTS["Q"], WEIGHTS["R"]), config)
    result = tuner.run(worn_env, budget=3, seed=0)
    first, diverged, after = result.evaluations
    assert diverged.kpi["rmse_mm"] > 1.5 * first.kpi["rmse_mm"]  # the correction made the part worse ...
    assert [h["action"] for h in tuner.learner.history][:2] == ["update", "reset"]
    assert tuner.learner.resets == 1 and "correction" not in after.info  # ... so the next ran without one
    assert after.kpi == first.kpi  # the same part as with no correction at all
    assert tuner.learner.history[2]["gain"] == pytest.approx(0.95)  # and learning restarts at half the gain


def _info(error_mm: float, corrected: bool, n: int = 40, aborted: bool = False) -> dict:
    tcp = np.zeros((n, 3))
    tcp[:, 0] = 1e-3 * error_mm
    return {"tracking_error": {"tcp": tcp, "joints": np.zeros((n, 6))}, "aborted": {"reason": "x"} if aborted else None,
            "correction": {"tcp_max_mm": 1.0} if corrected else None, "trajectory": {"t": 0.008 * np.arange(n)}}


def test_the_safeguard_backs_off_accepts_a_plant_step_and_resets_on_growth():
    learner = FeedforwardLearner(FeedforwardConfig(gain=0.8, growth_tolerance=0.2, max_backoffs=2, reset_ratio=3.0))
    learner.observe(_info(1.0, corrected=False))  # the baseline
    assert learner.correction is not None and learner.history[-1]["action"] == "update"
    learner.observe(_info(0.5, corrected=True))  # better: accepted
    learner.observe(_info(0.8, corrected=True))  # +60 %: a failed step, half the gain
    assert learner.history[-1]["action"] == "backoff" and learner.history[-1]["gain"] == pytest.approx(0.4)
    learner.observe(_info(0.75, corrected=True))  # about as bad: the plant moved, accepted
    assert learner.history[-1]["action"] == "update" and learner.history[-1]["gain"] == pytest.approx(0.8)
    for _ in range(2):
        learner.observe(_info(learner.history[-1]["norm_mm"] * 1.5, corrected=True))  # growing, twice
        assert learner.history[-1]["action"] == "backoff"
    # the smaller step helped (far below the failed norm: the step was at fault, not the plant), but not down to
    # the last accepted level: a third failed step in a row, and the learner falls back to no correction
    learner.observe(_info(learner.history[-1]["norm_mm"] * 0.7, corrected=True))
    assert learner.history[-1]["action"] == "reset" and learner.correction is None and learner.resets == 1
    learner.observe(_info(1.0, corrected=False))
    learner.observe(_info(3.5, corrected=True))  # beyond 3 x the uncorrected error: a reset at once
    assert learner.history[-1]["action"] == "reset" and learner.resets == 2
    learner.observe(_info(1.0, corrected=False, aborted=True))
    assert learner.history[-1]["action"] == "reset"
    learner.observe({"correction": None})  # replayed from a log: no error trajectory, nothing learnt
    assert learner.history[-1]["action"] == "skip" and learner.correction is None


# ---------------------------------------------------------------------------------------------- the tuner
class _StopsAtOnce(FixedWeightsTuner):
    """Fixed weights whose stopping rule fires after the first repetition (the rest are held)."""

    def __init__(self) -> None:
        super().__init__(WEIGHTS["Q"], WEIGHTS["R"])
        self.told = 0

    def tell(self, action, obs, reward, info) -> None:
        self.told += 1

    @property
    def done(self) -> bool:
        return self.told >= 1


def test_the_learner_keeps_learning_while_the_weights_are_held_and_the_log_keeps_no_trajectory(worn_env, tmp_path):
    base = _StopsAtOnce()
    tuner = FeedforwardTuner(base)
    log = RunLog(tmp_path / "run.jsonl", {"test": "feedforward"})
    result = tuner.run(worn_env, budget=4, seed=0, log=log, hold=True)
    assert [ev.purpose for ev in result.evaluations] == ["initial", "hold", "hold", "hold"]
    assert base.told == 1 and len(tuner.learner.history) == 4  # the weights stopped, the learner did not
    assert result.evaluations[-1].kpi["rmse_mm"] < result.evaluations[0].kpi["rmse_mm"]
    for record in log.evaluations():
        assert "trajectory" not in record["info"] and "tracking_error" not in record["info"]
    assert "correction" in log.evaluations()[-1]["info"]
    assert tuner.summary()["feedforward"]["resets"] == 0 and tuner.config_dict()["base"]["name"] == "fixed"


def test_an_episode_boundary_hands_the_correction_to_reset():
    """A new episode's reset clears the env's correction: the tuner gives it back in the reset options."""
    env = gym.make("TetraWinding-v0", **SHORT, **WORN, episode_length=1)
    try:
        tuner = FeedforwardTuner(FixedWeightsTuner(WEIGHTS["Q"], WEIGHTS["R"]))
        result = tuner.run(env, budget=3, seed=0)
        assert [ev.episode for ev in result.evaluations] == [0, 0, 1]  # the third is a reset
        assert result.evaluations[2].info.get("correction") is not None
    finally:
        env.close()


def test_any_row_of_the_benchmark_pairs_with_the_learner():
    from agents.benchmark.protocol import TUNERS, feedforward_entry
    from agents.ilc import ILCTuner

    entry = feedforward_entry("ff-ilc-monitor", "ilc-monitor")
    tuner = entry.build(None)
    assert isinstance(tuner, FeedforwardTuner) and isinstance(tuner.base, ILCTuner) and entry.offline is None
    assert feedforward_entry("ff-safe", "ilc-safe").offline == TUNERS["ilc-safe"].offline == "nominal-best"
    assert TUNERS["ff-fixed"].offline == "nominal-best"
    with pytest.raises(ValueError, match="wraps a Tuner"):
        FeedforwardTuner(object())  # type: ignore[arg-type]
    assert issubclass(FeedforwardTuner, Tuner) and FeedforwardTuner.learns_while_holding


def test_the_learner_beside_the_ilc_law_on_the_short_task(worn_env):
    """A weight tuner with probes and updates of its own: its purposes and weights pass through, the learner
    learns from every repetition, probes included."""
    from agents.benchmark.protocol import feedforward_entry

    tuner = feedforward_entry("ff-ilc-monitor", "ilc-monitor").build(None)
    result = tuner.run(worn_env, budget=5, seed=0, hold=True)
    purposes = [ev.purpose for ev in result.evaluations]
    assert purposes[0] == "initial" and "sensitivity" in purposes
    assert len(tuner.learner.history) == 5 and tuner.learner.history[0]["action"] == "update"
    assert result.evaluations[1].weights != result.evaluations[0].weights  # the ILC's probe moved the weights
