"""The tuners: the ILC law and its secant refresh by hand, the shared loop on an analytic stand-in env,
and every tuner end-to-end on the short task (``layers=1, edges=2``) through the ``tune`` command."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from standin import FakeWindingEnv
from tune_cli import tune_result

import winding_env  # noqa: F401  (registers the id)
from agents.base import Evaluation, Tuner
from agents.cli import compare
from agents.ilc import ILCConfig, ILCTuner, load_sensitivity, norm_optimal_update, save_sensitivity, secant_update
from agents.space import WeightSpace
from winding_env.envs import weights as wmap

ROOT = Path(__file__).resolve().parents[1]
SHORT = {"layers": 1, "edges": 2}




# ---------------------------------------------------------------------------------------------- the law
def test_norm_optimal_update_hand_computed():
    # S^T a S + b = diag(1, 4) + I = diag(2, 5); S^T a e = [1, 4]  ->  dW = -[1/2, 4/5]
    dw = norm_optimal_update([1.0, 2.0], [[1.0, 0.0], [0.0, 2.0]], np.eye(2), np.eye(2))
    np.testing.assert_allclose(dw, [-0.5, -0.8])
    # a 2x1 case with weights: S = [1, 3]^T, alpha = diag(2, 1), beta = 0.5, e = [1, 1]
    # H = 2*1 + 9 + 0.5 = 11.5, g = 2*1 + 3*1 = 5  ->  dW = -5/11.5
    np.testing.assert_allclose(norm_optimal_update([1, 1], [[1.0], [3.0]], [2.0, 1.0], 0.5), [-5 / 11.5])


def test_norm_optimal_update_diag_and_matrix_agree_and_minimise_the_cost():
    rng = np.random.default_rng(0)
    S, e = rng.normal(size=(4, 3)), rng.normal(size=4)
    a, b = np.array([1.0, 0.5, 2.0, 3.0]), np.array([0.1, 0.2, 0.3])
    dw = norm_optimal_update(e, S, a, b)
    np.testing.assert_allclose(dw, norm_optimal_update(e, S, np.diag(a), np.diag(b)), rtol=1e-12)
    # it is the minimiser of ||e + S dW||_a^2 + ||dW||_b^2: the gradient vanishes there
    grad = S.T @ np.diag(a) @ (e + S @ dw) + np.diag(b) @ dw
    np.testing.assert_allclose(grad, 0.0, atol=1e-12)


def test_norm_optimal_update_validates():
    with pytest.raises(ValueError, match="S must be"):
        norm_optimal_update([1.0, 2.0], np.ones((3, 2)), 1.0, 1.0)
    with pytest.raises(ValueError, match="alpha"):
        norm_optimal_update([1.0, 2.0], np.ones((2, 2)), np.ones(3), 1.0)
    with pytest.raises(ValueError, match="beta"):
        norm_optimal_update([1.0, 2.0], np.ones((2, 2)), 1.0, np.ones((3, 3)))
    with pytest.raises(ValueError, match="singular"):
        norm_optimal_update([1.0, 2.0], np.ones((2, 2)), 1.0, 0.0)


def test_secant_update_recovers_a_linear_map():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(4, 3))
    S = np.zeros((4, 3))
    steps: list[np.ndarray] = []
    for _ in range(3):  # three linearly independent, non-orthogonal steps
        dw = rng.normal(size=3) + np.array([1.0, 1.0, 0.0])
        S = secant_update(S, dw, A @ dw, np.array(steps) if steps else None)
        np.testing.assert_allclose(S @ dw, A @ dw, atol=1e-12)  # the secant condition
        steps.append(dw)
    np.testing.assert_allclose(S, A, atol=1e-10)
    # plain Broyden (no memory) satisfies the last secant condition only
    S1 = secant_update(np.zeros((4, 3)), steps[0], A @ steps[0])
    np.testing.assert_allclose(S1 @ steps[0], A @ steps[0], atol=1e-12)


def test_weight_space_round_trip_and_projection():
    for structure in ("diag", "tied"):
        for scale in ("log10", "raw"):
            sp = WeightSpace(structure=structure, scale=scale)
            q, r = np.full(3, 30.0), np.full(6, 0.02)
            np.testing.assert_allclose(np.concatenate(sp.to_weights(sp.from_weights(q, r))), np.r_[q, r], rtol=1e-12)
            lo, hi = sp.bounds()
            big = sp.project(hi + 10.0)
            np.testing.assert_allclose(big, hi)
            assert np.all(np.concatenate(sp.to_weights(big)) <= np.concatenate(wmap.weight_bounds()[1:]) * (1 + 1e-12))


def test_sensitivity_storage_round_trip(tmp_path):
    S = np.arange(8.0).reshape(4, 2)
    for name in ("s.npy", "s.json"):
        save_sensitivity(tmp_path / name, S, {"parameters": ["Q", "R"]})
        np.testing.assert_array_equal(load_sensitivity(tmp_path / name), S)


# ---------------------------------------------------------------------------------------------- a stand-in env
def test_ilc_on_the_stand_in_counts_every_run_and_holds_the_weights():
    env = gym.wrappers.TimeLimit(FakeWindingEnv(), 10)
    res = ILCTuner(ILCConfig.paper()).run(env, seed=0)
    purposes = [ev.purpose for ev in res.evaluations]
    assert purposes[:3] == ["initial", "sensitivity", "sensitivity"]
    assert set(purposes[3:]) == {"update"}
    assert env.unwrapped.n == len(res.evaluations)  # every repetition is an evaluation
    assert [ev.index for ev in res.evaluations] == list(range(1, len(res.evaluations) + 1))
    assert res.evaluations[-1].targets_met and res.converged_at_evaluation == len(res.evaluations)
    assert res.summary["n_sensitivity_runs"] == 2 and res.summary["stop_reason"] == "targets_met"
    assert res.final_weights == res.evaluations[-1].weights
    q, r = res.final_weights["Q"], res.final_weights["R"]
    assert len(set(q)) == 1 and len(set(r)) == 1  # tied


def test_ilc_refine_keeps_updating_after_the_targets_and_never_holds_worse_weights():
    l_max = 10
    env = gym.wrappers.TimeLimit(FakeWindingEnv(), 20)
    res = ILCTuner(ILCConfig.paper(stop_on_targets=False, l_max=l_max)).run(env, seed=0)
    law = [ev for ev in res.evaluations if ev.purpose != "sensitivity"]
    assert len(law) == l_max and res.summary["stop_reason"] == "l_max"
    first_met = res.converged_at_evaluation
    assert first_met is not None and first_met < law[-1].index  # met early, went on refining
    rmse = [ev.kpi["rmse_mm"] for ev in law if ev.index >= first_met]
    assert rmse[-1] < rmse[0]  # toward the margin's aim, inside the targets
    assert res.final_weights == law[-1].weights
    # the same run with the last repetition degraded: the best target-meeting weights are held
    env = gym.wrappers.TimeLimit(FakeWindingEnv(fail_at=res.evaluations[-1].index), 20)
    res2 = ILCTuner(ILCConfig.paper(stop_on_targets=False, l_max=l_max)).run(env, seed=0)
    assert not res2.evaluations[-1].targets_met
    assert res2.final_weights == law[-2].weights


def test_ilc_signed_mode_pulls_better_than_target_kpis_back():
    # e_rmse < 0 with a sensitivity of -1: the signed law steps so as to raise RMSE toward its target,
    # the hinge law (margin 0) does not move for it
    S = np.array([[-1.0], [0.0], [0.0], [0.0]])
    e = np.array([-0.5, -0.5, -1.0, -0.2])
    t = ILCTuner(ILCConfig.paper(mode="signed"))
    r, J = t._residual(e, S)
    assert norm_optimal_update(r, J, np.ones(4), 1e-6)[0] < 0  # lower Q/R: a larger error
    t = ILCTuner(ILCConfig.paper(mode="hinge", margin=0.0))
    r, J = t._residual(e, S)
    np.testing.assert_allclose(norm_optimal_update(r, J, np.ones(4), 1e-6), 0.0)


def test_ilc_reuses_a_stored_sensitivity_without_probes(tmp_path):
    env = gym.wrappers.TimeLimit(FakeWindingEnv(), 10)
    first = ILCTuner(ILCConfig.paper()).run(env, seed=0)
    save_sensitivity(tmp_path / "S.json", first.summary["S"])
    res = ILCTuner(ILCConfig.paper(sensitivity=str(tmp_path / "S.json"))).run(env, seed=0)
    assert "sensitivity" not in {ev.purpose for ev in res.evaluations}
    assert res.converged_at_evaluation is not None
    with pytest.raises(ValueError, match="shape"):
        ILCTuner(ILCConfig.paper(param="diag"), S=np.zeros((4, 2))).run(env, seed=0)


def test_callback_false_stops_and_budget_counts_all_purposes():
    env = gym.wrappers.TimeLimit(FakeWindingEnv(), 10)
    res = ILCTuner(ILCConfig.paper()).run(env, callback=lambda ev, info: ev.index < 2, seed=0)
    assert len(res.evaluations) == 2 and res.stopped_by == "callback"
    res = ILCTuner(ILCConfig.paper(param="diag")).run(env, budget=5, seed=0)
    assert len(res.evaluations) == 5 and res.stopped_by == "budget"
    assert [ev.purpose for ev in res.evaluations] == ["initial"] + ["sensitivity"] * 4


def test_a_third_party_tuner_runs_past_the_time_limit():
    class Sweep(Tuner):
        name = "sweep"

        def __init__(self) -> None:
            super().__init__()
            self.k = 0

        def ask(self) -> np.ndarray:
            self.purpose = "bo"
            self.k += 1
            return np.r_[np.full(3, -1 + 0.05 * self.k), np.full(6, 1.0)]

        def tell(self, action, obs, reward, info) -> None:
            pass

    env = gym.wrappers.TimeLimit(FakeWindingEnv(), 3)
    res = Sweep().run(env, budget=8, seed=0)
    assert len(res.evaluations) == 8
    assert [ev.episode for ev in res.evaluations] == [0, 0, 0, 0, 1, 1, 1, 1]  # a reset after 3 steps
    assert res.evaluations[4].weights["Q"][0] == pytest.approx(10 ** (0.5 * (1 + (-1 + 0.05 * 4)) * 6), rel=1e-12)


def test_tuners_survive_a_repetition_with_solver_failures():
    """Stand-in env (not the real one): the 4th repetition reports 37 solver failures and a degraded run."""
    from agents.bo import BOConfig, BOTuner

    env = gym.wrappers.TimeLimit(FakeWindingEnv(fail_at=4), 10)
    res = ILCTuner(ILCConfig.paper()).run(env, seed=0)
    assert res.evaluations[3].kpi["solver_failures"] == 37 and res.evaluations[3].purpose == "update"
    assert res.converged_at_evaluation is not None  # the secant step absorbed it and the law went on
    env = gym.wrappers.TimeLimit(FakeWindingEnv(fail_at=2), 10)
    res = BOTuner(BOConfig(param="tied", n_initial_points=2)).run(env, budget=6, seed=0)
    assert len(res.evaluations) == 6 and res.evaluations[1].kpi["solver_failures"] == 37


# ---------------------------------------------------------------------------------------------- real env
def _strip(evs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [Evaluation.from_dict(d).without_timing() for d in evs]


def _check_json(path: Path, agent: str) -> dict[str, Any]:
    data = json.loads(path.read_text())
    for key in ("agent", "seed", "evaluations", "converged_at_evaluation", "best", "wall_time_s"):
        assert key in data
    assert data["agent"] == agent
    for ev in data["evaluations"]:
        assert {"index", "purpose", "weights", "kpi", "e", "targets_met"} <= set(ev)
        assert set(ev["weights"]) == {"Q", "R"} and "trajectory" not in ev["kpi"]
    assert (path.parent / "evaluations.csv").read_text().count("\n") == len(data["evaluations"]) + 1
    return data


def test_tune_ilc_end_to_end_and_repeatable(tmp_path):
    argv = ["--agent", "ilc", "--law", "paper", "--layers", "1", "--edges", "2", "--budget", "4", "--seed", "3"]
    a = tune_result([*argv, "--out", str(tmp_path / "a")])
    data = _check_json(tmp_path / "a" / "result.json", "ilc")
    assert [ev["purpose"] for ev in data["evaluations"]] == ["initial", "sensitivity", "sensitivity", "update"]
    b = tune_result([*argv, "--out", str(tmp_path / "b")])
    assert _strip(a["evaluations"]) == _strip(b["evaluations"])


def test_tune_ilc_runs_the_robust_law_by_default(tmp_path):
    argv = ["--agent", "ilc", "--layers", "1", "--edges", "2", "--budget", "4", "--seed", "3"]
    tune_result([*argv, "--out", str(tmp_path / "a")])
    data = _check_json(tmp_path / "a" / "result.json", "ilc")
    assert data["config"]["law"] == "robust" and data["config"]["param"] == "ratio"
    assert "sensitivity" not in [ev["purpose"] for ev in data["evaluations"]]  # no probe on a part
    assert data["summary"]["n_offline_repetitions"] == 25 and data["converged_at_evaluation"] is not None


def test_tune_bo_end_to_end_and_repeatable(tmp_path):
    argv = ["--agent", "bo", "--layers", "1", "--edges", "2", "--budget", "4", "--n-initial-points", "2", "--seed", "5"]
    a = tune_result([*argv, "--out", str(tmp_path / "a")])
    data = _check_json(tmp_path / "a" / "result.json", "bo")
    assert [ev["purpose"] for ev in data["evaluations"]] == ["initial", "bo", "bo", "bo"]
    b = tune_result([*argv, "--out", str(tmp_path / "b")])
    assert _strip(a["evaluations"]) == _strip(b["evaluations"])


def test_ilc_meets_the_targets_on_the_default_task_within_4_updates():
    """The paper's claim on the default task (layers=4), sensitivity runs counted beside it.

    About 8 s with warm caches; in a test session (a fresh cache, tests/conftest.py) it also plans
    the default task's reference, about 35 s of CPU (the compiled NMPC is shared with other tests).
    """
    env = gym.make("TetraWinding-v0")
    try:
        res = ILCTuner(ILCConfig.paper()).run(env, seed=0)
    finally:
        env.close()
    s = res.summary
    assert s["converged_at_update"] is not None and s["converged_at_update"] <= 4, s["history"]
    assert s["n_sensitivity_runs"] == 2
    assert res.converged_at_evaluation == 1 + s["n_sensitivity_runs"] + s["converged_at_update"]


def test_compare_end_to_end_writes_the_tables_and_both_ilc_runs(tmp_path):
    out = tmp_path / "cmp"
    argv = ["--layers", "1", "--edges", "2", "--bo-budget", "5", "--ilc-reps", "4", "--out", str(out)]
    assert compare.main(argv) == 0
    for name in ("table1_performance", "table2_q", "table3_r"):
        assert (out / f"{name}.md").is_file() and (out / f"{name}.csv").is_file()
    for name in ("fig1_ee_tracking", "fig2_joint_positions", "fig3_joint_velocities", "convergence"):
        assert (out / f"{name}.png").stat().st_size > 10_000
    header = (out / "table1_performance.md").read_text().splitlines()[0]
    assert "BO (Ctrl. 1)" in header and "ILC (Ctrl. 2)" in header and "ILC refined" in header
    results = json.loads((out / "compare.json").read_text())["results"]
    assert set(results) == {"ILC", "ILC refined", "BO"}
    assert len(results["BO"]["evaluations"]) == 5
    stop, refined = results["ILC"], results["ILC refined"]
    # the stop-rule run is a prefix of the refined one (same seed, deterministic env)
    n = len(stop["evaluations"])
    rmse = [[ev["kpi"]["rmse_mm"] for ev in res["evaluations"]] for res in (stop, refined)]
    assert rmse[1][:n] == rmse[0]
    law = [ev for ev in refined["evaluations"] if ev["purpose"] != "sensitivity"]
    assert len(law) <= 4 and refined["summary"]["stop_reason"] in ("l_max", "eps")
