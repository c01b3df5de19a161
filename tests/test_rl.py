"""The RL tuner: training seeds, held-out evaluation, the stopping rule, and resumable training
(a real ``scripts/tune.py --agent rl`` run killed with SIGKILL after its first checkpoint and resumed).

Everything runs on the tiny task ``layers=1, edges=1`` (about 20-60 ms a repetition)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from tune_cli import tune_result

import winding_env  # noqa: F401  (registers the id)
from agents.base import Evaluation
from agents.cli import tune
from agents.rl import (
    CheckpointMismatch,
    RLConfig,
    RLTuner,
    TrainingSeeds,
    evaluate_policy,
    policy_observation,
    read_model_metadata,
)

ROOT = Path(__file__).resolve().parents[1]
TINY = {"layers": 1, "edges": 1}
#: A short training configuration (the defaults learn from step 30 on with 4 gradient steps a step).
QUICK = RLConfig(learning_starts=8, batch_size=16, gradient_steps=1, net_arch=(16,))




def _strip(evs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [Evaluation.from_dict(d).without_timing() for d in evs]


# ---------------------------------------------------------------------------------------------- seeds
def test_training_seeds_visit_every_seed_once_per_pass_in_an_order_fixed_by_the_seed():
    seeds = TrainingSeeds.of(range(10, 17), shuffle_seed=3)
    passes = [[seeds(p * 7 + k) for k in range(7)] for p in range(3)]
    for order in passes:
        assert sorted(order) == list(range(10, 17))
    assert passes[0] != passes[1]  # reshuffled every pass
    assert [seeds(k) for k in range(21)] == [TrainingSeeds.of(range(10, 17), 3)(k) for k in range(21)]
    assert [seeds(k) for k in range(7)] != [TrainingSeeds.of(range(10, 17), 4)(k) for k in range(7)]
    for bad in ([], [1, 1], [-1], [2**32], ["a"]):
        with pytest.raises(ValueError):
            TrainingSeeds.of(bad)


# ---------------------------------------------------------------------------------------------- training
@pytest.fixture(scope="module")
def random_env():
    env = gym.make("TetraWinding-v0", scenario="random", **TINY)
    yield env
    env.close()


@pytest.fixture(scope="module")
def trained(random_env):
    tuner = RLTuner(QUICK)
    res = tuner.learn(random_env, budget=45, seed=7, train_seeds=[3, 5, 8])
    return tuner, res


def test_training_on_the_random_scenario_resets_every_episode_from_the_training_seeds(random_env, trained):
    tuner, res = trained
    evs = res.evaluations
    L = random_env.unwrapped.episode_length
    assert L == 20
    assert len(evs) in (45, 46) and [ev.index for ev in evs] == list(range(1, len(evs) + 1))
    starts = [i for i, ev in enumerate(evs) if ev.purpose == "initial"]
    assert starts == list(range(0, len(evs), L + 1))  # no termination under a changing scenario: 21 a session
    assert {ev.purpose for ev in evs} == {"initial", "rl"}
    assert tuner.train_seeds == (3, 5, 8) and res.summary["train_seeds"] == [3, 5, 8]
    order = TrainingSeeds((3, 5, 8), shuffle_seed=7)
    for k, i in enumerate(starts):
        _, info = random_env.reset(seed=order(k))
        assert evs[i].info["conditions"] == info["conditions"], f"episode {k} was not reset with seed {order(k)}"
    assert len({json.dumps(evs[i].info["conditions"]) for i in starts}) == len(starts)  # other conditions each


def test_evaluation_refuses_training_seeds_also_after_loading(random_env, trained, tmp_path):
    tuner, _ = trained
    with pytest.raises(ValueError, match="used in training"):
        tuner.run(random_env, seed=5)
    with pytest.raises(ValueError, match=r"\[8\] were used in training"):
        evaluate_policy(tuner, random_env, [1000, 8])  # refused before any session runs
    path = tuner.save(tmp_path / "model")
    assert read_model_metadata(path)["train_seeds"] == [3, 5, 8]
    loaded = RLTuner.load(path)
    assert loaded.config == QUICK and loaded.train_seeds == (3, 5, 8)
    with pytest.raises(ValueError, match="used in training"):
        loaded.run(random_env, seed=3)
    with pytest.raises(ValueError, match="the model .* is sac/tied"):
        RLTuner.load(path, RLConfig(algo="td3"))
    # a held-out benchmark episode: the policy acts at every one of the L steps (stop_on_targets=False)
    held = RLTuner.load(path, replace(QUICK, stop_on_targets=False))
    L = random_env.unwrapped.episode_length
    res = held.run(random_env, budget=L + 1, seed=1000, hold=True)
    assert [ev.purpose for ev in res.evaluations] == ["initial"] + ["rl"] * L
    # the saved policy is the trained one
    mem = tuner.run(random_env, budget=2, seed=1000)
    assert [ev.without_timing() for ev in mem.evaluations] == [ev.without_timing() for ev in res.evaluations[:2]]


def test_checkpoint_every_is_validated():
    with pytest.raises(ValueError, match="n_steps"):
        RLTuner(RLConfig(algo="ppo"))._chunk(10)
    assert RLTuner(RLConfig(algo="ppo", n_steps=32))._chunk(70) == 64
    with pytest.raises(ValueError, match="checkpoint_every"):
        RLTuner()._chunk(0)


# ---------------------------------------------------------------------------------------------- stopping rule
class _FixedPolicy:
    """A stand-in for the SB3 model (not under test here): always the tied weights Q = 100, R = 0.01."""

    def __init__(self) -> None:
        self.seen: list[np.ndarray] = []

    def predict(self, obs: Any, deterministic: bool = True) -> tuple[np.ndarray, None]:
        self.seen.append(np.asarray(obs))
        return np.array([-1 / 3, 1 / 3], dtype=np.float32), None


@pytest.mark.parametrize("stop", [True, False])
def test_stop_on_targets_holds_or_keeps_the_policy_acting(stop):
    env = gym.make("TetraWinding-v0", **TINY)  # nominal: Q = 100, R = 0.01 meets the targets here
    try:
        policy = _FixedPolicy()
        tuner = RLTuner(RLConfig(stop_on_targets=stop), model=policy)
        res = tuner.run(env, budget=11, seed=0, hold=True)
    finally:
        env.close()
    purposes = [ev.purpose for ev in res.evaluations]
    assert res.evaluations[1].targets_met
    assert purposes == (["initial", "rl"] + ["hold"] * 9 if stop else ["initial"] + ["rl"] * 10)
    assert len(policy.seen) == (1 if stop else 10)
    ev0 = res.evaluations[0]
    np.testing.assert_array_equal(policy.seen[0], policy_observation(ev0.e, ev0.weights, "tied"))  # e and weights only


# ---------------------------------------------------------------------------------------------- the tune command
def test_tune_rl_end_to_end_on_the_nominal_task(tmp_path):
    data = tune_result(["--agent", "rl", "--layers", "1", "--edges", "1", "--budget", "6",
                        "--eval-seeds", "1", "--out", str(tmp_path)])
    assert data["agent"] == "rl"
    assert (tmp_path / "evaluations.csv").read_text().count("\n") == len(data["evaluations"]) + 1
    assert read_model_metadata(tmp_path / "model.zip")["train_seeds"] == list(range(1000, 1100))  # the default
    assert (tmp_path / "rl_checkpoints" / "LATEST").is_file()  # the finished run's checkpoint
    n_train = data["summary"]["n_training_evaluations"]
    assert 1 <= n_train <= 7  # the budget, plus at most the vec env's auto-reset
    assert data["evaluations"][0]["purpose"] == "initial"
    assert {ev["purpose"] for ev in data["evaluations"]} <= {"initial", "rl"}
    assert len(data["summary"]["policy_evaluation"]["repetitions_to_targets"]) == 1
    with pytest.raises(SystemExit):  # a training seed as an evaluation seed
        tune.main(["--agent", "rl", "--layers", "1", "--edges", "1", "--eval-seeds", "1", "1042",
                   "--out", str(tmp_path / "x")])


ARGV = ["--agent", "rl", "--scenario", "random", "--train-seeds", "1000-1004", "--eval-seeds", "0", "--budget", "50",
        "--checkpoint-every", "35", *[str(x) for kv in TINY.items() for x in (f"--{kv[0]}", kv[1])]]


def _kill_after_first_checkpoint(out: Path, more: int, timeout_s: float = 240.0) -> int:
    """Run tune.py in a subprocess; SIGKILL it once a checkpoint exists and ``more`` evaluations followed it."""
    proc = subprocess.Popen([sys.executable, str(ROOT / "scripts" / "tune.py"), *ARGV, "--out", str(out)], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env={**os.environ})
    ckpts, t0 = out / "rl_checkpoints", time.monotonic()
    try:
        while True:
            if proc.poll() is not None:
                pytest.fail(f"the run ended (rc {proc.returncode}) before it could be killed: "
                            f"{proc.stderr.read().decode()[-2000:] if proc.stderr else ''}")
            latest = ckpts / "LATEST"
            if latest.is_file() and (ckpts / latest.read_text().strip() / "state.json").is_file():
                n = json.loads((ckpts / latest.read_text().strip() / "state.json").read_text())["n_evaluations"]
                if (ckpts / "evaluations.jsonl").read_text().count("\n") >= n + more:
                    proc.send_signal(signal.SIGKILL)
                    proc.wait()
                    return int(n)
            if time.monotonic() - t0 > timeout_s:
                pytest.fail("no checkpoint in time")
            time.sleep(0.02)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_a_killed_training_run_resumes_to_the_uninterrupted_result(tmp_path, capsys):
    ref = tune_result([*ARGV, "--out", str(tmp_path / "ref")])  # uninterrupted (in this process)
    out = tmp_path / "killed"
    at = _kill_after_first_checkpoint(out, more=3)
    assert at == 37  # 35 steps and 2 resets (episodes of 21 evaluations): the checkpoint is in the second episode
    assert not (out / "result.json").exists()
    capsys.readouterr()
    resumed = tune_result([*ARGV, "--resume", str(out)])
    printed = capsys.readouterr().out
    assert "continuing from the checkpoint at step 35 (37 evaluations)" in printed
    info = resumed["summary"]["resumed"]
    rerun = info["rerun"]
    assert info["timesteps"] == 35 and rerun["logged"] >= 3 and rerun["compared"] == rerun["identical"] == \
        rerun["logged"]
    # every evaluation (training, then the held-out session) bit-identical to the uninterrupted run's
    assert len(resumed["evaluations"]) == len(ref["evaluations"]) >= 50 + 21
    assert _strip(resumed["evaluations"]) == _strip(ref["evaluations"])
    # a finished run resumed again: no training, the same record and the same policy
    again = tune_result([*ARGV, "--resume", str(out)])
    assert "had finished" in capsys.readouterr().out
    assert _strip(again["evaluations"]) == _strip(ref["evaluations"])
    # another configuration's checkpoint is refused, and an earlier run is not overwritten without --force
    with pytest.raises(SystemExit):
        tune.main([*[a if a != "50" else "51" for a in ARGV], "--resume", str(out)])
    assert "another configuration (budget: 50 in the checkpoint, 51 now)" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        tune.main([*ARGV, "--out", str(out)])
    assert "holds the checkpoints of a finished training run" in capsys.readouterr().err


def test_training_leaves_no_sb3_log_folder_in_the_temporary_directory(tmp_path, random_env, monkeypatch):
    # SB3's default logger makes tempdir/SB3-<date and time> on every learn(), even at verbose=0
    system_tmp = tmp_path / "tmp"
    system_tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(system_tmp))
    monkeypatch.delenv("SB3_LOGDIR", raising=False)
    res = RLTuner(QUICK).learn(random_env, budget=12, seed=1, train_seeds=[2], checkpoint_dir=tmp_path / "run",
                               checkpoint_every=5)  # three learn() calls, past learning_starts (SAC's updates log)
    assert len(res.evaluations) >= 12
    assert sorted(system_tmp.glob("SB3-*")) == []


def test_checkpoints_change_nothing_and_refuse_another_configuration(tmp_path, random_env):
    tuner = RLTuner(QUICK)
    tuner.learn(random_env, budget=12, seed=1, train_seeds=[2], checkpoint_dir=tmp_path, checkpoint_every=5)
    with pytest.raises(CheckpointMismatch, match="another configuration .*seed: 1 in the checkpoint, 2 now"):
        RLTuner(QUICK).learn(random_env, budget=12, seed=2, train_seeds=[2], checkpoint_dir=tmp_path, resume=True)
    # chunking the training into checkpoints changes nothing: the same run without checkpoints is identical
    plain = RLTuner(QUICK).learn(random_env, budget=12, seed=1, train_seeds=[2])
    resumed = RLTuner(QUICK).learn(random_env, budget=12, seed=1, train_seeds=[2], checkpoint_dir=tmp_path,
                                   resume=True)
    assert [ev.without_timing() for ev in plain.evaluations] == [ev.without_timing() for ev in resumed.evaluations]
