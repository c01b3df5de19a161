"""The adaptive BO tuners (bo-safe, bo-et, bo-tv) on the analytic stand-in env: seconds each."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

pytest.importorskip("botorch")

from standin import FakeWindingEnv  # noqa: E402

from agents.benchmark.calibration import tied_weights_dict  # noqa: E402
from agents.benchmark.offline import warm_start  # noqa: E402
from agents.benchmark.protocol import NOMINAL_BEST_GRID, TUNERS, make_tuner  # noqa: E402
from agents.bo.adaptive import (  # noqa: E402
    ETBOTuner,
    ETConfig,
    GPConfig,
    SafeBOTuner,
    SafeConfig,
    TVBOTuner,
    TVConfig,
)
from agents.readings.bo_overhead import overhead  # noqa: E402
from winding_env.envs import weights as wmap  # noqa: E402

VARIANTS = {"bo-safe": SafeBOTuner, "bo-et": ETBOTuner, "bo-tv": TVBOTuner}


def sweep_warm(incumbent_x: float | None = None) -> dict[str, Any]:
    """The nominal-best sweep on the stand-in, as the benchmark's offline phase hands it over."""
    env = FakeWindingEnv(terminate=False)
    rows = []
    for x in NOMINAL_BEST_GRID:
        w = tied_weights_dict(x)
        obs, info = env.reset(options=w)
        rows.append({"x": x, "obs": obs.tolist(), "reward": float(sum(info["reward_terms"].values())),
                     "targets_met": info["targets_met"], "weights": w})
    met = [r for r in rows if r["targets_met"]]
    best = min(met, key=lambda r: r["obs"][0])
    sweep = {"weights": best["weights"], "x": best["x"], "repetitions": len(rows)}
    warm = warm_start(sweep, rows, {"repetitions": 0}, [])
    if incumbent_x is not None:
        warm["weights"] = tied_weights_dict(incumbent_x)
    return warm


def ratio_of(weights: dict[str, list[float]]) -> float:
    return float(np.mean(np.log10(weights["Q"])) - np.mean(np.log10(weights["R"])))


@pytest.mark.parametrize("name", list(VARIANTS))
def test_each_variant_runs_warm_and_proposes_in_bounds(name):
    warm = sweep_warm()
    tuner = make_tuner(name, warm)
    assert isinstance(tuner, VARIANTS[name])
    res = tuner.run(FakeWindingEnv(terminate=False), budget=8, seed=0)
    assert len(res.evaluations) == 8
    assert res.evaluations[0].weights == {k: list(map(float, v)) for k, v in warm["weights"].items()}
    lo, hi = wmap.weight_bounds()
    for ev in res.evaluations:
        w = np.concatenate([ev.weights["Q"], ev.weights["R"]])
        assert np.all(w >= lo * (1 - 1e-9)) and np.all(w <= hi * (1 + 1e-9))
        assert np.all(np.abs(ev.action) <= 1.0)
    assert tuner.gp is not None and tuner.n_warm == len(NOMINAL_BEST_GRID)
    assert res.summary["warm_points"] == len(NOMINAL_BEST_GRID)
    assert res.tuner_time_s > 0


def test_warm_start_is_held_by_the_gp_and_the_first_proposal_stays_near_the_data():
    warm = sweep_warm()
    env = FakeWindingEnv(terminate=False)
    tuner = TVBOTuner(warm=warm)
    tuner._bind_env(env)
    tuner.setup(env, 0)
    assert tuner.gp is not None and tuner.gp.n == len(NOMINAL_BEST_GRID)
    assert all(t == 0 for t in tuner.gp.T)  # offline points sit before the episode
    # the GP reproduces the sweep where it was measured (worst error g(max e))
    mu, _ = tuner.gp.predict(np.asarray(tuner.gp.U), 1)
    np.testing.assert_allclose(mu[:, 0], np.asarray(tuner.gp.Y)[:, 0], atol=0.05)
    u = tuner._propose()  # within the trust radius of the sweep
    dist = np.min(np.max(np.abs(np.asarray(tuner.gp.U) - u), axis=1))
    assert dist <= tuner.config.trust_radius + 3 * tuner.config.local_scale
    # without the warm start the GP holds nothing and the first repetition is the env's default
    cold = TVBOTuner()
    assert cold.initial_weights() is None


def _tell_at_incumbent(tuner: ETBOTuner, env: FakeWindingEnv, shift: float, n: int) -> None:
    assert tuner.incumbent_u is not None and tuner.space is not None
    action = tuner.space.to_action(tuner._theta(tuner.incumbent_u))
    for _ in range(n):
        obs, reward, _, _, info = env.step(action)
        obs = np.asarray(obs, dtype=np.float64) + shift
        tuner.tell(action, obs, -float(np.sum(obs**2)), {**info, "targets_met": bool(np.all(obs <= 0))})


@pytest.mark.parametrize("shift, resets", [(0.0, False), (3.0, True)])
def test_bo_et_resets_after_an_abrupt_shift_and_not_without(shift, resets):
    env = FakeWindingEnv(terminate=False)
    tuner = ETBOTuner(warm=sweep_warm(incumbent_x=2.5))
    tuner._bind_env(env)
    tuner.setup(env, 0)
    _tell_at_incumbent(tuner, env, 0.0, 3)  # the plant as offline: the GP is pinned there
    n_before = tuner.gp.n
    _tell_at_incumbent(tuner, env, shift, 3)
    if resets:
        assert tuner.resets, tuner.residuals
        assert tuner.gp.n <= tuner.config.patience + 2  # forgotten but for the newest points
    else:
        assert tuner.resets == []
        assert tuner.gp.n == n_before + 3


def test_bo_et_runs_through_a_shift_on_the_stand_in():
    res = ETBOTuner(warm=sweep_warm(incumbent_x=2.5)).run(FakeWindingEnv(shift_at=6, terminate=False), budget=12,
                                                          seed=0)
    assert len(res.evaluations) == 12 and "resets" in res.summary


def test_bo_tv_forgets_the_posterior_at_an_old_point_widens_with_time():
    env = FakeWindingEnv(terminate=False)
    tv = TVBOTuner(TVConfig(eps=0.05), warm=sweep_warm())
    plain = ETBOTuner(warm=sweep_warm())
    for tuner in (tv, plain):
        tuner._bind_env(env)
        tuner.setup(env, 0)
    u_old = np.asarray(tv.gp.U[3])[None, :]
    sd_now = tv.gp.predict(u_old, 1)[1][0, 0]
    sd_later = tv.gp.predict(u_old, 60)[1][0, 0]
    assert sd_later > 3 * sd_now
    # a GP without the forgetting kernel does not widen
    p_now, p_later = plain.gp.predict(u_old, 1)[1][0, 0], plain.gp.predict(u_old, 60)[1][0, 0]
    assert p_later == pytest.approx(p_now)


class CheckedSafe(SafeBOTuner):
    """Checks every safe proposal against the model at the time it is made."""

    checked = 0

    def _propose(self) -> np.ndarray:
        u = super()._propose()
        if self.decisions[-1]["kind"] == "safe":
            safe, ucb = self.safe_mask(u[None, :])
            assert bool(safe[0]), ucb
            type(self).checked += 1
        return u


def test_bo_safe_never_proposes_a_point_its_model_predicts_out_of_spec():
    CheckedSafe.checked = 0
    res = CheckedSafe(warm=sweep_warm()).run(FakeWindingEnv(shift_at=5, terminate=False), budget=12, seed=0)
    assert len(res.evaluations) == 12
    assert CheckedSafe.checked >= 1
    assert res.summary["safe_proposals"] == CheckedSafe.checked


def test_bo_safe_keeps_the_incumbent_when_nothing_is_predicted_safe():
    warm = sweep_warm(incumbent_x=3.0)
    for ev in warm["evaluations"]:  # every offline point out of spec: nothing can be predicted safe
        ev["obs"] = [2.0] * len(ev["obs"])
        ev["targets_met"] = False
    env = FakeWindingEnv(terminate=False)
    tuner = SafeBOTuner(warm=warm)
    tuner._bind_env(env)
    tuner.setup(env, 0)
    action = tuner.ask()
    assert tuner.decisions[-1]["kind"] == "incumbent"
    np.testing.assert_allclose(ratio_of(dict(zip(("Q", "R"), wmap.action_to_weights(action), strict=True))), 3.0,
                               atol=1e-9)
    assert not np.any(tuner.safe_mask(tuner.candidates())[0])


@pytest.mark.parametrize("cls, kwargs", [
    (GPConfig, {"structure": "full"}), (GPConfig, {"beta": -1.0}), (GPConfig, {"n_candidates": 4}),
    (GPConfig, {"n_local": 600}), (GPConfig, {"refit_every": 0}), (GPConfig, {"trust_radius": 0.0}),
    (GPConfig, {"objective": "yield"}), (GPConfig, {"lengthscale_max": 0.01}), (GPConfig, {"pessimistic": 1}),
    (TVConfig, {"eps": 1.0}), (TVConfig, {"eps": 0.0}), (ETConfig, {"threshold": 0.0}),
    (ETConfig, {"patience": 0}), (ETConfig, {"confidence": 1.5}), (SafeConfig, {"safety_beta": float("nan")}),
    (SafeConfig, {"prior_error": 0.0}),
])
def test_bad_config_values_are_refused(cls, kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        cls(**kwargs)


def test_bad_warm_start_refused_and_benchmark_rows_need_offline_work():
    with pytest.raises(ValueError, match="warm start"):
        SafeBOTuner(warm={"evaluations": []})
    with pytest.raises(ValueError, match="each warm-start evaluation"):
        TVBOTuner(warm={"weights": tied_weights_dict(3.0), "evaluations": [{"obs": [0.0]}]})
    for name in VARIANTS:
        assert TUNERS[name].offline == "bo-warm"
        with pytest.raises(ValueError, match="needs the offline result"):
            make_tuner(name, None)


def test_warm_start_joins_the_sweep_and_bo_and_fills_a_missing_reward():
    sweep = {"weights": tied_weights_dict(3.0), "x": 3.0, "repetitions": 2}
    rows = [{"obs": [0.5, -1.0], "targets_met": False, "weights": tied_weights_dict(2.0)},
            {"obs": [-0.5, -0.5], "reward": -0.5, "targets_met": True, "weights": tied_weights_dict(3.0)}]
    bo = [{"e": [0.1, 0.2], "reward": -0.05, "targets_met": False, "weights": tied_weights_dict(4.0)}]
    warm = warm_start(sweep, rows, {"repetitions": 1}, bo, reward_weights=[2.0, 1.0])
    assert warm["repetitions"] == 3 and warm["weights"] == sweep["weights"]
    assert [ev["reward"] for ev in warm["evaluations"]] == [-(2 * 0.25 + 1.0), -0.5, -0.05]


def test_overhead_times_ask_and_tell():
    out = overhead("bo-et", "tied", n_points=10, repeats=2)
    assert out["dims"] == 2 and out["n_points"] == 10 and out["median_ms"] > 0
    with pytest.raises(ValueError, match="variant"):
        overhead("bo-x")


def test_the_overhead_command_prints_every_variant_in_both_spaces_with_its_share(capsys):
    from agents.cli import bo_overhead

    assert bo_overhead.main(["--points", "6", "--repeats", "2", "--repetition-s", "0.5"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| bo-")]
    assert [tuple(r.split(" | ")[:3]) for r in rows] == [
        (f"| {v}", s, d) for v in ("bo-tv", "bo-et", "bo-safe") for s, d in (("tied", "2"), ("diag", "11"))]
    for r in rows:  # the share is the median over the repetition's 500 ms
        median_ms, share = float(r.split(" | ")[3]), float(r.split(" | ")[7].rstrip(" %|"))
        assert share == pytest.approx(100 * median_ms / 500, abs=0.06)
    with pytest.raises(SystemExit):
        bo_overhead.main(["--repetition-s", "0"])


@pytest.mark.parametrize("name", list(VARIANTS))
def test_same_seed_same_proposals_so_a_killed_episode_replays(name):
    """A resumed benchmark episode replays its log only if the tuner asks exactly what it asked before."""
    runs = [make_tuner(name, sweep_warm()).run(FakeWindingEnv(shift_at=3, terminate=False), budget=6, seed=7)
            for _ in range(2)]
    assert [ev.action for ev in runs[0].evaluations] == [ev.action for ev in runs[1].evaluations]
    assert runs[0].summary["setup_s"] > 0


@pytest.mark.slow  # 15 short-task repetitions and two skopt asks: ~2 min on the loaded 2-core machine
def test_the_benchmark_offline_phase_hands_the_sweep_and_tied_bo_to_the_adaptive_tuners_once(tmp_path):
    """Real short task (v0, 1 layer, 1 edge): bo-warm reads the sweep's and tied BO's logs, simulates nothing twice."""
    from agents.benchmark.runner import benchmark_config, run_offline
    from winding_env.parallel import make_executor

    config = benchmark_config(tuners=["fixed-nominal-best", "bo-offline-tied", "bo-safe"], scenarios=["nominal"],
                              seeds=[0], episode_length=1, layers=1, edges=1, bo_offline_budget=2)
    with make_executor("serial") as ex:
        off = run_offline(config, config["tuners"], tmp_path, ex)
    warm = off["bo-warm"]
    assert warm["repetitions"] == len(NOMINAL_BEST_GRID) + 2
    assert warm["weights"] == off["nominal-best"]["weights"] and warm["x"] == off["nominal-best"]["x"]
    assert len(warm["evaluations"]) == len(NOMINAL_BEST_GRID) + 2
    assert all(len(ev["obs"]) == 4 and np.isfinite(ev["reward"]) for ev in warm["evaluations"])
    lines = [line for line in (tmp_path / "offline" / "nominal_best.jsonl").read_text().splitlines() if line]
    assert len(lines) == 1 + len(NOMINAL_BEST_GRID)  # header + one row per setting: swept once
    logged = (tmp_path / "offline" / "bo-offline-tied.jsonl").read_text().splitlines()
    assert sum('"type": "evaluation"' in line or '"type":"evaluation"' in line for line in logged) == 2
    tuner = make_tuner("bo-safe", warm)
    assert isinstance(tuner, SafeBOTuner)


def test_bo_safe_without_a_warm_start_keeps_the_first_weights_while_nothing_is_safe():
    res = SafeBOTuner().run(FakeWindingEnv(terminate=False), budget=4, seed=0)  # identity: far out of spec
    assert [ev.weights for ev in res.evaluations[1:]] == [res.evaluations[0].weights] * 3
    assert res.summary["initial_kept"] == 3 and res.summary["safe_proposals"] == 0


def test_the_benchmark_refuses_the_botorch_tuners_before_any_work_when_botorch_is_missing(monkeypatch, capsys,
                                                                                            tmp_path):
    import importlib.util

    from agents.cli import benchmark as bench

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "botorch" else real(name, *a))
    with pytest.raises(SystemExit):
        bench.main(["--tuners", "fixed-identity", "bo-safe", "--out", str(tmp_path / "b")])
    assert "bo-safe need BoTorch" in capsys.readouterr().err and not (tmp_path / "b").exists()
