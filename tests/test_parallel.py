"""Independent repetitions on any executor: same results as serial, killed workers survived, clear failures."""

from __future__ import annotations

import functools
import logging
import os
import signal
import socket
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import pytest

from winding_env.kpi import WALL_CLOCK_KPIS
from winding_env.parallel import (
    RepetitionJob,
    RepetitionResult,
    SerialExecutor,
    WorkerLostError,
    clear_env_cache,
    make_executor,
    run_jobs,
    run_repetition_job,
)
from winding_env.parallel.jobs import warm_env_count

SHORT = {"layers": 1, "edges": 2, "wall_clock_kpis": False}
WEIGHTS = [((30.0,) * 3, (1e-2,) * 6), ((100.0,) * 3, (1e-2,) * 6), ((300.0,) * 3, (1e-3,) * 6),
           ((1.0,) * 3, (1.0,) * 6)]
JOBS = [RepetitionJob(SHORT, q, r, seed=i) for i, (q, r) in enumerate(WEIGHTS)]
VICTIM = 1  # seed of the task whose worker is killed


# ---------------------------------------------------------------- helpers sent to workers
# Module-level, so that spawned workers import them: pytest puts tests/ on sys.path, and spawned
# processes (the pool's and dask's) start with their parent's sys.path.

def hang_once(marker_dir: str, job: RepetitionJob) -> RepetitionResult:
    """The victim's first attempt writes its pid and waits to be killed; every other run is normal."""
    if job.seed == VICTIM:
        try:
            fd = os.open(Path(marker_dir) / "victim.pid", os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            pass
        else:
            os.write(fd, f"{os.getpid()}\n".encode())
            os.close(fd)
            time.sleep(120)  # SIGKILLed here
    return run_repetition_job(job)


def _kill_victim(marker: Path, timeout: float = 120.0) -> int:
    deadline = time.monotonic() + timeout
    while not (marker.exists() and marker.read_text().endswith("\n")):
        if time.monotonic() > deadline:
            raise TimeoutError("the victim task never started")
        time.sleep(0.02)
    pid = int(marker.read_text())
    os.kill(pid, signal.SIGKILL)
    return pid


# ---------------------------------------------------------------- fixtures

@pytest.fixture(scope="module")
def serial_results() -> list[RepetitionResult]:
    with SerialExecutor() as executor:
        return run_jobs(executor, run_repetition_job, JOBS)


@pytest.fixture(scope="module")
def dask_executor():
    pytest.importorskip("distributed")
    with make_executor("dask", workers=2) as executor:
        yield executor


@pytest.fixture
def executor_of(request):
    """``factory(kind)``: a fresh 2-worker process pool, or the module's dask cluster."""
    opened = []

    def factory(kind: str):
        if kind == "dask":
            return request.getfixturevalue("dask_executor")
        opened.append(make_executor(kind, workers=2))
        return opened[-1]

    yield factory
    for ex in opened:
        ex.shutdown()


def _pid(worker: str) -> int:
    """The pid in a worker name ``host/pid`` or ``host/pid (dask address)``."""
    return int(worker.split()[0].rsplit("/", 1)[1])


def _assert_same_as_serial(results, serial_results):
    assert results == serial_results  # obs, reward and info, bit for bit (RepetitionResult.__eq__)
    for result, (q, r) in zip(results, WEIGHTS, strict=True):
        assert result.info["weights"] == {"Q": list(q), "R": list(r)}  # input order
        assert not set(result.info["kpi"]) & WALL_CLOCK_KPIS
        assert "trajectory" not in result.info


# ---------------------------------------------------------------- tests

def test_serial_runs_inline_and_reuses_one_env_per_configuration(serial_results):
    assert len({r.info["kpi"]["rmse_mm"] for r in serial_results}) == len(JOBS)  # the jobs differ
    assert all(_pid(r.worker) == os.getpid() for r in serial_results)
    clear_env_cache()
    with SerialExecutor() as executor:
        again = run_jobs(executor, run_repetition_job, [*reversed(JOBS), JOBS[0]])
        assert warm_env_count() == 1
        with_trajectory = executor.submit(run_repetition_job, RepetitionJob(SHORT, *WEIGHTS[0], trajectory=True))
        assert "trajectory" in with_trajectory.result().info
    assert warm_env_count() == 0  # shutdown closed it
    assert again == [*reversed(serial_results), serial_results[0]]  # independent of what ran before
    assert serial_results[0].reward == pytest.approx(sum(serial_results[0].info["reward_terms"].values()))


@pytest.mark.parametrize("kind", ["process", "dask"])
def test_executors_give_the_serial_results_in_input_order(kind, executor_of, serial_results):
    executor = executor_of(kind)
    delivered: list[int] = []
    results = run_jobs(executor, run_repetition_job, JOBS, on_result=lambda i, _: delivered.append(i))
    _assert_same_as_serial(results, serial_results)
    assert delivered == list(range(len(JOBS)))
    assert os.getpid() not in {_pid(r.worker) for r in results}  # ran in worker processes


@pytest.mark.parametrize("kind", ["process", "dask"])
def test_a_worker_killed_mid_task_is_survived(kind, executor_of, serial_results, tmp_path, caplog):
    executor = executor_of(kind)
    delivered: list[int] = []
    with ThreadPoolExecutor(1) as killer_thread, caplog.at_level(logging.WARNING, "winding_env.parallel"):
        killer = killer_thread.submit(_kill_victim, tmp_path / "victim.pid")
        results = run_jobs(executor, functools.partial(hang_once, str(tmp_path)), JOBS,
                            on_result=lambda i, _: delivered.append(i))
        killed = killer.result(timeout=10)
    _assert_same_as_serial(results, serial_results)
    assert delivered == list(range(len(JOBS)))  # each result delivered once
    assert _pid(results[VICTIM].worker) != killed  # it ran again, elsewhere
    if kind == "process":
        assert executor.restarts == 1
        assert "lost its worker" in caplog.text


def test_worker_losses_cost_retries_and_task_errors_are_not_retried():
    calls: list[int] = []

    def flaky(losses: int, x: int) -> int:
        calls.append(x)
        if calls.count(x) <= losses:
            raise BrokenProcessPool("a worker died")
        return x * x

    with SerialExecutor() as executor:
        assert run_jobs(executor, functools.partial(flaky, 2), range(3), retries=2) == [0, 1, 4]
        assert sorted(calls) == [0, 0, 0, 1, 1, 1, 2, 2, 2]
        calls.clear()
        with pytest.raises(WorkerLostError, match="item 0 of 3 lost its worker 2 times"):
            run_jobs(executor, functools.partial(flaky, 2), range(3), retries=1)
        with pytest.raises(ValueError, match="action|Q|weights") as err:
            run_jobs(executor, run_repetition_job, [JOBS[0], RepetitionJob(SHORT, (1.0, 1.0), (1.0,) * 6)])
        assert "raised by item 1 of 2" in "".join(err.value.__notes__)


def test_a_cold_disk_cache_is_reported_once_naming_the_worker(monkeypatch, tmp_path, caplog):
    monkeypatch.setenv("TETRAWINDING_CACHE", str(tmp_path))
    clear_env_cache()
    with caplog.at_level(logging.INFO, "winding_env.parallel"), SerialExecutor() as executor:
        run_jobs(executor, run_repetition_job, JOBS[:2])
        cold = [r for r in caplog.records if "cold disk cache" in r.getMessage()]
        assert len(cold) == 1 and cold[0].levelno == logging.WARNING
        assert "planned the reference" in cold[0].getMessage()
        assert f"{socket.gethostname()}/{os.getpid()}" in cold[0].getMessage()
        clear_env_cache()
        caplog.clear()
        run_jobs(executor, run_repetition_job, JOBS[:1])  # a new env, the disk cache now warm
        assert "cold disk cache" not in caplog.text and "built the env" in caplog.text


def test_an_unreachable_scheduler_fails_fast_naming_it():
    pytest.importorskip("distributed")
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        address = f"tcp://127.0.0.1:{sock.getsockname()[1]}"  # nothing listens there once closed
    start = time.monotonic()
    with pytest.raises(ConnectionError, match=f"dask scheduler at {address} within 1 s"):
        make_executor("dask", scheduler=address, timeout=1.0)
    assert time.monotonic() - start < 10.0


def test_a_missing_dask_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    with pytest.raises(ImportError, match=r"pip install 'tetrawinding\[distributed\]'"):
        make_executor("dask", workers=1)


def test_bad_arguments_raise_value_errors_naming_them():
    with pytest.raises(ValueError, match="kind must be one of"):
        make_executor("threads")
    for kind in ("serial", "process", "dask"):
        with pytest.raises(ValueError, match="workers must be an integer >= 1"):
            make_executor(kind, workers=0)
    with pytest.raises(ValueError, match="scheduler is only for kind='dask'"):
        make_executor("process", scheduler="tcp://127.0.0.1:8786")
    with pytest.raises(ValueError, match="timeout must be > 0"):
        make_executor("dask", scheduler="tcp://127.0.0.1:8786", timeout=0)
    with SerialExecutor() as executor, pytest.raises(ValueError, match="retries must be >= 0"):
        run_jobs(executor, abs, [1], retries=-1)
    with pytest.raises(ValueError, match="seed must be None or an integer >= 0"):
        RepetitionJob(SHORT, *WEIGHTS[0], seed=-1)


_ORPHAN_SCRIPT = """
import os, sys, time
from winding_env.parallel.executors import ProcessExecutor

if __name__ == "__main__":
    pool = ProcessExecutor(1)
    worker = pool.submit(os.getpid).result()
    pool.submit(time.sleep, 120)
    print(worker, flush=True)
    time.sleep(120)
"""


def _running(pid: int) -> bool:
    """True while ``pid`` is a live process (a zombie is not: it no longer computes)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads process states from /proc")
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_pool_workers_end_when_the_process_that_started_them_is_killed(sig, tmp_path):
    import subprocess

    script = tmp_path / "orphan_parent.py"
    script.write_text(_ORPHAN_SCRIPT)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).resolve().parents[1]),
                                                        os.environ.get("PYTHONPATH", "")])}
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert parent.stdout is not None
        worker = int(parent.stdout.readline())
        assert _running(worker)  # busy in its two-minute task
        parent.send_signal(sig)
        parent.wait(timeout=30)
        deadline = time.monotonic() + 15.0
        while _running(worker) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not _running(worker), f"worker {worker} still runs after its parent got signal {sig}"
    finally:
        parent.kill()
