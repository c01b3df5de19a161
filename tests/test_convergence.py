"""The robust ILC law (``ILCConfig()``, the benchmark's ``ilc-robust``), its nominal sweep, and the convergence map.

The law's behaviour is checked on the analytic stand-in (``standin.FakeWindingEnv``: RMSE falls with
x = log10(Q/R), the loop turns unstable past x = 4.5), with the sweep measured on the stand-in itself; the sweep's
cache and the convergence command on the short real task.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from standin import FakeWindingEnv

from agents.cli import convergence as cli
from agents.ilc import ILCConfig, ILCTuner
from agents.ilc import sweep as sweep_mod
from agents.ilc.law import model_step
from agents.ilc.sweep import SWEEP_GRID, NominalSweep, nominal_sweep, sweep_key
from agents.readings.convergence import grid_starts, plan_convergence, sobol_starts, summarise


def standin_sweep(env: FakeWindingEnv | None = None, grid: tuple[float, ...] = SWEEP_GRID) -> NominalSweep:
    """The stand-in's errors over the sweep's grid (its nominal plant: no shift)."""
    plant = env or FakeWindingEnv()
    errors, met = [], []
    for x in grid:
        e, info = plant._run(np.full(3, 10 ** (x / 2)), np.full(6, 10 ** (-x / 2)))
        errors.append(tuple(float(v) for v in e))
        met.append(bool(info["targets_met"]))
    return NominalSweep(tuple(grid), tuple(errors), tuple(met), (False,) * len(grid))


def robust(log_q: float, log_r: float, **kw: Any) -> ILCTuner:
    return ILCTuner(ILCConfig(initial_q=(10.0**log_q,) * 3, initial_r=(10.0**log_r,) * 6, **kw), sweep=standin_sweep())


def x_of(ev: Any) -> float:
    return float(np.mean(np.log10(ev.weights["Q"])) - np.mean(np.log10(ev.weights["R"])))


# ---------------------------------------------------------------------------------------------- the law
def test_the_robust_law_is_the_default_and_the_papers_one_flag_away():
    assert ILCConfig().law == "robust" and ILCConfig().param == "ratio"
    paper = ILCConfig(law="paper")
    assert paper == ILCConfig.paper() and paper.param == "tied" and paper.beta == 1.0 and paper.max_step == 1.5
    with pytest.raises(ValueError, match="law='robust'.*param='tied'"):
        ILCConfig(param="tied")
    with pytest.raises(ValueError, match="law='robust'.*safe"):
        ILCConfig(monitor=True, safe=True)
    with pytest.raises(ValueError, match="not a given S"):
        ILCTuner(ILCConfig(), S=np.zeros((4, 1)))
    with pytest.raises(ValueError, match="robust law's model"):
        ILCTuner(ILCConfig.paper(), sweep=standin_sweep())


def test_from_identity_the_robust_law_meets_the_spec_without_a_probe():
    env = gym.wrappers.TimeLimit(FakeWindingEnv(), 10)
    res = robust(0.0, 0.0).run(env, budget=14, seed=0)
    assert [ev.purpose for ev in res.evaluations] == ["initial", "update"]  # no probe: the sweep is its S
    assert res.converged_at_evaluation == 2 and res.summary["stop_reason"] == "targets_met"
    assert res.summary["n_offline_repetitions"] == len(SWEEP_GRID)  # reported as offline, never hidden
    assert res.summary["law"] == "robust" and np.asarray(res.summary["S"]).shape == (4, 1)


def test_a_chaotic_start_backs_out_to_the_sweeps_best_weights():
    env = gym.wrappers.TimeLimit(FakeWindingEnv(), 10)
    res = robust(4.5, -4.5).run(env, budget=14, seed=0)  # x = 9: the stand-in's loop is far past its limit
    assert res.evaluations[0].e[1] >= 1.0  # the chatter of an unstable loop
    assert res.summary["n_backouts"] == 1 and res.converged_at_evaluation == 2
    assert x_of(res.evaluations[1]) < 4.5


def test_a_start_with_q_at_its_lower_bound_still_moves_both_ways():
    # Q = 1 (its bound) and R = 1e-6: the ratio space around the start could only raise Q/R from here; the robust
    # law's weights split x evenly, so it lowers Q/R by raising R and lowering nothing below a bound
    env = gym.wrappers.TimeLimit(FakeWindingEnv(), 10)
    res = robust(0.0, -6.0).run(env, budget=14, seed=0)
    assert res.converged_at_evaluation is not None and res.converged_at_evaluation <= 3
    held = res.final_weights
    assert held is not None and min(held["Q"]) >= 1.0 and max(held["R"]) <= 1.0


def test_the_law_steps_on_the_measured_errors_when_the_plant_differs_from_the_sweep():
    # after the first repetition the plant needs a decade more x than the sweep says: the law still meets the spec,
    # through the measured errors (the offset of the model), and never holds weights worse than its start
    env = gym.wrappers.TimeLimit(FakeWindingEnv(shift_at=1, terminate=False), 20)
    res = robust(0.0, 0.0).run(env, budget=10, seed=0)
    assert res.converged_at_evaluation is not None
    worst = [max(ev.e) for ev in res.evaluations]
    held = [ev for ev in res.evaluations if ev.weights == res.final_weights]
    assert held and max(held[-1].e) <= worst[0]


def test_a_step_that_does_no_good_halves_the_trust_radius_and_returns_to_the_best():
    # a plant whose every setting but the start is worse than the sweep promises: the law backs off, shrinks
    # its radius and stops ("stalled" or l_max), holding the start
    class Spoiled(FakeWindingEnv):
        def _run(self, q: np.ndarray, r: np.ndarray) -> Any:
            e, info = super()._run(q, r)
            if self.n > 1:
                e = e + 50.0
                info["targets_met"] = False
            return e, info

    env = gym.wrappers.TimeLimit(Spoiled(terminate=False), 30)
    res = robust(0.0, 0.0).run(env, budget=14, seed=0)
    assert res.summary["n_backtracks"] >= 2 and res.summary["stop_reason"] in ("stalled", "l_max")
    assert res.final_weights == res.evaluations[0].weights


def test_the_robust_law_needs_a_sweep_or_a_registered_env():
    env = gym.wrappers.TimeLimit(FakeWindingEnv(), 10)  # no spec: no task to sweep
    with pytest.raises(ValueError, match="registered spec"):
        ILCTuner().run(env, budget=2, seed=0)


def test_model_step_settles_where_the_model_meets_the_aim_inside_the_radius_and_bounds():
    def model(x: float) -> np.ndarray:  # linear: e = 2 - x (one KPI)
        return np.array([2.0 - x])

    def signed(e: np.ndarray, S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return e, S

    dx, S = model_step(np.array([2.0]), 0.0, model, signed, np.ones(1), 1.0, radius=5.0, bounds=(-10.0, 10.0))
    assert dx == pytest.approx(2.0, abs=1e-3) and S[0, 0] == pytest.approx(-1.0)  # beta damps, never pulls back
    dx, _ = model_step(np.array([2.0]), 0.0, model, signed, np.ones(1), 1.0, radius=0.5, bounds=(-10.0, 10.0))
    assert dx == pytest.approx(0.5)
    dx, _ = model_step(np.array([2.0]), 0.0, model, signed, np.ones(1), 1.0, radius=5.0, bounds=(-1.0, 1.0))
    assert dx == pytest.approx(1.0)
    dx, _ = model_step(np.array([3.0]), 0.0, model, signed, np.ones(1), 1.0, radius=5.0, bounds=(-10.0, 10.0))
    assert dx == pytest.approx(3.0, abs=1e-3)  # the measured errors shift the model: its offset is used


# ---------------------------------------------------------------------------------------------- the sweep
def test_a_sweep_refuses_what_is_no_sweep_and_interpolates_between_its_settings():
    with pytest.raises(ValueError, match="ascending"):
        NominalSweep((0.0, 0.0), ((1.0,), (2.0,)), (False, False), (False, False))
    with pytest.raises(ValueError, match="finite error vector"):
        NominalSweep((0.0, 1.0), ((1.0,), (float("nan"),)), (False, False), (False, False))
    with pytest.raises(ValueError, match="flag"):
        NominalSweep((0.0, 1.0), ((1.0,), (2.0,)), (False,), (False, False))
    sw = NominalSweep((0.0, 1.0, 2.0), ((0.0,), (2.0,), (2.0,)), (False,) * 3, (False,) * 3)
    assert sw.model(0.5)[0] == pytest.approx(1.0) and sw.model(5.0)[0] == pytest.approx(2.0)  # flat past its end
    assert sw.secant(0.0, 1.0)[0, 0] == pytest.approx(2.0) and sw.secant(0.5, 0.5)[0, 0] == pytest.approx(2.0)
    assert NominalSweep.from_dict(sw.to_dict()) == sw


def test_the_sweep_is_cached_per_task_and_a_bad_entry_is_run_again(tmp_path, monkeypatch, caplog):
    monkeypatch.setattr(sweep_mod, "sweep_dir", lambda: tmp_path)
    task = {"layers": 1, "edges": 1}
    grid = (0.0, 3.0)
    first = nominal_sweep("TetraWinding-v0", task, None, grid)
    assert first.computed == 2 and first.met[1] and not first.met[0]
    again = nominal_sweep("TetraWinding-v0", {**task, "initial_q": [5.0] * 3}, None, grid)  # the start is no task
    assert again.computed == 0 and again.errors == first.errors
    assert sweep_key("TetraWinding-v0", task, None, grid) != sweep_key("TetraWinding-v0", {"layers": 2}, None, grid)
    assert sweep_key("TetraWinding-v1", task, [0.1, 1.0], grid) != sweep_key("TetraWinding-v1", task, [1.0, 1.0], grid)
    (path,) = tmp_path.glob("sweep-*.json")
    path.write_text(json.dumps({**json.loads(path.read_text()), "errors": [[1.0], [2.0, 3.0]]}))
    with caplog.at_level(logging.WARNING, logger="agents.ilc.sweep"):
        rerun = nominal_sweep("TetraWinding-v0", task, None, grid)
    assert rerun.computed == 2 and rerun.errors == first.errors and "unusable" in caplog.text


def _demo_sweep_task(env_id: str) -> tuple[str, dict[str, Any], list[float] | None]:
    """The task of the robust law's sweep in ``make demo`` on ``env_id`` (``run_demo``'s env)."""
    env = gym.make(env_id, layers=4, edges=None)
    try:
        return ILCTuner(ILCConfig()).sweep_task(env)
    finally:
        env.close()


#: Two settings of the grid each shipped sweep is checked at in the fast tier: identity (missing every target) and
#: one that meets them on both default tasks.
SHIPPED_CHECKED = (0.0, 3.0)


@pytest.mark.parametrize("env_id", ["TetraWinding-v0", "TetraWinding-v1"])
def test_the_demo_tasks_load_their_shipped_sweep_and_it_is_what_the_plant_does(env_id, tmp_path, monkeypatch, caplog):
    monkeypatch.setattr(sweep_mod, "sweep_dir", lambda: tmp_path)  # an empty user's cache
    task = _demo_sweep_task(env_id)
    assert sweep_key(*task) in sweep_mod.shipped_keys(), \
        f"not shipped (scripts/demo.py --env {env_id} --ship-sweep agents/ilc/shipped)"
    with caplog.at_level(logging.INFO, logger="agents.ilc.sweep"):
        shipped = nominal_sweep(*task)
    assert (shipped.source, shipped.computed, shipped.repetitions, shipped.xs) == ("shipped", 0, 25, SWEEP_GRID)
    assert "loaded from the shipped sweeps" in caplog.text
    assert list(tmp_path.glob("sweep-*.json")) == []  # read, never copied into the user's cache
    assert shipped.met[SWEEP_GRID.index(3.0)] and not shipped.met[0]
    rerun = nominal_sweep(*task, grid=SHIPPED_CHECKED, cache=False)  # the plant now, at two of its settings
    assert rerun.source == "run" and rerun.computed == 2
    for x, errors, met, aborted in zip(rerun.xs, rerun.errors, rerun.met, rerun.aborted, strict=True):
        i = SWEEP_GRID.index(x)
        assert (errors, met, aborted) == (shipped.errors[i], shipped.met[i], shipped.aborted[i]), x


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ["TetraWinding-v0", "TetraWinding-v1"])
def test_running_a_shipped_sweep_again_gives_the_shipped_sweep(env_id):
    task = _demo_sweep_task(env_id)
    shipped, rerun = nominal_sweep(*task), nominal_sweep(*task, cache=False)
    assert shipped.source == "shipped" and rerun.source == "run"
    assert (rerun.xs, rerun.errors, rerun.met, rerun.aborted, rerun.pose, rerun.key) == \
        (shipped.xs, shipped.errors, shipped.met, shipped.aborted, shipped.pose, shipped.key)


def test_a_shipped_sweep_is_read_behind_the_cache_and_a_bad_one_is_run_again(tmp_path, monkeypatch, caplog):
    from agents.runs.tuning import demo_report

    cache, shipped_dir = tmp_path / "cache", tmp_path / "shipped"
    cache.mkdir()
    monkeypatch.setattr(sweep_mod, "sweep_dir", lambda: cache)
    monkeypatch.setattr(sweep_mod, "SHIPPED_DIR", shipped_dir)
    task = {"layers": 1, "edges": 1}
    written = sweep_mod.ship(shipped_dir, "TetraWinding-v0", task, None)  # run afresh, the whole grid
    assert (written.source, written.computed) == ("run", 25) and sweep_mod.shipped_keys(shipped_dir) == {written.key}
    assert list(cache.glob("sweep-*.json")) == []  # shipping reads and writes no cache

    # the tuner loads it (nothing run, nothing copied into the user's cache) and says so; so does the demo's report
    env = gym.make("TetraWinding-v0", **task)
    try:
        res = ILCTuner(ILCConfig()).run(env, seed=0, budget=3)
    finally:
        env.close()
    s = res.summary
    assert (s["sweep_source"], s["n_offline_run_here"], s["n_offline_repetitions"]) == ("shipped", 0, 25)
    assert s["sweep_key"] == written.key and list(cache.glob("sweep-*.json")) == []
    assert "25 repetitions of the nominal sweep, loaded from the sweeps shipped with the package, not run again" \
        in demo_report(res, tmp_path, layers=1, edges=1)

    # the user's cache is read first; without the shipped ones the sweep runs
    grid = (0.0, 3.0)
    key = sweep_key("TetraWinding-v0", task, None, grid)
    body = {**written.to_dict(), "key": key, "xs": list(grid), "errors": [written.errors[0], written.errors[12]],
            "met": [written.met[0], written.met[12]], "aborted": [written.aborted[0], written.aborted[12]]}
    (shipped_dir / sweep_mod.entry_name(key)).write_text(json.dumps(body))
    assert nominal_sweep("TetraWinding-v0", task, None, grid).source == "shipped"
    ran = nominal_sweep("TetraWinding-v0", task, None, grid, shipped=False)
    assert (ran.source, ran.computed) == ("run", 2) and ran.errors == tuple(map(tuple, body["errors"]))
    assert nominal_sweep("TetraWinding-v0", task, None, grid).source == "cache"

    # a bad shipped entry is logged and the sweep run (and cached in the user's directory); the entry is left alone
    (cache / sweep_mod.entry_name(key)).unlink()
    bad = {**body, "errors": [[1.0], [2.0, 3.0]]}
    (shipped_dir / sweep_mod.entry_name(key)).write_text(json.dumps(bad))
    with caplog.at_level(logging.WARNING, logger="agents.ilc.sweep"):
        rerun = nominal_sweep("TetraWinding-v0", task, None, grid)
    assert (rerun.source, rerun.computed) == ("run", 2) and "shipped nominal sweep" in caplog.text
    assert rerun.errors == ran.errors and (cache / sweep_mod.entry_name(key)).is_file()
    assert json.loads((shipped_dir / sweep_mod.entry_name(key)).read_text()) == bad


# ---------------------------------------------------------------------------------------------- the map
def test_the_starts_are_a_grid_or_a_seeded_sobol_set_inside_the_bounds():
    starts = grid_starts()
    assert len(starts) == 16 and (starts[0].log_q, starts[0].log_r) == (0.0, -4.5)
    assert sobol_starts(8, seed=3) == sobol_starts(8, seed=3) != sobol_starts(8, seed=4)
    assert all(0.0 <= s.log_q <= 6.0 and -6.0 <= s.log_r <= 0.0 for s in sobol_starts(8))
    with pytest.raises(ValueError, match="outside the bounds"):
        grid_starts([7.0], [0.0])
    with pytest.raises(ValueError, match="offline work"):
        plan_convergence(tuners=["ilc-safe"], starts=starts)
    with pytest.raises(ValueError, match="unknown tuner"):
        plan_convergence(tuners=["ilc-typo"], starts=starts)


def test_the_summary_counts_starts_within_4_and_10_and_worse_held_weights():
    def row(reps: int | None, start: float = 1.0, final: float = 0.0, q: float = 1.0) -> dict[str, Any]:
        return {"tuner": "t", "log_q": q, "log_r": 0.0, "pose": None, "reps_to_spec": reps, "met": reps is not None,
                "start_worst": start, "final_worst": final, "contraction": 0.5, "probes": 1, "offline_reps": 0}

    (s,) = summarise([row(1, q=0.0), row(4), row(7), row(None, final=2.0)], ["t"])
    assert (s["met"], s["within_4"], s["within_10"], s["median_reps"]) == (3, 2, 3, 4)
    assert s["from_identity"] == [1] and s["worse_than_start"] == 1 and s["probes"] == 4


def test_the_convergence_command_maps_two_tuners_and_resumes(tmp_path, capsys):
    out = tmp_path / "conv"
    argv = ["--layers", "1", "--edges", "2", "--log-q", "0", "4.5", "--log-r", "-4.5", "0", "--budget", "6",
            "--tuners", "ilc", "ilc-robust", "--out", str(out)]
    assert cli.main(argv) == 0
    printed = capsys.readouterr().out
    assert "| ilc-robust | 4 / 4 | 4 / 4 | 4 / 4 |" in printed
    data = json.loads((out / "convergence.json").read_text())
    rows = {(r["tuner"], r["log_q"], r["log_r"]): r for r in data["rows"]}
    assert len(rows) == 8 and {r["tuner"] for r in data["rows"]} == {"ilc", "ilc-robust"}
    for (tuner, _, _), r in rows.items():
        assert r["final_worst"] <= r["start_worst"]
        assert (r["probes"] == 0) == (tuner == "ilc-robust" or r["reps_to_spec"] == 1)
    assert rows[("ilc", 0.0, 0.0)]["probes"] == 2 and rows[("ilc-robust", 0.0, 0.0)]["offline_reps"] == 25
    for name in ("convergence.csv", "summary.md", "map_ilc.png", "map_ilc-robust.png"):
        assert (out / name).stat().st_size > 0
    assert (out / "convergence.csv").read_text().count("\n") == 9
    # resumed: every job's row is read back, nothing runs again
    stamps = {p: p.stat().st_mtime_ns for p in Path(out, "jobs").glob("*.jsonl")}
    assert cli.main([*argv, "--resume"]) == 0
    assert {p: p.stat().st_mtime_ns for p in Path(out, "jobs").glob("*.jsonl")} == stamps
    assert json.loads((out / "convergence.json").read_text())["rows"] == data["rows"]
    with pytest.raises(SystemExit):  # a run is there: --resume or --force
        cli.main(argv)
    assert "holds a convergence run" in capsys.readouterr().err
