"""Tuners whose independent proposals run together on an executor: the same results as one at a time."""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

import gymnasium as gym
import pytest

import winding_env  # noqa: F401  (registers the id)
from agents.bo import BOConfig, BOTuner
from agents.cli import tune
from agents.ilc import ILCConfig, ILCTuner
from agents.runs.batch import ExecutorEvaluator
from agents.runs.log import RunLog
from winding_env.parallel import make_executor

ROOT = Path(__file__).resolve().parents[1]
TINY = {"layers": 1, "edges": 2}


def _kpis(result: Any) -> list[tuple[str, dict[str, Any], list[float]]]:
    return [(ev.purpose, ev.kpi, ev.e) for ev in result.evaluations]


def test_ilc_probes_in_parallel_give_the_serial_run():
    task = {"layers": 1, "edges": 1}  # identity weights miss here too: the law probes, in one batch, and updates
    env = gym.make("TetraWinding-v0", **task)
    try:
        serial = ILCTuner(ILCConfig.paper(l_max=2)).run(env, seed=0)
        with make_executor("process", workers=2) as ex:
            batched = ILCTuner(ILCConfig.paper(l_max=2)).run(env, seed=0, evaluator=ExecutorEvaluator(ex, task))
    finally:
        env.close()
    purposes = [ev.purpose for ev in serial.evaluations]
    assert purposes.count("sensitivity") >= 2 and "update" in purposes
    assert _kpis(batched) == _kpis(serial)  # bit-identical KPIs, in order, the probes counted alike
    assert batched.final_weights == serial.final_weights


def test_batched_bo_is_the_same_on_every_executor_and_resumes(tmp_path):
    # a cheaper model (the GP fitted without restarts, the acquisition minimised over sampled candidates) batches and
    # resumes by the same code; the default optimisers run in tests/test_agents.py
    cfg = BOConfig(param="tied", n_initial_points=2, batch_size=2, gp_restarts=0, acq_optimizer="sampling")
    env = gym.make("TetraWinding-v0", **TINY)
    runs = {}
    try:
        for kind in ("serial", "process", "dask"):
            with make_executor(kind, workers=2) as ex:
                log = RunLog(tmp_path / f"{kind}.jsonl", {"kind": kind})
                runs[kind] = BOTuner(cfg).run(env, budget=5, seed=3, evaluator=ExecutorEvaluator(ex, TINY), log=log)
        with make_executor("serial") as ex:  # replayed from the serial log: nothing is run again
            resumed = BOTuner(cfg).run(env, budget=5, seed=3, evaluator=lambda w: pytest.fail("re-ran"),
                                       log=RunLog(tmp_path / "serial.jsonl", {"kind": "serial"}))
    finally:
        env.close()
    # the initial repetition, a batch of the two initial points, a batch of two from the GP
    assert len(runs["serial"].evaluations) == 5
    assert [ev.purpose for ev in runs["serial"].evaluations] == ["initial"] + ["bo"] * 4
    assert _kpis(runs["process"]) == _kpis(runs["serial"]) == _kpis(runs["dask"]) == _kpis(resumed)


def test_batches_refuse_a_plant_that_changes_between_repetitions():
    with make_executor("serial") as ex:
        with pytest.raises(ValueError, match="nominal"):
            ExecutorEvaluator(ex, {**TINY, "scenario": "wear"})
        with pytest.raises(ValueError, match="noise"):
            ExecutorEvaluator(ex, {**TINY, "joint_noise_std": 1e-4})




@pytest.mark.parametrize("script,extra", [("tune", ["--agent", "ilc"]), ("benchmark", []), ("compare", [])])
@pytest.mark.parametrize("bad,needle", [(["--executor", "threads"], "--executor"), (["--workers", "0"], "--workers"),
                                        (["--scheduler", "tcp://h:1"], "--scheduler"),
                                        (["--executor", "dask", "--scheduler", "h"], "--scheduler")])
def test_executor_flags_are_parsed_and_validated(script, extra, bad, needle, tmp_path, capsys):
    with pytest.raises(SystemExit) as err:
        importlib.import_module(f"agents.cli.{script}").main([*extra, *bad, "--out", str(tmp_path / "x")])
    assert err.value.code == 2 and needle in capsys.readouterr().err


def test_tune_batch_size_needs_bo(tmp_path, capsys):
    with pytest.raises(SystemExit):
        tune.main(["--agent", "ilc", "--batch-size", "2", "--out", str(tmp_path)])
    assert "--batch-size" in capsys.readouterr().err
