"""Resumable runs: every evaluation logged as it completes, a killed run resumed to the uninterrupted result."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from tune_cli import tune_result

import winding_env  # noqa: F401  (registers the id)
from agents.bo import BOConfig, BOTuner
from agents.cli import compare, tune
from agents.ilc import ILCConfig, ILCTuner
from agents.runs.log import RunLog, RunLogMismatch, open_run_log
from winding_env.envs import TetraWindingEnv

ROOT = Path(__file__).resolve().parents[1]
TINY = {"layers": 1, "edges": 2}




def _strip(evaluations: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in ev.items() if k not in ("timing",)} for ev in evaluations]


def test_run_log_survives_a_cut_line_and_refuses_another_configuration(tmp_path):
    path = tmp_path / "log.jsonl"
    log = RunLog(path, {"seed": 1})
    log.append({"type": "evaluation", "index": 1})
    assert json.loads(path.read_text().splitlines()[-1])["index"] == 1  # on disk before append returns
    with path.open("a") as fh:  # a kill in the middle of a write
        fh.write('{"type": "evaluation", "ind')
    again = RunLog(path, {"seed": 1})
    assert [r["index"] for r in again.evaluations()] == [1]
    again.append({"type": "evaluation", "index": 2})
    assert [r["index"] for r in RunLog(path, {"seed": 1}).evaluations()] == [1, 2]
    with pytest.raises(RunLogMismatch, match="seed: 1 on disk, 2 now"):
        RunLog(path, {"seed": 2})
    with pytest.raises(ValueError, match="--resume"):
        open_run_log(tmp_path, "log.jsonl", {"seed": 1})  # an earlier run is never overwritten silently
    fresh = open_run_log(tmp_path, "log.jsonl", {"seed": 1}, force=True)
    assert fresh.evaluations() == [] and len(list(tmp_path.glob("log.*.jsonl"))) == 1  # the old one is kept
    with pytest.raises(ValueError, match="no run log"):
        open_run_log(tmp_path / "empty", "log.jsonl", {"seed": 1}, resume=True)


@pytest.mark.parametrize("kind", ["ilc", "bo"])
def test_an_interrupted_tuner_resumes_to_the_uninterrupted_result_without_rerunning(tmp_path, monkeypatch, kind):
    def tuner() -> Any:
        if kind == "ilc":
            return ILCTuner(ILCConfig.paper(l_max=4))
        # a cheaper model (no GP restarts, the acquisition over sampled candidates) replays by the same code
        return BOTuner(BOConfig(param="tied", n_initial_points=2, gp_restarts=0, acq_optimizer="sampling"))

    budget = 6
    env = gym.make("TetraWinding-v0", **TINY)
    try:
        full = tuner().run(env, budget=budget, seed=4)
        log = RunLog(tmp_path / "log.jsonl", {"kind": kind})

        def stop_after_three(ev: Any, info: Any) -> bool:
            if ev.index == 3:
                raise KeyboardInterrupt  # Ctrl-C after the third repetition
            return True

        with pytest.raises(KeyboardInterrupt):
            tuner().run(env, budget=budget, seed=4, log=log, callback=stop_after_three)
        assert len(RunLog(tmp_path / "log.jsonl", {"kind": kind}).evaluations()) == 3
        calls = []
        original = TetraWindingEnv._run
        monkeypatch.setattr(TetraWindingEnv, "_run", lambda self, *args: calls.append(1) or original(self, *args))
        resumed = tuner().run(env, budget=budget, seed=4, log=RunLog(tmp_path / "log.jsonl", {"kind": kind}))
    finally:
        env.close()
    assert len(calls) == budget - 3  # the logged repetitions were replayed, not simulated
    a = [ev.without_timing() for ev in full.evaluations]
    b = [ev.without_timing() for ev in resumed.evaluations]
    assert a == b  # bit-identical KPIs, weights, purposes
    assert full.final_weights == resumed.final_weights
    assert len(RunLog(tmp_path / "log.jsonl", {"kind": kind}).evaluations()) == budget  # each recorded once


def test_a_log_the_tuner_does_not_match_is_refused(tmp_path):
    env = gym.make("TetraWinding-v0", **TINY)
    try:
        log = RunLog(tmp_path / "log.jsonl", {"kind": "x"})
        ILCTuner(ILCConfig.paper()).run(env, budget=3, seed=0, log=log)
        with pytest.raises(RunLogMismatch, match="evaluation 2"):
            again = RunLog(tmp_path / "log.jsonl", {"kind": "x"})
            ILCTuner(ILCConfig.paper(delta=0.25)).run(env, budget=3, seed=0, log=again)
    finally:
        env.close()


def _wait_for_records(path: Path, n: int, proc: subprocess.Popen, timeout: float = 240.0) -> None:
    start = time.monotonic()
    while time.monotonic() - start < timeout:
        if path.exists() and sum(1 for line in path.read_text().splitlines() if '"evaluation"' in line) >= n:
            return
        if proc.poll() is not None:
            raise AssertionError(f"the run ended before {n} evaluations: {proc.stderr.read() if proc.stderr else ''}")
        time.sleep(0.05)
    raise AssertionError(f"no {n} evaluations in {path} after {timeout} s")


def test_tune_killed_with_sigkill_resumes_to_the_uninterrupted_result(tmp_path):
    argv = ["--agent", "bo", "--param", "tied", "--n-initial-points", "2", *("--layers", "1", "--edges", "2"),
            "--budget", "7", "--seed", "5"]
    reference = tune_result([*argv, "--out", str(tmp_path / "whole")])
    run = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, str(ROOT / "scripts" / "tune.py"), *argv, "--out", str(run)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=os.environ.copy())
    try:
        _wait_for_records(run / "evaluations.jsonl", 4, proc)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    killed_at = sum(1 for ln in (run / "evaluations.jsonl").read_text().splitlines() if '"evaluation"' in ln)
    assert 4 <= killed_at < 7
    with pytest.raises(SystemExit):  # the same directory without --resume is refused, nothing overwritten
        tune.main([*argv, "--out", str(run)])
    with pytest.raises(SystemExit):  # and a resume with other flags
        tune.main([*argv[:-1], "6", "--resume", str(run)])
    resumed = tune_result([*argv, "--resume", str(run)])
    assert _strip(resumed["evaluations"]) == _strip(reference["evaluations"])
    assert len([ln for ln in (run / "evaluations.jsonl").read_text().splitlines() if '"evaluation"' in ln]) == 7


def test_compare_resumes_and_draws_the_same_tables(tmp_path):
    # run in this process (compare's default pool of worker processes: tests/test_agents.py, compare end to end)
    argv = ["--layers", "1", "--edges", "2", "--bo-budget", "5", "--ilc-reps", "3", "--bo-param", "tied",
            "--executor", "serial"]
    assert compare.main([*argv, "--out", str(tmp_path / "whole")]) == 0
    run = tmp_path / "cut"
    shutil.copytree(tmp_path / "whole", run)  # the files a second run writes (the run is deterministic)
    # cut the BO log after 2 evaluations, as a kill would, and resume
    bo_log = run / "logs" / "BO.jsonl"
    lines = bo_log.read_text().splitlines()
    bo_log.write_text("\n".join(lines[:3]) + "\n" + lines[3][: len(lines[3]) // 2])
    assert compare.main([*argv, "--resume", str(run)]) == 0
    for name in ("table1_performance.md", "table2_q.md", "table3_r.md"):
        whole, cut = ((d / name).read_text() for d in (tmp_path / "whole", run))
        if name == "table1_performance.md":  # the computation-time row is wall clock
            whole, cut = ("\n".join(ln for ln in t.splitlines() if "Computation time" not in ln) for t in (whole, cut))
        assert whole == cut, name
    assert (run / "fig1_ee_tracking.png").stat().st_size > 10_000
    results = json.loads((run / "compare.json").read_text())["results"]
    assert len(results["BO"]["evaluations"]) == 5
    np.testing.assert_equal(
        [ev["kpi"]["rmse_mm"] for ev in results["BO"]["evaluations"]],
        [ev["kpi"]["rmse_mm"] for ev in json.loads((tmp_path / "whole" / "compare.json").read_text())
         ["results"]["BO"]["evaluations"]],
    )
