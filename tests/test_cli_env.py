"""``--env`` on every command, and the env id through the jobs, the offline work, the calibration, the benchmark
protocol and the tune command (``TetraWinding-v1`` beside the default ``TetraWinding-v0``).

The v1 runs use the short task (``layers=1, edges=1``): one plan and one NMPC compilation per test session,
shared by every test here through the process's warm envs.
"""

from __future__ import annotations

import importlib
import json

import gymnasium as gym
import pytest

import winding_env  # noqa: F401  (registers the ids)
from agents.benchmark.calibration import (
    calibration,
    calibration_markdown,
    evaluate,
    initial_pose,
    points_of,
    tied_setting,
    tied_weights_dict,
)
from agents.benchmark.offline import nominal_best
from agents.benchmark.runner import RunDirError, benchmark_config, prepare_dir
from agents.cli import solver_bench as bench_cli
from agents.cli.demo import plan_is_cached
from agents.runs.log import RunLog, RunLogMismatch
from agents.runs.tuning import check_resumed_env
from winding_env.parallel import RepetitionJob, env_key, make_executor, run_repetition_job
from winding_env.parallel.jobs import warm_key
from winding_env.scenarios import PRESETS

V0, V1 = "TetraWinding-v0", "TetraWinding-v1"
TINY = {"layers": 1, "edges": 1}
TINY_FLAGS = ["--layers", "1", "--edges", "1"]

#: Every command of agents.cli that builds envs, with the flags it needs to parse.
COMMANDS: dict[str, list[str]] = {"tune": ["--agent", "ilc"], "compare": [], "benchmark": [], "landscape": [],
                                  "solver_bench": [], "demo": [], "plot_path": [], "soak": [],
                                  "convergence": []}


# ---------------------------------------------------------------------------------------------- parsers
@pytest.mark.parametrize("name", COMMANDS)
def test_every_command_takes_env_v1_and_defaults_to_v0(name):
    parser = importlib.import_module(f"agents.cli.{name}").build_parser()
    assert parser.parse_args(COMMANDS[name]).env_id == V0
    assert parser.parse_args([*COMMANDS[name], "--env", V1]).env_id == V1


@pytest.mark.parametrize("name", COMMANDS)
@pytest.mark.parametrize("bad", ["TetraWinding-v2", "v1", ""])
def test_every_command_refuses_an_unknown_env(name, bad, capsys):
    parser = importlib.import_module(f"agents.cli.{name}").build_parser()
    with pytest.raises(SystemExit) as err:
        parser.parse_args([*COMMANDS[name], "--env", bad])
    assert err.value.code == 2
    text = capsys.readouterr().err
    assert "argument --env" in text and V1 in text  # the accepted ids are listed


def test_env_flags_are_checked_against_the_chosen_env_before_anything_is_built(monkeypatch, capsys):
    from agents.cli import tune

    def forbidden(*args, **kwargs):
        raise AssertionError("a bad flag got past the check")

    monkeypatch.setattr(gym, "make", forbidden)
    with pytest.raises(SystemExit) as err:
        tune.main(["--env", V1, "--agent", "ilc", "--layers", "1", "--edges", "9"])
    assert err.value.code == 2 and "argument --edges" in capsys.readouterr().err


def test_the_solver_bench_compares_v1_with_v0_by_default():
    assert bench_cli.compare_env_of(V0, None) is None
    assert bench_cli.compare_env_of(V1, None) == V0
    assert bench_cli.compare_env_of(V1, "none") is None
    assert bench_cli.compare_env_of(V0, V1) == V1
    from agents.readings.solver_bench import run_solver_bench

    with pytest.raises(ValueError, match="compare_env"):
        run_solver_bench(layers=1, env_id=V1, compare_env=V1, scale_out=False)


# ---------------------------------------------------------------------------------------------- jobs
@pytest.mark.parametrize(("kwargs", "match"), [({"env_id": "TetraWinding-v9"}, "env_id"), ({"env_id": 1}, "env_id"),
                                               ({"pose": (0.1, 1.0, 2.0)}, "pose"), ({"pose": ()}, "pose")])
def test_a_repetition_job_refuses_a_bad_env_id_or_pose(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RepetitionJob(TINY, (1.0,) * 3, (1.0,) * 6, **kwargs)


def test_a_weights_dict_job_refuses_unknown_keys():
    with pytest.raises(ValueError, match="weights dict"):
        RepetitionJob.from_weights_dict(TINY, {"Q": [1] * 3, "R": [1] * 6, "posture": [1, 1]}, env_id=V1)


def test_v0_and_v1_are_distinct_warm_configurations():
    assert warm_key(V0, TINY) == env_key(TINY)  # v0's key as before the id existed
    assert warm_key(V1, TINY) != warm_key(V0, TINY)


def test_a_v1_job_runs_on_v1_with_its_pose_or_the_envs_initial_one():
    given = run_repetition_job(RepetitionJob.from_weights_dict(
        TINY, {"Q": [100.0] * 3, "R": [0.01] * 6, "pose": [1.0, 0.5]}, env_id=V1))
    assert given.info["weights"]["pose"] == [1.0, 0.5]
    assert len(given.obs) == 6  # v1's e: the tilt and the clearance after v0's four
    held = run_repetition_job(RepetitionJob.from_weights(TINY, [100.0] * 3, [0.01] * 6, env_id=V1))
    assert held.info["weights"]["pose"] == [0.1, 1.0]
    assert held.info["kpi"]["rmse_mm"] != given.info["kpi"]["rmse_mm"]  # the pose weights reached the controller
    assert plan_is_cached(V1, TINY)  # planned by the first job (the session's cache)


def test_plan_is_cached_reads_the_disk_cache_and_the_shipped_references(tmp_path, monkeypatch):
    monkeypatch.setenv("TETRAWINDING_CACHE", str(tmp_path))
    assert not plan_is_cached(V1, TINY) and not plan_is_cached(V0, {"layers": 2})
    assert plan_is_cached(V0, {"layers": 4}) and plan_is_cached(V1, {"layers": 1})  # shipped with the package


# ---------------------------------------------------------------------------------------------- calibration
def test_tied_weights_hold_the_envs_initial_pose_on_v1():
    assert initial_pose(V0) is None
    assert initial_pose(V1) == (0.1, 1.0)
    assert initial_pose(V1, {"axis_weight": 0.5}) == (0.5, 1.0)
    assert tied_weights_dict(2.0) == {"Q": [10.0] * 3, "R": [0.1] * 6}
    assert tied_weights_dict(2.0, (0.1, 1.0))["pose"] == [0.1, 1.0]


def test_the_nominal_best_sweep_on_v1_returns_weights_with_the_pose(tmp_path):
    log = tmp_path / "nominal_best.jsonl"
    with make_executor("serial") as ex:
        res = nominal_best(TINY, log, ex, grid=(3.0, 3.5), env_id=V1)
    assert res["x"] in (3.0, 3.5) and res["repetitions"] == 2
    assert res["weights"]["pose"] == [0.1, 1.0]
    assert RunLog(log, {"kind": "nominal-best", "env": {**TINY, "scenario": "nominal"}, "grid": [3.0, 3.5],
                        "env_id": V1}).evaluations()  # the header names v1
    with pytest.raises(RunLogMismatch), make_executor("serial") as ex:
        nominal_best(TINY, log, ex, grid=(3.0, 3.5))  # the same log on v0: another configuration


def test_the_calibration_table_on_v1_names_the_env_and_the_parts_errors():
    points = points_of(PRESETS["nominal"], [0], [0], {}, None, V1)
    xs = [3.0, 4.0]
    with make_executor("serial") as ex:
        rows = evaluate(points, [tied_setting(x) for x in xs], {**TINY, "wall_clock_kpis": True}, ex, env_id=V1)
    assert all(row["weights"]["pose"] == [0.1, 1.0] for row in rows)
    text = calibration_markdown(calibration(rows, xs), xs, "cmd", env_id=V1)
    assert f"Env: {V1}" in text
    tilt = rows[0]["tilt_max_deg"]
    assert f" t{tilt:.1f} c" in text  # each cell shows the worst tilt and the smallest clearance


# ---------------------------------------------------------------------------------------------- resumes
def test_a_benchmark_run_directory_is_not_resumed_on_another_env(tmp_path):
    def config(env_id: str) -> dict:
        return benchmark_config(tuners=["ilc"], scenarios=["nominal"], seeds=[0], episode_length=1, env_id=env_id)

    out = prepare_dir(tmp_path / "run", config(V1))
    with pytest.raises(RunDirError, match=f"on {V1}, not {V0}; resume it with --env {V1}"):
        prepare_dir(out, config(V0), resume=True)
    old = tmp_path / "old"  # a v0 run written before run.json held the id still resumes on v0
    old.mkdir()
    (old / "run.json").write_text(json.dumps({k: v for k, v in config(V0).items() if k != "env_id"}))
    assert prepare_dir(old, config(V0), resume=True) == old


def test_a_run_log_is_not_continued_on_another_env(tmp_path):
    RunLog(tmp_path / "evaluations.jsonl", {"script": "tune", "env_id": V1})
    check_resumed_env(tmp_path / "evaluations.jsonl", V1)
    with pytest.raises(ValueError, match=f"on {V1}, not {V0}; resume it with --env {V1}"):
        check_resumed_env(tmp_path / "evaluations.jsonl", V0)
    RunLog(tmp_path / "old.jsonl", {"script": "tune"})  # no id: a v0 log
    check_resumed_env(tmp_path / "old.jsonl", V0)
    with pytest.raises(ValueError, match=f"on {V0}"):
        check_resumed_env(tmp_path / "old.jsonl", V1)
    check_resumed_env(tmp_path / "missing.jsonl", V1)  # nothing to continue: nothing to refuse


# ---------------------------------------------------------------------------------------------- end to end
def test_tune_ilc_on_v1_writes_result_json_and_refuses_a_resume_on_v0(tmp_path, capsys):
    from tune_cli import tune_result

    from agents.cli import tune

    out = tmp_path / "tune"
    data = tune_result(["--env", V1, "--agent", "ilc", *TINY_FLAGS, "--l-max", "1", "--out", str(out)])
    assert data["env_id"] == V1 and data["agent"] == "ilc"
    assert data["evaluations"][0]["weights"]["pose"] == [0.1, 1.0]  # from the initial weights
    assert len(data["final_weights"]["pose"]) == 2
    assert "building TetraWinding-v1" in capsys.readouterr().out
    with pytest.raises(SystemExit) as err:
        tune.main(["--agent", "ilc", *TINY_FLAGS, "--l-max", "1", "--resume", str(out)])
    assert err.value.code == 2
    assert f"on {V1}, not {V0}" in capsys.readouterr().err


def test_the_benchmark_protocol_on_v1_one_tuner_one_seed(tmp_path, capsys):
    from agents.cli import benchmark

    out = tmp_path / "bench"
    argv = ["--tuners", "fixed-nominal-best", "--scenarios", "nominal", "--seeds", "0", "--episode-length", "1",
            *TINY_FLAGS, "--executor", "serial", "--no-figures"]
    assert benchmark.main(["--env", V1, *argv, "--out", str(out)]) == 0
    data = json.loads((out / "benchmark.json").read_text())
    assert data["config"]["env_id"] == V1
    pose = data["offline"]["nominal-best"]["weights"]["pose"]
    assert pose == [0.1, 1.0]
    (episode,) = data["episodes"]
    assert [ev["weights"]["pose"] for ev in episode["evaluations"]] == [pose, pose]  # fixed: the offline weights
    assert len(episode["evaluations"][0]["e"]) == 6
    capsys.readouterr()
    with pytest.raises(SystemExit) as err:
        benchmark.main([*argv, "--resume", str(out)])
    assert err.value.code == 2 and f"on {V1}, not {V0}" in capsys.readouterr().err


def test_the_soak_check_steps_v1_with_its_11_element_actions(tmp_path):
    from agents.readings.soak import run_soak

    path = tmp_path / "soak.json"
    assert run_soak(TINY, path, cycles=0, repetitions=2, warmup=0, rss_limit_mb=1e6, env_id=V1)
    data = json.loads(path.read_text())
    assert data["env_id"] == V1 and data["long_run"]["repetitions"] == 2


def test_the_path_plot_of_v1_plans_v1s_task_and_planner(tmp_path, monkeypatch, capsys):
    from agents.cli import plot_path
    from winding_env import version_kwargs
    from winding_env.envs.config import config_from_kwargs
    from winding_env.planner import plots

    seen = {}

    def plot(task, out, *, config, cache_dir, use_cache):  # the plotting itself is tested in test_planner
        seen.update(task=task, config=config)
        raise SystemExit(0)

    monkeypatch.setattr(plots, "plot_planned_reference", plot)
    for env_id in (V0, V1):
        with pytest.raises(SystemExit):
            plot_path.main(["--env", env_id, *TINY_FLAGS, "--out", str(tmp_path)])
        expected = config_from_kwargs(**version_kwargs(env_id), **TINY)
        assert seen == {"task": expected.task, "config": expected.planner}
    assert seen["config"].nozzle is not None  # v1: the nozzle-aware planner


def test_the_demo_is_not_silent_while_it_plans(capsys):
    import time

    from agents.cli.demo import Heartbeat

    beat = Heartbeat("still planning", every=0.05).start()
    time.sleep(0.3)
    beat.stop()
    time.sleep(0.1)
    printed = capsys.readouterr().out
    assert printed.count("still planning: 0 min so far") >= 2
    time.sleep(0.2)
    assert not capsys.readouterr().out  # stopped


def test_met_repetitions_that_collide_or_tilt_are_counted():
    from agents.benchmark.report import met_but_not_a_part, part_check_text

    def ev(met: bool, core: float, tilt: float) -> dict:
        return {"targets_met": met, "kpi": {"core_clearance_min_mm": core, "self_clearance_min_mm": 50.0,
                                            "tilt_max_deg": tilt}}

    episodes = [{"tuner": "a", "evaluations": [ev(True, -5.0, 70.0), ev(True, 3.0, 2.0), ev(False, -1.0, 90.0)]},
                {"tuner": "b", "evaluations": [ev(True, 2.0, 28.0), {"targets_met": True, "kpi": {}}]}]
    check = met_but_not_a_part(episodes)
    assert {k: check[k] for k in ("met", "collide", "tilt_past", "either")} == \
        {"met": 3, "collide": 1, "tilt_past": 2, "either": 2}
    assert check["per_tuner"]["b"] == {"met": 1, "collide": 0, "tilt_past": 1, "either": 1}
    assert part_check_text(check).startswith("of 3 repetitions meeting every target, 1 collide")
