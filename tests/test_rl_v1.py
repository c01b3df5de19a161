"""The RL tuner on TetraWinding-v1: its sessions start from given weights and hold the pose, its reward, the record
of the env a saved policy was trained for, reusing a saved policy in the benchmark, and refusing one trained for
another env, task or action space.

Everything runs on the tiny task ``layers=1, edges=1``."""

from __future__ import annotations

import json
import zipfile
from dataclasses import replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import winding_env  # noqa: F401  (registers the ids)

pytest.importorskip("stable_baselines3")

from agents.benchmark.calibration import preset_definition  # noqa: E402
from agents.benchmark.offline import rl_expected, rl_model  # noqa: E402
from agents.cli import benchmark as bench  # noqa: E402
from agents.rl import (  # noqa: E402
    METADATA_KEY,
    RLConfig,
    RLTuner,
    TuningSessionWrapper,
    policy_observation,
    read_model_metadata,
    session_reward,
)
from agents.rl.record import fit_problems  # noqa: E402

TINY = {"layers": 1, "edges": 1}
#: Tied weights at x = log10(Q/R) = 3.75, v1's initial pose: a start like the nominal-best sweep's.
START = {"Q": [10**1.875] * 3, "R": [10**-1.875] * 6, "pose": [0.1, 1.0]}
QUICK = RLConfig(learning_starts=2, batch_size=4, gradient_steps=1, net_arch=(8,), reward="worst",
                 stop_on_targets=False, initial_weights=START)


@pytest.fixture(scope="module")
def env1():
    env = gym.make("TetraWinding-v1", scenario="random", episode_length=3, **TINY)
    yield env
    env.close()


@pytest.fixture(scope="module")
def trained(env1, tmp_path_factory):
    tuner = RLTuner(QUICK)
    tuner.extra_offline_repetitions = 13  # the sweep its start came from
    res = tuner.learn(env1, budget=9, seed=3, train_seeds=[1000, 1001, 1002])
    path = tuner.save(tmp_path_factory.mktemp("rl-v1") / "model.zip")
    return tuner, res, path


def _strip(evs: Any) -> list[Any]:
    return [ev.without_timing() for ev in evs]


def test_the_worst_reward_is_positive_exactly_in_spec_and_grows_with_the_margin():
    assert session_reward([-0.5, -0.2], -1.0, True, "worst") == pytest.approx(-np.log1p(0.2) * -1)
    assert session_reward([-0.5, -0.6], -1.0, True, "worst") > session_reward([-0.5, -0.2], -1.0, True, "worst") > 0
    assert session_reward([-0.5, 0.3], -1.0, False, "worst") == pytest.approx(-np.log1p(0.3))
    assert session_reward([-0.5, -0.2], -1.0, False, "worst") == pytest.approx(-np.log(2.0))  # a collision
    assert session_reward([-0.5, 0.3], -4.0, False, "cost") == pytest.approx(-np.log1p(4.0))  # the env's cost
    with pytest.raises(ValueError, match="reward"):
        session_reward([0.0], 0.0, True, "best")


def test_v1_sessions_start_from_the_given_weights_and_hold_the_pose(env1, trained):
    tuner, res, _ = trained
    evs = res.evaluations
    assert 9 <= len(evs) <= 10
    starts = [ev for ev in evs if ev.purpose == "initial"]
    assert len(starts) == 3 and all(ev.weights == {k: list(v) for k, v in START.items()} for ev in starts)
    assert all(ev.weights["pose"] == [0.1, 1.0] for ev in evs)  # tied: the pose held at the start's
    assert {ev.purpose for ev in evs} == {"initial", "rl"}
    # the observation is e and the (reduced) weights just used: nothing of the hidden conditions
    wrapper = TuningSessionWrapper(env1, param="tied", reward="worst", reset_options=START)
    obs, info = wrapper.reset(seed=1003)
    assert obs.shape == (8,) and tuner.model.observation_space.shape == (8,)
    np.testing.assert_array_equal(obs, policy_observation(wrapper.recorder.evaluations[0].e, info["weights"], "tied"))
    obs, reward, *_ = wrapper.step(np.array([0.0, 0.0], dtype=np.float32))
    ev = wrapper.recorder.evaluations[-1]
    np.testing.assert_array_equal(obs, policy_observation(ev.e, ev.weights, "tied"))
    assert reward == session_reward(ev.e, ev.reward, ev.targets_met, "worst")


def test_a_saved_v1_policy_records_its_env_and_acts_the_same_after_loading(env1, trained):
    tuner, res, path = trained
    meta = read_model_metadata(path)
    assert meta["env"] == {"env_id": "TetraWinding-v1", "observation": 8, "action": 2, "held_pose": [0.1, 1.0],
                           "scenario": "random", "task": {**meta["env"]["task"], "layers": 1, "edges": 1},
                           "scenario_definition": preset_definition("random", "TetraWinding-v1")}
    assert meta["n_training_evaluations"] == len(res.evaluations)
    assert meta["offline_repetitions"] == len(res.evaluations) + 13
    assert meta["training_time_s"] == pytest.approx(res.wall_time_s) and res.wall_time_s > 0
    loaded = RLTuner.load(path)
    assert loaded.config == QUICK and loaded.train_seeds == (1000, 1001, 1002)
    a = tuner.run(env1, budget=4, seed=2000, hold=True)
    b = loaded.run(env1, budget=4, seed=2000, hold=True)
    assert _strip(a.evaluations) == _strip(b.evaluations)
    assert a.evaluations[0].weights == {k: list(v) for k, v in START.items()}  # the start, then the policy's
    assert [ev.purpose for ev in b.evaluations] == ["initial", "rl", "rl", "rl"]
    assert all(ev.weights["pose"] == [0.1, 1.0] for ev in b.evaluations)
    reused = rl_model(path, "TetraWinding-v1", TINY, row=True)
    assert reused["repetitions"] == len(res.evaluations) + 13 and not reused["scenario_changed"]


def _rewritten(path: Path, out: Path, change: Any) -> Path:
    """A copy of the model at ``path`` whose saved record went through ``change(meta)``."""
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(out, "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "data":
                doc = json.loads(data)
                change(doc[METADATA_KEY])
                data = json.dumps(doc).encode()
            dst.writestr(item, data)
    return out


def test_a_policy_for_another_env_task_or_action_space_is_refused(trained, tmp_path):
    _, _, path = trained
    with pytest.raises(ValueError, match=r"does not fit this env: task: trained on 1 layer\(s\), 1 edges.*here 1 "
                                         r"layer\(s\), 2 edges"):
        rl_model(path, "TetraWinding-v1", {"layers": 1, "edges": 2})
    with pytest.raises(ValueError, match="env: trained on 'TetraWinding-v1', here 'TetraWinding-v0'"):
        rl_model(path, "TetraWinding-v0", TINY)
    v0 = gym.make("TetraWinding-v0", **TINY)
    try:
        with pytest.raises(ValueError, match="another env version"):  # also when applied directly
            RLTuner.load(path).run(v0, budget=2, seed=2000)
    finally:
        v0.close()
    other_pose = _rewritten(path, tmp_path / "pose.zip", lambda m: m["env"].update(held_pose=[1.0, 1.0]))
    with pytest.raises(ValueError, match=r"held pose weights: trained on \[1.0, 1.0\], here \[0.1, 1.0\]"):
        rl_model(other_pose, "TetraWinding-v1", TINY)
    diag = _rewritten(path, tmp_path / "diag.zip", lambda m: m["config"].update(param="diag"))
    with pytest.raises(ValueError, match="action length: trained on 2, here 11"):
        rl_model(diag, "TetraWinding-v1", TINY)
    cost = _rewritten(path, tmp_path / "cost.zip", lambda m: m["config"].update(reward="cost"))
    assert rl_model(cost, "TetraWinding-v1", TINY)["reused"]  # fits the env: a row of its own (rl-model)
    with pytest.raises(ValueError, match="reward cost.*the benchmark's rl row on TetraWinding-v1 has tied actions, "
                                         "reward worst"):
        rl_model(cost, "TetraWinding-v1", TINY, row=True)
    stale = _rewritten(path, tmp_path / "stale.zip", lambda m: m["env"]["scenario_definition"].update(name="x"))
    assert rl_model(stale, "TetraWinding-v1", TINY, row=True)["scenario_changed"]  # the preset moved on: said
    old = _rewritten(path, tmp_path / "old.zip", lambda m: m.pop("env"))
    with pytest.raises(ValueError, match="no record of the env it was trained on"):
        rl_model(old, "TetraWinding-v1", TINY)
    assert fit_problems(read_model_metadata(path)["env"], rl_expected("TetraWinding-v1", TINY, "tied")) == []


def _bench(edges: int = 1, seed: int = 5000) -> list[str]:
    return ["--env", "TetraWinding-v1", "--layers", "1", "--edges", str(edges), "--episode-length", "2",
            "--training-seeds", str(seed), "--scenarios", "random", "--tuners", "rl", "--executor", "serial"]


def test_the_benchmark_reuses_a_saved_policy_without_training_and_counts_its_training(tmp_path, capsys):
    first, again = tmp_path / "trained", tmp_path / "reused"
    assert bench.main([*_bench(), "--rl-budget", "6", "--out", str(first)]) == 0
    data = json.loads((first / "benchmark.json").read_text())
    off = data["offline"]["rl"]
    assert off["scenario"] == "random" and 6 <= off["training_repetitions"] <= 7 and off["training_time_s"] > 0
    assert off["repetitions"] == off["training_repetitions"] + 13  # and the nominal-best sweep it starts from
    assert data["summary"][0]["offline_repetitions"] == off["repetitions"]
    assert f"| rl | {off['repetitions']} |" in (first / "overhead.md").read_text()
    (ep,) = data["episodes"]
    sweep = [json.loads(line) for line in (first / "offline" / "nominal_best.jsonl").read_text().splitlines()]
    assert len([r for r in sweep if r.get("type") == "evaluation"]) == 13
    assert ep["seed"] == 5000 and ep["evaluations"][0]["weights"] == off["config"]["initial_weights"]
    assert off["config"]["initial_weights"]["pose"] == [0.1, 1.0] and off["config"]["reward"] == "worst"

    model = first / "offline" / "rl" / "model.zip"
    assert bench.main([*_bench(), "--model", str(model), "--out", str(again)]) == 0
    reused = json.loads((again / "benchmark.json").read_text())
    assert not (again / "offline" / "rl").exists()  # nothing trained, no sweep run
    assert reused["offline"]["rl"]["reused"] and reused["offline"]["rl"]["repetitions"] == off["repetitions"]
    assert [ep["tuner"] for ep in reused["episodes"]] == ["rl"]  # the rl row, no second one
    strip = [{k: v for k, v in ev.items() if k != "timing"} for ev in reused["episodes"][0]["evaluations"]]
    assert strip == [{k: v for k, v in ev.items() if k != "timing"} for ev in ep["evaluations"]]
    assert "not trained again" in capsys.readouterr().out

    with pytest.raises(SystemExit) as err:  # trained for another task
        bench.main([*_bench(edges=2), "--model", str(model), "--out", str(tmp_path / "x")])
    assert err.value.code == 2 and "does not fit this env: task" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    with pytest.raises(SystemExit):  # evaluated on one of its training seeds
        bench.main([*_bench(seed=1001), "--model", str(model), "--out", str(tmp_path / "y")])
    assert "training seeds of this run's offline work" in capsys.readouterr().err


def test_the_rl_config_of_the_benchmark_on_each_version():
    from agents.benchmark.offline import rl_config

    assert rl_config("TetraWinding-v0", START) == RLConfig(stop_on_targets=False)  # v0: as in the v0 pages
    assert rl_config("TetraWinding-v1", START) == replace(RLConfig(stop_on_targets=False), reward="worst",
                                                          initial_weights=START)


def test_the_training_scenario_and_a_check_on_training_seeds_are_recorded_only_when_asked():
    from agents.benchmark.runner import benchmark_config

    kw = {"tuners": ["rl"], "scenarios": ["wear"], "episode_length": 2, "layers": 1, "env_id": "TetraWinding-v1"}
    plain = benchmark_config(seeds=[0], **kw)
    assert "rl_scenario" not in plain and "training_seeds" not in plain  # a run.json as before
    asked = benchmark_config(seeds=[5000], rl_scenario="wear", training=True, rl_budget=400, **kw)
    assert asked["rl_scenario"] == "wear" and asked["training_seeds"] is True
    with pytest.raises(ValueError, match=r"seed\(s\) \[1399\] are training seeds"):  # RL trains on 1000-1399
        benchmark_config(seeds=[1399, 1400], rl_budget=400, training=True, **kw)
    with pytest.raises(ValueError, match="no scenario preset 'storm'"):
        benchmark_config(seeds=[0], rl_scenario="storm", **kw)
