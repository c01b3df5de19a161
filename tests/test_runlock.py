"""One writer per run directory: a live run refuses a second writer, a dead one's lock is taken over, a doubled log is
named for what it is and repaired."""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from script_loader import load_script as _script

from agents.cli import repair
from agents.runs.lock import LOCK_NAME, RunDirBusy, RunLock, hold_log, hold_run_dir
from agents.runs.log import RunLog, RunLogDamaged, repair_run, scan_log

ROOT = Path(__file__).resolve().parents[1]
MISLEADING = "the code or the configuration changed"


def _forge(path: Path, **fields: Any) -> None:
    """A lock file as another holder would leave it (host, pid, ... overridden by ``fields``)."""
    lock = RunLock(path, "forged")
    record = {**json.loads(lock._record()), **fields}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record))


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


# ---------------------------------------------------------------------------------------------- the lock
def test_a_live_holder_refuses_a_second_process_naming_itself(tmp_path):
    run = tmp_path / "run"
    with hold_run_dir(run, "first"):
        lock = run / LOCK_NAME
        assert json.loads(lock.read_text())["pid"] == os.getpid()
        code = (f"import sys; from agents.runs.lock import hold_run_dir\n"
                f"with hold_run_dir({str(run)!r}, 'second', on_busy=sys.exit): print('got it')")
        other = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
        assert other.returncode == 1 and "got it" not in other.stdout
        assert f"PID {os.getpid()} on host " in other.stderr and "started " in other.stderr
        assert "(first: " in other.stderr and "--resume" in other.stderr  # what it runs, and what to do
        with pytest.raises(RunDirBusy), hold_run_dir(run, "again"):  # this process again: still a second writer
            pass
        assert sorted(p.name for p in run.iterdir()) == [LOCK_NAME]  # the refused ones left nothing
    assert not run.exists()  # released; the directory the run created and left empty is gone


def test_a_lock_whose_process_died_is_taken_over_with_a_warning(tmp_path, caplog):
    run = tmp_path / "run"
    code = (f"import os, signal; from agents.runs.lock import hold_run_dir\n"
            f"with hold_run_dir({str(run)!r}, 'victim'): os.kill(os.getpid(), signal.SIGKILL)")
    victim = subprocess.run([sys.executable, "-c", code], timeout=120)
    assert victim.returncode == -signal.SIGKILL
    left = json.loads((run / LOCK_NAME).read_text())
    with hold_run_dir(run, "next") as lock:
        assert json.loads((run / LOCK_NAME).read_text())["token"] == lock.token
    assert f"its process {left['pid']} is gone" in caplog.text and "taking over" in caplog.text
    _forge(run / LOCK_NAME, pid=os.getpid(), pid_start="1")  # a reused PID: the same number, another process
    with hold_run_dir(run, "next"):
        pass


def test_another_hosts_lock_is_stale_only_once_its_heartbeat_stops(tmp_path, caplog):
    lock = tmp_path / LOCK_NAME
    _forge(lock, host="elsewhere", pid=1)
    with pytest.raises(RunDirBusy, match="PID 1 on host elsewhere"), hold_run_dir(tmp_path, "mine", stale_after_s=30):
        pass
    old = time.time() - 45
    os.utime(lock, (old, old))
    with hold_run_dir(tmp_path, "mine", stale_after_s=30):
        pass
    assert "no heartbeat for 4" in caplog.text


def test_the_heartbeat_keeps_a_lock_fresh_and_a_lost_lock_is_noticed(tmp_path):
    path = tmp_path / LOCK_NAME
    lock = RunLock(path, "holder", heartbeat_s=0.1, stale_after_s=0.6, stop_on_loss=False)
    lock.acquire()
    record = json.loads(path.read_text())
    path.write_text(json.dumps({**record, "host": "elsewhere"}))  # as seen from another host
    time.sleep(1.0)  # past stale_after_s: only the heartbeat keeps it fresh
    with pytest.raises(RunDirBusy):
        RunLock(path, "other", heartbeat_s=0.1, stale_after_s=0.6).acquire()
    path.unlink()  # someone removes a live run's lock file: it is put back
    time.sleep(0.4)
    assert json.loads(path.read_text())["token"] == lock.token and not lock.lost
    path.write_text(json.dumps({**record, "token": "f" * 32}))  # taken over while this holder was paused
    time.sleep(0.4)
    assert lock.lost
    lock.release()
    assert json.loads(path.read_text())["token"] == "f" * 32  # the new holder's lock is left alone


def _racer(path: str, start: Any, done: Any, results: Any) -> None:
    lock = RunLock(path, "racer", stop_on_loss=False)
    start.wait()
    try:
        lock.acquire()
    except RunDirBusy:
        results.put("refused")
        return
    results.put("won")
    done.wait(60)  # hold until every racer has answered
    lock.release()


@pytest.mark.parametrize("stale", ["dead pid", "no heartbeat"])
def test_processes_taking_over_one_stale_lock_cannot_both_win(tmp_path, stale):
    ctx = mp.get_context("fork")
    n = 6
    for round_ in range(4):
        path = tmp_path / f"{round_}.lock"
        if stale == "dead pid":
            _forge(path, pid=_dead_pid())
        else:
            _forge(path, host="elsewhere")
            os.utime(path, (time.time() - 3600, time.time() - 3600))
        start, done, results = ctx.Barrier(n), ctx.Event(), ctx.Queue()
        procs = [ctx.Process(target=_racer, args=(str(path), start, done, results)) for _ in range(n)]
        for p in procs:
            p.start()
        answers = sorted(results.get(timeout=60) for _ in range(n))
        done.set()
        for p in procs:
            p.join(30)
        assert answers == ["refused"] * (n - 1) + ["won"], answers
        assert not path.exists() and not list(tmp_path.glob("*takeover*")) and not list(tmp_path.glob(".*"))


def test_a_log_lock_waits_for_its_live_holder(tmp_path):
    log = tmp_path / "episode.jsonl"
    held = threading.Event()

    def hold() -> None:
        with hold_log(log, "first worker"):
            held.set()
            time.sleep(1.0)

    first = threading.Thread(target=hold)
    first.start()
    held.wait(10)
    with pytest.raises(RunDirBusy, match="the log is held by"):
        hold_log(log, "impatient", wait=0.0).acquire()
    t0 = time.monotonic()
    with hold_log(log, "retry"):
        waited = time.monotonic() - t0
    first.join()
    assert 0.5 < waited < 5.0


# ---------------------------------------------------------------------------------------------- damaged logs
def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines()


def test_a_doubled_log_is_named_damaged_and_repaired_to_its_first_copies(tmp_path, capsys):
    run = tmp_path / "run"
    path = run / "logs" / "x.jsonl"
    log = RunLog(path, {"seed": 1})
    for i in (1, 2, 3):
        log.append({"type": "evaluation", "index": i, "copy": "first"})
    head, e1, e2, e3 = _lines(path)
    second = [ln.replace('"first"', '"second"') for ln in (e1, e2, e3)]
    # two writers: the same evaluations twice, a second header, a line torn by the other's write
    path.write_text("\n".join([head, e1, second[0], e2, head, second[1], '{"type": "evalu', e3, second[2]]) + "\n")
    with pytest.raises(RunLogDamaged) as err:
        RunLog(path, {"seed": 1})
    message = str(err.value)
    assert str(path) in message and MISLEADING not in message
    for what in ("line 3: evaluation 1 again (first on line 2)", "line 5: a second header", "line 6: evaluation 2 "
                 "again (first on line 4)", "line 7: a torn record", "line 9: evaluation 3 again (first on line 8)"):
        assert what in message
    assert "python -m agents.cli.repair" in message
    damaged = path.read_bytes()
    assert repair.main([str(run)]) == 0
    assert "repaired, 3 records kept, 5 lines dropped" in capsys.readouterr().out
    assert [(r["index"], r["copy"]) for r in RunLog(path, {"seed": 1}).evaluations()] == \
        [(1, "first"), (2, "first"), (3, "first")]
    aside = list(path.parent.glob("x.jsonl.damaged-*"))
    assert len(aside) == 1 and aside[0].read_bytes() == damaged  # kept beside it
    repaired = path.read_bytes()
    assert [r.aside for r in repair_run(path)] == [None] and path.read_bytes() == repaired  # intact: untouched


def test_an_evaluation_out_of_order_is_damage_and_the_repair_keeps_what_precedes_it(tmp_path):
    path = tmp_path / "x.jsonl"
    log = RunLog(path, {"seed": 1})
    for i in (1, 3, 4):
        log.append({"type": "evaluation", "index": i})
    scan = scan_log(path)
    assert scan.problems == [(3, "evaluation 3 out of order (expected 2)"), (4, "evaluation 4 out of order "
                                                                                "(expected 2)")]
    with pytest.raises(RunLogDamaged, match="line 3: evaluation 3 out of order"):
        RunLog(path, {"seed": 1})
    repair_run(path)
    assert [r["index"] for r in RunLog(path, {"seed": 1}).evaluations()] == [1]


def test_the_repair_refuses_a_live_run(tmp_path, capsys):
    run = tmp_path / "run"
    RunLog(run / "x.jsonl", {"seed": 1})
    with hold_run_dir(run, "live"):
        for target in (run, run / "x.jsonl"):
            with pytest.raises(SystemExit) as err:
                repair.main([str(target)])
            assert err.value.code == 2 and "is in use" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------- the scripts
SHORT = ["--layers", "1", "--edges", "2"]
ARGV = {
    "tune": ["--agent", "bo", "--param", "tied", "--n-initial-points", "2", *SHORT, "--budget", "6", "--seed", "3"],
    "benchmark": [*SHORT, "--episode-length", "3", "--seeds", "0", "--scenarios", "nominal", "--tuners",
                  "fixed-identity", "ilc-monitor", "--no-figures", "--executor", "serial"],
}


def _evaluations(run: Path) -> list[tuple[str, list[int]]]:
    """(log, evaluation indices) of every run log under ``run``."""
    return [(str(p.relative_to(run)), [r["index"] for r in RunLog(p, scan_log(p).header).evaluations()])
            for p in sorted(run.rglob("*.jsonl"))]


def _results(script: str, run: Path) -> Any:
    """The run's results, wall-clock figures aside."""
    def strip(evs: list[dict[str, Any]]) -> list[dict[str, Any]]:
        return [{k: v for k, v in ev.items() if k != "timing"} for ev in evs]

    if script == "tune":
        return strip(json.loads((run / "result.json").read_text())["evaluations"])
    return [strip(ep["evaluations"]) for ep in json.loads((run / "benchmark.json").read_text())["episodes"]]


def _snapshot(run: Path) -> dict[str, bytes]:
    return {str(p.relative_to(run)): p.read_bytes() for p in sorted(run.rglob("*")) if p.is_file()}


def _start(script: str, argv: list[str], run: Path) -> subprocess.Popen:
    """The script in a process of its own, once it has logged an evaluation."""
    proc = subprocess.Popen([sys.executable, str(ROOT / "scripts" / f"{script}.py"), *argv, "--out", str(run)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=os.environ.copy())
    start = time.monotonic()
    while time.monotonic() - start < 300:
        logs = [p for p in run.rglob("*.jsonl")] if run.exists() else []
        if any('"evaluation"' in p.read_text() for p in logs):
            return proc
        if proc.poll() is not None:
            raise AssertionError(f"{script} ended before its first evaluation: {proc.stderr.read()}")  # type: ignore
        time.sleep(0.05)
    proc.kill()
    raise AssertionError(f"{script} logged no evaluation in 300 s")


@pytest.mark.parametrize("script", ["tune", "benchmark"])
def test_a_live_run_refuses_a_concurrent_resume_and_its_logs_stay_intact(tmp_path, script, capsys):
    mod = _script(script)
    mod.main([*ARGV[script], "--out", str(tmp_path / "whole")])
    run = tmp_path / "live"
    proc = _start(script, ARGV[script], run)
    try:
        proc.send_signal(signal.SIGSTOP)  # hold the live run still while the second process tries
        before = _snapshot(run)
        with pytest.raises(SystemExit) as err:
            mod.main([*ARGV[script], "--resume", str(run)])
        assert err.value.code == 2
        message = capsys.readouterr().err
        assert f"{run} is in use" in message and f"PID {proc.pid} on host " in message
        assert _snapshot(run) == before  # the second process changed no byte
        proc.send_signal(signal.SIGCONT)
        assert proc.wait(timeout=600) == 0, proc.stderr.read()  # type: ignore[union-attr]
    finally:
        proc.kill()
    assert _results(script, run) == _results(script, tmp_path / "whole")
    assert _evaluations(run) == _evaluations(tmp_path / "whole")  # every evaluation once, in order
    assert not (run / LOCK_NAME).exists()


def test_a_doubled_benchmark_log_is_refused_as_damaged_repaired_and_resumed_to_the_same_results(tmp_path, capsys):
    bench = _script("benchmark")
    whole = tmp_path / "whole"
    assert bench.main([*ARGV["benchmark"], "--out", str(whole)]) == 0
    run = tmp_path / "doubled"
    assert bench.main([*ARGV["benchmark"], "--out", str(run)]) == 0
    (run / "benchmark.json").unlink()
    # a doubled log: two processes ran the same episode, every evaluation twice (1, 1, 2, 2); cut after 2
    log = run / "episodes" / "ilc-monitor__nominal__s0.jsonl"
    head, *evs = _lines(log)
    log.write_text("\n".join([head, evs[0], evs[0], evs[1], evs[1]]) + "\n")
    with pytest.raises(SystemExit) as err:
        bench.main([*ARGV["benchmark"], "--resume", str(run)])
    message = capsys.readouterr().err
    assert err.value.code == 2 and f"{log} is a damaged run log" in message and MISLEADING not in message
    assert "line 3: evaluation 1 again (first on line 2)" in message and "line 5: evaluation 2 again" in message
    assert repair.main([str(run)]) == 0
    assert bench.main([*ARGV["benchmark"], "--resume", str(run)]) == 0
    assert _results("benchmark", run) == _results("benchmark", whole)
    assert _evaluations(run) == _evaluations(whole)


def test_two_dask_clients_on_one_directory_the_second_is_refused(tmp_path, capsys):
    distributed = pytest.importorskip("distributed")
    argv = [*ARGV["benchmark"][:-2], "--executor", "dask"]
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        address = cluster.scheduler_address
        run = tmp_path / "shared"
        first = _start("benchmark", [*argv, "--scheduler", address], run)
        try:
            with pytest.raises(SystemExit) as err:  # a second client of the same cluster, on the same directory
                _script("benchmark").main([*argv, "--scheduler", address, "--resume", str(run)])
            assert err.value.code == 2
            assert f"PID {first.pid} on host " in capsys.readouterr().err
            assert first.wait(timeout=600) == 0, first.stderr.read()  # type: ignore[union-attr]
        finally:
            first.kill()
    data = json.loads((run / "benchmark.json").read_text())
    assert [len(ep["evaluations"]) for ep in data["episodes"]] == [4, 4]
    assert _evaluations(run) == [(f"episodes/{t}__nominal__s0.jsonl", [1, 2, 3, 4])
                                 for t in ("fixed-identity", "ilc-monitor")]
