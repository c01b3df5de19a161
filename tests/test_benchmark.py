"""The benchmark: metrics by hand, the re-arming ILC, a short run end to end with a plug-in tuner, and a resume."""

from __future__ import annotations

import importlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from standin import FakeWindingEnv

import winding_env  # noqa: F401  (registers the id)
from agents.base import Tuner
from agents.benchmark import episode_metrics
from agents.cli import benchmark as bench
from agents.ilc import ILCConfig, ILCTuner
from winding_env.envs import weights as wmap

ROOT = Path(__file__).resolve().parents[1]




class TinyTuner(Tuner):
    """A plug-in for the test: halves R every repetition (a third party's tuner, built with no arguments)."""

    name = "tiny"

    def __init__(self) -> None:
        super().__init__()
        self._r = 1.0

    def ask(self) -> np.ndarray:
        self.purpose = "update"
        self._r = max(self._r / 10.0, 1e-6)
        return wmap.weights_to_action([10.0] * 3, [self._r] * 6)

    def tell(self, action: np.ndarray, obs: np.ndarray, reward: float, info: dict[str, Any]) -> None:
        assert "conditions" in info  # reported for analysis; a fair tuner does not read it


# ---------------------------------------------------------------------------------------------- metrics
def _ev(met: bool, rmse: float, change: bool = False, purpose: str = "update") -> dict[str, Any]:
    return {"targets_met": met, "e": [rmse - 1.0, 0.0, 0.0, 2 * rmse / 2.0 - 1.0], "purpose": purpose,
            "kpi": {"control_effort": 100.0}, "info": {"abrupt_change": change}}


def test_episode_metrics_by_hand():
    evs = [_ev(False, 5.0, purpose="initial"), _ev(False, 2.0, purpose="sensitivity"), _ev(True, 0.5),
           _ev(True, 0.4, purpose="hold"), _ev(False, 3.0, change=True, purpose="hold"), _ev(False, 1.5),
           _ev(True, 0.6), _ev(True, 0.5, change=True, purpose="hold"), _ev(False, 4.0, change=True)]
    m = episode_metrics(evs)
    assert m["yield"] == pytest.approx(4 / 9)
    assert m["first_met"] == 3
    assert m["changes"] == [5, 8, 9] and m["recoveries"] == [2, 0, None]
    assert m["mean_recovery"] == pytest.approx(1.0) and m["unrecovered"] == 1
    assert m["mean_rmse_mm"] == pytest.approx(np.mean([5, 2, 0.5, 0.4, 3, 1.5, 0.6, 0.5, 4]))
    assert m["max_rmse_mm"] == pytest.approx(5.0) and m["evaluations"] == 9
    assert m["purposes"] == {"hold": 3, "initial": 1, "sensitivity": 1, "update": 4}


# ---------------------------------------------------------------------------------------------- the re-arming ILC
@pytest.mark.parametrize("param", ["tied", "ratio"])
def test_monitoring_ilc_holds_while_met_and_rearms_after_a_change(param):
    budget = 16
    calm = ILCTuner(ILCConfig.paper(monitor=True, param=param)).run(FakeWindingEnv(terminate=False), budget=budget,
                                                                    seed=0)
    purposes = [ev.purpose for ev in calm.evaluations]
    first = calm.converged_at_evaluation
    assert first is not None and set(purposes[first:]) == {"hold"}  # met once: held, watched, never retuned
    assert purposes[1:1 + (2 if param == "tied" else 1)] == ["sensitivity"] * (2 if param == "tied" else 1)
    shift_at = first + 3
    shifting = FakeWindingEnv(shift_at=shift_at, terminate=False)
    moved = ILCTuner(ILCConfig.paper(monitor=True, param=param)).run(shifting, budget=budget, seed=0)
    ev = moved.evaluations
    assert [e.purpose for e in ev[:shift_at]] == purposes[:shift_at]
    assert ev[shift_at].purpose == "hold" and not ev[shift_at].targets_met  # the change shows on a held part
    assert ev[shift_at + 1].purpose in ("update", "sensitivity")  # re-armed at once
    again = next(i for i in range(shift_at + 1, budget) if ev[i].targets_met)
    assert all(e.purpose == "hold" and e.targets_met for e in ev[again + 1:])  # met again: held again
    assert moved.summary["n_rearms"] == 1
    # the paper's rule holds forever: after the change it never recovers
    shifting = FakeWindingEnv(shift_at=shift_at, terminate=False)
    paper = ILCTuner(ILCConfig.paper(param=param)).run(shifting, budget=budget, seed=0, hold=True)
    assert [e.purpose for e in paper.evaluations[first:]] == ["hold"] * (budget - first)
    assert not any(e.targets_met for e in paper.evaluations[shift_at:])


def test_the_warm_monitoring_ilc_starts_from_the_offline_weights_and_rearms_only_on_a_miss():
    from agents.benchmark.protocol import make_tuner

    budget = 12
    calm = ILCTuner(ILCConfig.paper(monitor=True)).run(FakeWindingEnv(terminate=False), budget=budget, seed=0)
    met = calm.final_weights
    offline = {"weights": {"Q": list(met["Q"]), "R": list(met["R"])}}
    warm = make_tuner("ilc-monitor-warm", offline).run(FakeWindingEnv(terminate=False), budget=budget, seed=0)
    assert warm.evaluations[0].purpose == "initial" and warm.evaluations[0].targets_met
    np.testing.assert_array_equal(warm.evaluations[0].weights["Q"], met["Q"])
    assert [e.purpose for e in warm.evaluations[1:]] == ["hold"] * (budget - 1)  # nothing to probe, nothing lost
    moved = make_tuner("ilc-monitor-warm", offline).run(FakeWindingEnv(shift_at=4, terminate=False), budget=budget,
                                                       seed=0)
    assert moved.summary["n_rearms"] == 1 and moved.evaluations[5].purpose in ("update", "sensitivity")
    with pytest.raises(ValueError, match="nominal-best"):
        make_tuner("ilc-monitor-warm")


# ---------------------------------------------------------------------------------------------- end to end
ARGV = ["--layers", "1", "--edges", "2", "--episode-length", "3", "--seeds", "0", "1", "--scenarios", "nominal",
        "tension", "--tuners", "fixed-identity", "ilc-monitor", "--executor", "serial"]


def test_each_builtin_tuner_is_one_row_of_the_table():
    from agents.benchmark.protocol import BUILTIN, NEEDS_OFFLINE, TUNERS, make_tuner
    from agents.bo import BOTuner
    from agents.bo.adaptive import ETBOTuner, SafeBOTuner, TVBOTuner
    from agents.feedforward import FeedforwardTuner
    from agents.fixed import FixedWeightsTuner
    from agents.ilc import ILCTuner

    assert tuple(TUNERS) == BUILTIN and all(entry.name == name for name, entry in TUNERS.items())
    assert NEEDS_OFFLINE == {"fixed-nominal-best": "nominal-best", "fixed-robust": "fixed-robust",
                             "bo-offline": "bo-offline", "bo-offline-tied": "bo-offline-tied",
                             "ilc-monitor-warm": "nominal-best", "ilc-safe": "nominal-best", "rl": "rl",
                             "bo-safe": "bo-warm", "bo-et": "bo-warm", "bo-tv": "bo-warm",
                             "ff-fixed": "nominal-best", "ilc-robust": "ilc-sweep", "ff-robust": "ilc-sweep"}
    from agents.ilc.sweep import NominalSweep

    sweep = NominalSweep((3.0, 3.5, 4.0), ((-0.2, -0.5), (-0.4, -0.4), (-0.3, 0.2)), (True, True, False),
                         (False,) * 3)  # the robust row starts at 3.5, the smallest e_rmse of those that met
    offline = {"weights": {"Q": [50.0] * 3, "R": [0.02] * 6}, "sensitivity": [[-1.0], [1.0], [0.0], [0.0]],
               "sweep": sweep.to_dict(), "repetitions": 3}
    expected = {  # name -> (class, what its configuration or weights say)
        "fixed-identity": (FixedWeightsTuner, {"Q": [1.0] * 3}),
        "fixed-nominal-best": (FixedWeightsTuner, {"Q": [50.0] * 3}),
        "fixed-robust": (FixedWeightsTuner, {"Q": [50.0] * 3}),
        "bo-offline": (FixedWeightsTuner, {"Q": [50.0] * 3}),
        "bo-offline-tied": (FixedWeightsTuner, {"Q": [50.0] * 3}),
        "bo-online": (BOTuner, {"param": "diag"}),
        "bo-online-tied": (BOTuner, {"param": "tied"}),
        "ilc": (ILCTuner, {"law": "paper", "monitor": False, "param": "tied", "initial_q": None}),
        "ilc-monitor": (ILCTuner, {"law": "paper", "monitor": True, "param": "tied"}),
        "ilc-monitor-ratio": (ILCTuner, {"law": "paper", "monitor": True, "param": "ratio"}),
        "ilc-monitor-warm": (ILCTuner, {"law": "paper", "monitor": True, "param": "tied", "initial_q": (50.0,) * 3}),
        "ilc-safe": (ILCTuner, {"law": "paper", "monitor": True, "safe": True, "param": "ratio",
                                "initial_q": (50.0,) * 3}),
        "ilc-robust": (ILCTuner, {"law": "robust", "monitor": True, "param": "ratio",
                                  "initial_q": (10.0 ** 1.75,) * 3, "initial_r": (10.0 ** -1.75,) * 6}),
        "bo-safe": (SafeBOTuner, {"structure": "tied"}),
        "bo-et": (ETBOTuner, {"structure": "tied"}),
        "bo-tv": (TVBOTuner, {"structure": "tied"}),
        "ff-fixed": (FeedforwardTuner, {"gain": 0.8}),
        "ff-robust": (FeedforwardTuner, {"gain": 0.8}),
    }
    # rl needs a trained model (test_rl_is_trained_...); the oracle is no tuner (tests/test_oracle.py)
    assert set(expected) == set(BUILTIN) - {"rl", "oracle"}
    with pytest.raises(ValueError, match="'oracle' is no tuner"):
        make_tuner("oracle")
    for name, (cls, facts) in expected.items():
        tuner = make_tuner(name, offline if name in NEEDS_OFFLINE else None)
        assert type(tuner) is cls and tuner.name == name
        for key, value in facts.items():
            if cls is FixedWeightsTuner:
                np.testing.assert_allclose(tuner.initial_weights()[key], value, rtol=1e-12)
            else:
                assert getattr(tuner.config, key) == value
    ff = make_tuner("ff-fixed", offline)  # the row of fixed-nominal-best, the learner beside it
    assert type(ff.base) is FixedWeightsTuner
    np.testing.assert_allclose(ff.base.initial_weights()["Q"], [50.0] * 3, rtol=1e-12)
    ff_robust = make_tuner("ff-robust", offline)  # the robust ILC law of ilc-robust, the learner beside it
    assert type(ff_robust.base) is ILCTuner and ff_robust.base.config == make_tuner("ilc-robust", offline).config
    for name in NEEDS_OFFLINE:
        with pytest.raises(ValueError, match=f"needs the offline result '{NEEDS_OFFLINE[name]}'"):
            make_tuner(name)
    with pytest.raises(ValueError, match="unknown tuner 'ilc-typo'"):
        make_tuner("ilc-typo")


def test_the_robust_laws_sweep_is_its_offline_work_counted_whether_run_or_cached(tmp_path, monkeypatch):
    from agents.benchmark import offline
    from agents.ilc import sweep as sweep_mod

    monkeypatch.setattr(sweep_mod, "sweep_dir", lambda: tmp_path)
    task = {"layers": 1, "edges": 1}
    ran = offline.ilc_sweep(task, grid=(0.0, 3.0))
    cached = offline.ilc_sweep(task, grid=(0.0, 3.0))  # found in the cache: no repetition runs, the same cost
    assert ran == cached and ran["repetitions"] == cached["repetitions"] == 2
    assert len(list(tmp_path.glob("sweep-*.json"))) == 1


def test_training_seeds_are_recorded_and_a_held_out_one_refused_among_them():
    from agents.benchmark.runner import benchmark_config

    kw: dict[str, Any] = {"tuners": ["fixed-identity"], "scenarios": ["nominal"], "episode_length": 2}
    assert benchmark_config(seeds=[1000, 1001], training=True, **kw)["training_seeds"] is True
    assert "training_seeds" not in benchmark_config(seeds=[0], **kw)  # a held-out run's run.json is as it was
    with pytest.raises(ValueError, match="training seeds are 1000 or more"):
        benchmark_config(seeds=[1000, 5], training=True, **kw)


def test_the_removed_job_names_are_gone():
    import agents.benchmark
    import winding_env.parallel

    for module in ("agents.tasks", "winding_env.parallel.tasks"):
        with pytest.raises(ModuleNotFoundError):
            importlib.import_module(module)
    for module, old in [(winding_env.parallel, "RepetitionTask"), (winding_env.parallel, "run_tasks"),
                        (agents.benchmark, "EpisodeTask"), (agents.benchmark.protocol, "EpisodeTask")]:
        assert not hasattr(module, old)
    assert not hasattr(agents.benchmark.protocol.EpisodeResult, "task")


def test_benchmark_end_to_end_with_a_plug_in_tuner(tmp_path):
    out = tmp_path / "bench"
    assert bench.main([*ARGV, "--agent", "test_benchmark:TinyTuner", "--out", str(out)]) == 0
    data = json.loads((out / "benchmark.json").read_text())
    episodes = data["episodes"]
    assert len(episodes) == 2 * 3 * 2  # scenarios x tuners x seeds
    for ep in episodes:
        assert len(ep["evaluations"]) == 4  # every repetition of the episode, the budget
        assert 0.0 <= ep["metrics"]["yield"] <= 1.0
        assert [ev["index"] for ev in ep["evaluations"]] == [1, 2, 3, 4]
    tiny = [ep for ep in episodes if ep["tuner"] == "test_benchmark:TinyTuner"]
    assert {ev["purpose"] for ep in tiny for ev in ep["evaluations"]} == {"initial", "update"}
    assert {ep["seed"] for ep in episodes} == {0, 1}
    assert (out / "episodes.csv").read_text().count("\n") == len(episodes) + 1
    assert (out / "repetitions.csv").read_text().count("\n") == 4 * len(episodes) + 1
    for s in ("nominal", "tension"):
        assert (out / f"benchmark_{s}.png").stat().st_size > 10_000
    marker = "\nyield (fraction of the repetitions meeting every target):\n\n"
    table, matrices = (out / "table.md").read_text().split(marker)
    assert table.count("\n") == 2 + 2 * 3 and "ilc-monitor" in table
    matrix, scrap = matrices.split("\nscrap (")
    scrap_lines = scrap.split("\n\n", 1)[1].strip().splitlines()
    assert scrap_lines[0] == "| tuner | nominal | tension | mean | offline reps |" and len(scrap_lines) == 2 + 3
    lines = matrix.strip().splitlines()
    assert lines[0] == "| tuner | nominal | tension | mean | offline reps |" and len(lines) == 2 + 3
    for line in lines[2:]:
        tuner, *cells = [c.strip() for c in line.strip("|").split("|")]
        per = [np.mean([ep["metrics"]["yield"] for ep in episodes if ep["tuner"] == tuner and ep["scenario"] == s])
               for s in ("nominal", "tension")]
        assert cells == [f"{per[0]:.2f}", f"{per[1]:.2f}", f"{np.mean(per):.2f}", "0"]
    with pytest.raises(SystemExit):  # the directory holds a run now: refused without --resume or --force
        bench.main([*ARGV, "--out", str(out)])


@pytest.mark.parametrize("bad", [["--seeds", "1000"], ["--seeds", "0", "0"], ["--tuners", "oracel"],
                                 ["--scenarios", "storm"], ["--agent", "os:path"], ["--agent", "nocolon"],
                                 ["--episode-length", "0"], ["--scheduler", "tcp://x:1"]])
def test_benchmark_flags_are_validated(bad, tmp_path, capsys):
    with pytest.raises(SystemExit) as err:
        bench.main([*ARGV, *bad, "--out", str(tmp_path / "x")])
    assert err.value.code == 2
    assert bad[0] in capsys.readouterr().err or "scheduler" in bad[0]


#: The runs that compare results, not figures (the end-to-end run above draws them).
NO_FIGURES = [*ARGV, "--no-figures"]


def test_benchmark_killed_with_sigkill_resumes_to_the_same_results(tmp_path, caplog, capsys):
    whole = tmp_path / "whole"
    assert bench.main([*NO_FIGURES, "--out", str(whole)]) == 0
    assert "no figures (agents.benchmark.report.figures_from" in capsys.readouterr().out
    assert list(whole.glob("*.png")) == [] and (whole / "table.md").is_file()
    run = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, str(ROOT / "scripts" / "benchmark.py"), *NO_FIGURES, "--out", str(run)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=os.environ.copy())
    try:
        start = time.monotonic()
        while time.monotonic() - start < 240:  # kill once two episodes have begun logging
            logs = list((run / "episodes").glob("*.jsonl")) if (run / "episodes").exists() else []
            if len(logs) >= 2 or proc.poll() is not None:
                break
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not (run / "benchmark.json").exists()  # it did not finish
    assert json.loads((run / "run.lock").read_text())["pid"] == proc.pid  # the killed run's lock is left
    assert bench.main([*NO_FIGURES, "--resume", str(run)]) == 0
    assert f"taking over the lock of PID {proc.pid}" in caplog.text and "is gone" in caplog.text  # stale: taken over
    assert not (run / "run.lock").exists()
    a, b = (json.loads((d / "benchmark.json").read_text()) for d in (whole, run))
    strip = [[{k: v for k, v in ev.items() if k != "timing"} for ev in ep["evaluations"]] for ep in a["episodes"]]
    assert strip == [[{k: v for k, v in ev.items() if k != "timing"} for ev in ep["evaluations"]]
                     for ep in b["episodes"]]
    assert [ep["metrics"] for ep in a["episodes"]] == [ep["metrics"] for ep in b["episodes"]]
    assert (whole / "table.md").read_text() == (run / "table.md").read_text()


def test_rl_is_trained_on_training_seeds_and_never_evaluated_on_one(tmp_path):
    from agents.benchmark.protocol import EpisodeJob, make_tuner, run_episode

    out = tmp_path / "rl"
    argv = ["--layers", "1", "--edges", "2", "--episode-length", "2", "--seeds", "0", "3", "--scenarios", "random",
            "--tuners", "rl", "--rl-budget", "8", "--executor", "serial", "--no-figures", "--out", str(out)]
    assert bench.main(argv) == 0
    data = json.loads((out / "benchmark.json").read_text())
    train = set(data["offline"]["rl"]["train_seeds"])
    assert min(train) >= 1000 and not train & {0, 3}  # offline seeds start where the held-out ones end
    episodes = data["episodes"]
    assert [ep["seed"] for ep in episodes] == [0, 3]
    assert all(ev["purpose"] in ("initial", "rl") for ep in episodes for ev in ep["evaluations"])
    assert all(len(ep["evaluations"]) == 3 for ep in episodes)  # the policy acts at every repetition
    tuner = make_tuner("rl", data["offline"]["rl"])
    assert set(tuner.train_seeds) == train
    job = EpisodeJob(tuner="rl", scenario="random", seed=min(train), env_kwargs={"layers": 1, "edges": 2},
                     budget=3, log_path=str(tmp_path / "cheat.jsonl"), offline=data["offline"]["rl"])
    with pytest.raises(ValueError, match="training seed"):
        run_episode(job)


class VictimTuner(TinyTuner):
    """TinyTuner whose first attempt, at its third repetition, writes its pid and waits to be killed."""

    def tell(self, action: np.ndarray, obs: np.ndarray, reward: float, info: dict[str, Any]) -> None:
        self.told = getattr(self, "told", 0) + 1
        marker = Path(os.environ["TW_VICTIM_DIR"]) / "victim.pid"
        if self.told == 3 and not info.get("replayed"):
            try:
                fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            except FileExistsError:
                return  # the retry: carry on
            os.write(fd, f"{os.getpid()}\n".encode())
            os.close(fd)
            time.sleep(120)  # SIGKILLed here


def test_an_episode_whose_worker_is_killed_is_retried_and_logged_once(tmp_path, monkeypatch):
    import threading

    from agents.benchmark.protocol import EpisodeJob, run_episode
    from agents.runs.log import RunLog
    from winding_env.parallel import make_executor, run_jobs

    monkeypatch.setenv("TW_VICTIM_DIR", str(tmp_path))
    env = {"layers": 1, "edges": 2}

    def jobs(d: Path) -> list[EpisodeJob]:
        return [EpisodeJob(tuner="test_benchmark:VictimTuner", scenario=s, seed=i, env_kwargs=env, budget=5,
                           log_path=str(d / f"{s}.jsonl")) for i, s in enumerate(("tension", "wear"))]

    (tmp_path / "victim.pid").write_text("0\n")  # no victim in the serial reference run
    with make_executor("serial") as ex:
        reference = run_jobs(ex, run_episode, jobs(tmp_path / "serial"))
    (tmp_path / "victim.pid").unlink()

    def kill() -> int:
        start = time.monotonic()
        while time.monotonic() - start < 120:
            marker = tmp_path / "victim.pid"
            if marker.exists() and marker.read_text().strip():
                pid = int(marker.read_text())
                os.kill(pid, signal.SIGKILL)
                return pid
            time.sleep(0.05)
        raise TimeoutError("the victim never started")

    killer = threading.Thread(target=kill, daemon=True)
    killer.start()
    with make_executor("process", workers=2) as ex:
        results = run_jobs(ex, run_episode, jobs(tmp_path / "pool"))
    killer.join(timeout=5)
    assert [[(e["purpose"], e["kpi"], e["e"]) for e in r.evaluations] for r in results] == \
        [[(e["purpose"], e["kpi"], e["e"]) for e in r.evaluations] for r in reference]
    for job in jobs(tmp_path / "pool"):
        logged = RunLog(job.log_path, job.header).evaluations()
        assert [r["index"] for r in logged] == [1, 2, 3, 4, 5]  # the killed attempt's records kept, none twice
    assert sum(r.replayed for r in results) >= 2  # the retry replayed what the killed attempt had logged


def test_an_unreachable_scheduler_fails_fast_with_one_message(tmp_path, capsys):
    start = time.monotonic()
    with pytest.raises(SystemExit) as err:
        bench.main([*ARGV[:-2], "--executor", "dask", "--scheduler", "tcp://127.0.0.1:9", "--out", str(tmp_path / "x")])
    assert err.value.code == 2 and time.monotonic() - start < 30
    assert "tcp://127.0.0.1:9" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()  # nothing written before the executor is up
