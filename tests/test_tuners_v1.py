"""Every tuner on ``TetraWinding-v1`` (an 11-element action: the pose weights w_axis, w_posture last).

One v1 env on the tiny task ``layers=1, edges=1`` serves the whole module. The tied and ratio spaces
hold the pose weights at the env's initial pose unless ``tune_pose``; ``diag`` tunes all 11; a
9-element proposal on v1 holds the pose; weights dicts carry ``"pose"``; a v1 run log replays on v1
only; and the v0-only inputs are refused with a ``ValueError``.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from standin import FakeWindingEnv

import winding_env  # noqa: F401  (registers the ids)
from agents.base import Tuner, weights_of
from agents.bo import BOConfig, BOTuner
from agents.fixed import FixedWeightsTuner
from agents.ilc import ILCConfig, ILCTuner
from agents.runs.log import RunLog, RunLogMismatch
from agents.space import STRUCTURES, WeightSpace
from winding_env.envs import weights as wmap

TINY = {"layers": 1, "edges": 1}
POSE0 = [0.1, 1.0]  # v1's initial pose


@pytest.fixture(scope="module")
def env1():
    env = gym.make("TetraWinding-v1", **TINY)
    yield env
    env.close()


def _check_v1(res: Any, held: bool = True) -> None:
    """Every evaluation of a v1 run: 11 actions, weights with the pose (the initial one if held), 6 errors."""
    assert res.evaluations
    for ev in res.evaluations:
        assert len(ev.action) == 11 and set(ev.weights) == {"Q", "R", "pose"} and len(ev.e) == 6
        assert ev.info["error_names"][-2:] == ["e_tilt", "e_clear"]
        if held:
            np.testing.assert_allclose(ev.weights["pose"], POSE0, rtol=1e-12)
    assert set(res.final_weights) == {"Q", "R", "pose"}


# ---------------------------------------------------------------------------------------------- the space
@pytest.mark.parametrize("structure", STRUCTURES)
@pytest.mark.parametrize("tune_pose", [False, True])
def test_weight_space_round_trips_on_v1(structure, tune_pose):
    sp = WeightSpace(structure=structure, pose=True, tune_pose=tune_pose, base_q=(2.0,) * 3, base_r=(0.5,) * 6,
                     base_pose=(0.2, 3.0))
    free = structure == "diag" or tune_pose
    assert sp.dim == {"diag": 9, "tied": 2, "ratio": 1}[structure] + (2 if free else 0) == len(sp.names)
    lo, hi = sp.bounds()
    theta = lo + 0.3 * (hi - lo)
    q, r, pose = sp.to_weights(theta)
    if not free:
        np.testing.assert_array_equal(pose, [0.2, 3.0])  # held at the base
    else:
        np.testing.assert_allclose(pose, 10.0 ** theta[-2:], rtol=1e-12)
    np.testing.assert_allclose(sp.from_weights(q, r, pose), theta, atol=1e-12)
    a = sp.to_action(theta)
    assert a.shape == (11,)
    np.testing.assert_allclose(wmap.V1_MAP.flat(weights_of(a)), np.r_[q, r, pose], rtol=1e-12)
    assert sp.weights_dict(theta)["pose"] == pytest.approx(list(pose), rel=1e-15)
    w = sp.to_weights(sp.project(hi + 5.0))  # projected onto the bounds of all 11
    assert np.all(np.concatenate(w) <= wmap.V1_MAP.bounds()[1] * (1 + 1e-12))


def test_weight_space_raw_scale_tunes_the_pose_weights_themselves():
    sp = WeightSpace(structure="diag", scale="raw", pose=True)
    theta = sp.from_weights([10.0] * 3, [0.1] * 6, [0.5, 20.0])
    np.testing.assert_allclose(theta[-2:], [0.5, 20.0], rtol=1e-12)
    np.testing.assert_allclose(sp.bounds()[1][-2:], [wmap.AXIS_BOUNDS[1], wmap.POSTURE_BOUNDS[1]])


def test_weight_space_for_env_reads_the_map_and_the_initial_weights(env1):
    sp = WeightSpace.for_env(env1, structure="tied")
    assert sp.pose and sp.base_pose == tuple(POSE0) and sp.dim == 2
    assert not WeightSpace.for_env(FakeWindingEnv()).pose  # an env without an action map: v0's


def test_bad_pose_inputs_are_refused():
    with pytest.raises(ValueError, match="tune_pose"):
        WeightSpace(tune_pose=True)  # no pose weights on v0
    with pytest.raises(ValueError, match="pose"):
        WeightSpace().from_weights([1.0] * 3, [1.0] * 6, [0.1, 1.0])
    held = WeightSpace(pose=True)
    with pytest.raises(ValueError, match="holds the pose"):
        held.from_weights([1.0] * 3, [1.0] * 6, [0.5, 1.0])
    with pytest.raises(ValueError, match="needs pose"):
        WeightSpace(structure="diag", pose=True).from_weights([1.0] * 3, [1.0] * 6)
    with pytest.raises(ValueError, match="theta must have 2"):
        held.to_action([0.0] * 4)
    with pytest.raises(ValueError, match="base_pose"):
        WeightSpace(pose=True, base_pose=(1e3, 1.0))  # w_axis above 1e2
    with pytest.raises(ValueError):
        weights_of(np.zeros(10))
    with pytest.raises(ValueError, match="initial_pose"):
        ILCConfig.paper(initial_pose=(0.1,))
    with pytest.raises(ValueError, match="alpha"):
        ILCConfig.paper(alpha=(1.0,) * 5)


def test_v1_options_on_a_v0_env_are_refused():
    env = gym.wrappers.TimeLimit(FakeWindingEnv(), 5)
    with pytest.raises(ValueError, match="TetraWinding-v1"):
        FixedWeightsTuner(pose=(0.1, 1.0)).run(env, budget=2, seed=0)
    with pytest.raises(ValueError, match="TetraWinding-v1"):
        ILCTuner(ILCConfig.paper(tune_pose=True)).run(env, budget=2, seed=0)
    with pytest.raises(ValueError, match="alpha has 6"):
        ILCTuner(ILCConfig.paper(alpha=(1.0,) * 6)).run(env, budget=2, seed=0)

    class Eleven(Tuner):
        def ask(self) -> np.ndarray:
            self.purpose = "bo"
            return np.zeros(11)

        def tell(self, action, obs, reward, info) -> None:
            pass

    with pytest.raises(ValueError, match="11 elements"):
        Eleven().run(env, budget=2, seed=0)


# ---------------------------------------------------------------------------------------------- ILC
def test_ilc_tied_holds_the_pose_on_v1(env1):
    res = ILCTuner(ILCConfig.paper()).run(env1, seed=0, budget=4)
    assert [ev.purpose for ev in res.evaluations] == ["initial", "sensitivity", "sensitivity", "update"]
    _check_v1(res)
    assert res.summary["parameter_names"] == ["Q", "R"]
    assert np.asarray(res.summary["S"]).shape == (6, 2)


def test_ilc_ratio_and_tune_pose_on_v1(env1):
    res = ILCTuner(ILCConfig.paper(param="ratio")).run(env1, seed=0, budget=3)
    assert [ev.purpose for ev in res.evaluations] == ["initial", "sensitivity", "update"]
    _check_v1(res)
    res = ILCTuner(ILCConfig.paper(param="ratio", tune_pose=True)).run(env1, seed=0, budget=5)
    assert res.summary["parameter_names"] == ["log10(Q/R)", "w_axis", "w_posture"]
    _check_v1(res, held=False)
    probes = [ev.weights["pose"] for ev in res.evaluations[1:4]]  # forward differences, +0.5 decades each
    np.testing.assert_allclose(probes, [POSE0, [0.1 * 10**0.5, 1.0], [0.1, 10**0.5]], rtol=1e-9)


def test_ilc_monitor_holds_and_rearms_with_the_pose_on_v1(env1):
    res = ILCTuner(ILCConfig.paper(monitor=True, l_max=2)).run(env1, seed=0, budget=6, hold=True)
    purposes = [ev.purpose for ev in res.evaluations]
    assert purposes[:5] == ["initial", "sensitivity", "sensitivity", "update", "hold"], purposes
    _check_v1(res)


def test_ilc_warm_start_on_v1(env1):
    cfg = ILCConfig.paper(initial_q=(100.0,) * 3, initial_r=(0.01,) * 6, initial_pose=(0.3, 2.0))
    res = ILCTuner(cfg).run(env1, seed=0, budget=2, hold=True)  # these weights meet the targets: held
    assert [ev.purpose for ev in res.evaluations] == ["initial", "hold"]
    first = res.evaluations[0].weights
    assert first["Q"] == [100.0] * 3 and first["R"] == [0.01] * 6 and first["pose"] == [0.3, 2.0]
    np.testing.assert_allclose(res.evaluations[1].weights["pose"], [0.3, 2.0], rtol=1e-12)  # held at the start's
    _check_v1(res, held=False)


# ---------------------------------------------------------------------------------------------- BO, fixed, plug-ins
@pytest.mark.parametrize("param", ["tied", "diag"])
def test_bo_on_v1(env1, param):
    tuner = BOTuner(BOConfig(param=param, n_initial_points=1, gp_restarts=0, n_candidates=50))
    res = tuner.run(env1, budget=3, seed=0)
    assert tuner.dims == (2 if param == "tied" else 11) and res.summary["dims"] == tuner.dims
    _check_v1(res, held=param == "tied")
    if param == "diag":
        assert res.evaluations[1].weights["pose"] != POSE0


def test_fixed_weights_on_v1(env1):
    res = FixedWeightsTuner((100.0,) * 3, (0.01,) * 6).run(env1, budget=2, seed=0)
    _check_v1(res)
    assert res.config["pose"] == POSE0
    res = FixedWeightsTuner((100.0,) * 3, (0.01,) * 6, pose=(1.0, 0.1)).run(env1, budget=2, seed=0)
    _check_v1(res, held=False)
    for ev in res.evaluations:
        np.testing.assert_allclose(ev.weights["pose"], [1.0, 0.1], rtol=1e-12)
        # a v1 record keeps what makes the part good or scrap beyond the KPIs
        assert "planned" in ev.info["clearance"] and len(ev.info["joint_deviation_rad"]) == 6
        assert "collision" in ev.info and ev.info["targets"]["rms_du"] >= 0.025
    # the printed table shows the tilt and the clearance of a v1 part, and only there
    from agents.runs.report import kpi_table

    table = kpi_table(res.evaluations)
    first = res.evaluations[0]
    assert "tilt deg" in table and f"{first.kpi['core_clearance_min_mm']:.2f}" in table.splitlines()[1]
    v0_like = [dataclasses.replace(ev, weights={"Q": ev.weights["Q"], "R": ev.weights["R"]}) for ev in res.evaluations]
    assert "tilt deg" not in kpi_table(v0_like)


class _Sweep(Tuner):
    """A third party's tuner: sweeps diag Q up; ``n`` elements (11: its own pose; 9: the pose held)."""

    name = "sweep"

    def __init__(self, n: int) -> None:
        super().__init__()
        self.n, self.k = n, 0

    def ask(self) -> np.ndarray:
        self.purpose = "bo"
        self.k += 1
        a = np.zeros(self.n)
        a[:3] = -1 + 0.25 * self.k
        return a

    def tell(self, action, obs, reward, info) -> None:
        assert len(action) == 11 and "pose" in info["weights"]


def test_a_plug_in_tuner_runs_on_v1(env1):
    res = _Sweep(env1.unwrapped.action_map.n).run(env1, budget=3, seed=0)
    _check_v1(res)  # action 0 is the pose (0.1, 1.0): v1's initial pose
    assert res.evaluations[2].weights["Q"][0] == pytest.approx(10 ** (0.5 * (1 - 0.5) * 6), rel=1e-12)
    _check_v1(_Sweep(9).run(env1, budget=2, seed=0))  # a tuner written for v0: the pose held


# ---------------------------------------------------------------------------------------------- RL
def test_rl_tied_and_diag_on_v1(env1):
    pytest.importorskip("stable_baselines3")
    from agents.rl import RLConfig, RLTuner

    for param, n_a in (("tied", 2), ("diag", 11)):
        cfg = RLConfig(param=param, learning_starts=1, batch_size=2, gradient_steps=1, net_arch=(8,))
        tuner = RLTuner(cfg)
        train = tuner.learn(env1, budget=3, seed=0, train_seeds=[1000, 1001])
        assert tuner.model.observation_space.shape == (6 + n_a,) and tuner.model.action_space.shape == (n_a,)
        _check_v1(train, held=param == "tied")
        _check_v1(tuner.run(env1, seed=0, budget=2), held=param == "tied")
    with pytest.raises(ValueError, match="another env version"):  # a v1 model on a v0 (stand-in) env
        tuner.run(gym.wrappers.TimeLimit(FakeWindingEnv(), 5), seed=0, budget=2)


# ---------------------------------------------------------------------------------------------- run logs
class _SnapshotFake(FakeWindingEnv):
    def snapshot(self) -> dict[str, Any]:
        return {}


def test_a_v1_log_replays_on_v1_and_is_refused_elsewhere(env1, tmp_path):
    path = tmp_path / "run.jsonl"
    full = FixedWeightsTuner((100.0,) * 3, (0.01,) * 6).run(env1, budget=3, seed=0, log=RunLog(path, {"a": 1}))
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:3]) + "\n")  # killed after two evaluations
    resumed = FixedWeightsTuner((100.0,) * 3, (0.01,) * 6).run(env1, budget=3, seed=0, log=RunLog(path, {"a": 1}))
    assert [ev.without_timing() for ev in resumed.evaluations] == [ev.without_timing() for ev in full.evaluations]
    with pytest.raises(RunLogMismatch, match="TetraWinding-v1"):
        FixedWeightsTuner().run(gym.wrappers.TimeLimit(_SnapshotFake(), 5), budget=3, seed=0,
                                log=RunLog(path, {"a": 1}))
    v0_log = tmp_path / "v0.jsonl"
    FixedWeightsTuner().run(gym.wrappers.TimeLimit(_SnapshotFake(), 5), budget=2, seed=0,
                            log=RunLog(v0_log, {"a": 1}))
    with pytest.raises(RunLogMismatch, match="TetraWinding-v0"):
        FixedWeightsTuner().run(env1, budget=3, seed=0, log=RunLog(v0_log, {"a": 1}))


# ---------------------------------------------------------------------------------------------- v0 unchanged
#: Final weights of v0 runs of the tuners as they are on v0: the stand-in's are exact functions of the law; the
#: real short task's come from the simulation. The stand-in's are compared to 1e-9: on another CPU (an AMD EPYC
#: without AVX-512) the same code gives them 8e-12 apart (numpy's vectorised powers and logarithms round
#: differently there), while a change of the law moves them by far more.
V0_PINNED = {
    "standin-tied": (11.687138107608233, 0.08556414673974397),
    "standin-monitor": (6.852671382225992, 0.03272785321315724),
    "real-tied": (4.109206026495918, 0.24335601416723446),
}


@pytest.mark.parametrize("monitor", [False, True])
def test_v0_ilc_on_the_stand_in_proposes_what_it_did_before(monitor):
    env = gym.wrappers.TimeLimit(FakeWindingEnv(shift_at=6, terminate=False), 12)
    res = ILCTuner(ILCConfig.paper(monitor=monitor)).run(env, seed=0, budget=14, hold=True)
    q, r = V0_PINNED["standin-monitor" if monitor else "standin-tied"]
    assert set(res.final_weights) == {"Q", "R"}
    np.testing.assert_allclose(res.final_weights["Q"], [q] * 3, rtol=1e-9, atol=0)
    np.testing.assert_allclose(res.final_weights["R"], [r] * 6, rtol=1e-9, atol=0)
    assert all(len(ev.action) == 9 and set(ev.weights) == {"Q", "R"} and "error_names" not in ev.info
               for ev in res.evaluations)


def test_v0_ilc_on_the_tiny_task_proposes_what_it_did_before():
    env = gym.make("TetraWinding-v0", **TINY)
    try:
        res = ILCTuner(ILCConfig.paper()).run(env, seed=0, budget=6)
    finally:
        env.close()
    assert [ev.purpose for ev in res.evaluations] == ["initial", "sensitivity", "sensitivity"] + ["update"] * 3
    q, r = V0_PINNED["real-tied"]
    np.testing.assert_allclose(res.final_weights["Q"], [q] * 3, rtol=1e-9)
    np.testing.assert_allclose(res.final_weights["R"], [r] * 6, rtol=1e-9)
    assert set(res.final_weights) == {"Q", "R"}


@pytest.mark.parametrize("tune_pose", [False, True])
def test_batched_ilc_probes_on_v1_give_the_serial_run(env1, tune_pose):
    """The probes of a round as independent jobs (v0's env built with v1's keywords): the same KPIs, in order."""
    from agents.runs.batch import ExecutorEvaluator
    from winding_env.parallel import make_executor

    cfg = ILCConfig.paper(param="ratio", tune_pose=tune_pose, l_max=2)
    serial = ILCTuner(cfg).run(env1, seed=0, budget=5)
    with make_executor("serial") as ex:
        evaluator = ExecutorEvaluator(ex, TINY, env_id="TetraWinding-v1")
        batched = ILCTuner(cfg).run(env1, seed=0, budget=5, evaluator=evaluator)
    assert [(ev.purpose, ev.weights, ev.kpi, ev.e) for ev in batched.evaluations] == \
        [(ev.purpose, ev.weights, ev.kpi, ev.e) for ev in serial.evaluations]
