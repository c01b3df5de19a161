"""The disk caches cannot hurt: concurrent builders, truncated files, unwritable directories, stale artefacts.

Concurrency is tested with real processes (``spawn``, as the parallel helpers use); the workers below are
module-level so that the spawned interpreters can import them.
"""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
import os
import shutil
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import pytest

from winding_env.cache_paths import CACHE_ENV_VAR, exclusive_lock, usable_dir
from winding_env.nmpc import codegen as nmpc_codegen
from winding_env.planner import PlannerConfig, plan_with_report
from winding_env.planner import cache as plan_cache
from winding_env.reference import TaskConfig

TASK = TaskConfig(layers=1, edges=1)  # 91 samples, planned in about 1.3 s
ARRAYS = ("t", "p", "q", "u", "waypoints", "waypoint_samples")
FUNCTION = "tw_test_cache"
X = [0.3, -1.0]
TIMEOUT = 300.0  # s: generous, the machine is shared


# ----------------------------------------------------------------------------- helpers and workers


def _tiny_build(calls: list[int], delay: float = 0.0):
    def build():
        calls.append(1)
        time.sleep(delay)
        x = ca.SX.sym("x", 2)
        return [ca.Function(FUNCTION, [x], [ca.sin(x) * 2.0])]

    return build


def _tiny(calls: list[int], tag: str, delay: float = 0.0) -> ca.Function:
    fingerprint = nmpc_codegen.source_fingerprint(f"cache test function {tag}")
    return nmpc_codegen.compiled_function(_tiny_build(calls, delay), [FUNCTION], "tiny", fingerprint)[FUNCTION]


def _plan_worker(cache_dir: str, barrier: Any, results: Any) -> None:
    barrier.wait(TIMEOUT)
    ref, report = plan_with_report(TASK, cache_dir=cache_dir)
    results.put((report.from_cache, {name: np.asarray(getattr(ref, name)) for name in ARRAYS}))


def _compile_worker(root: str, tag: str, barrier: Any, results: Any) -> None:
    os.environ[CACHE_ENV_VAR] = root
    calls: list[int] = []
    barrier.wait(TIMEOUT)
    f = _tiny(calls, tag, delay=1.0)  # a slow build, so that the two processes overlap
    results.put((len(calls), np.asarray(f(X)).ravel()))


def _hold_lock(path: str, locked: Any, release: Any) -> None:
    with exclusive_lock(Path(path)) as held:
        assert held
        locked.set()
        release.wait(TIMEOUT)


def _run_together(target: Any, args: list[tuple[Any, ...]]) -> list[Any]:
    """Run ``target(*a, barrier, results)`` in one spawned process per ``a``, released at once; their results."""
    ctx = mp.get_context("spawn")
    barrier, results = ctx.Barrier(len(args)), ctx.Queue()
    procs = [ctx.Process(target=target, args=(*a, barrier, results)) for a in args]
    for p in procs:
        p.start()
    try:
        out = [results.get(timeout=TIMEOUT) for _ in procs]
    finally:
        for p in procs:
            p.join(TIMEOUT)
    assert all(p.exitcode == 0 for p in procs)
    return out


@pytest.fixture()
def fresh_memo():
    nmpc_codegen.clear_memo()
    yield
    nmpc_codegen.clear_memo()


# ----------------------------------------------------------------------------- 1. concurrent builders


def test_two_processes_asking_for_the_same_plan_plan_it_once(tmp_path):
    out = _run_together(_plan_worker, [(str(tmp_path),), (str(tmp_path),)])
    assert sorted(from_cache for from_cache, _ in out) == [False, True]  # one planned, the other waited
    (_, a), (_, b) = out
    for name in ARRAYS:
        np.testing.assert_array_equal(a[name], b[name])
    assert plan_with_report(TASK, cache_dir=tmp_path)[1].from_cache  # the entry is valid


def test_two_processes_asking_for_the_same_artefact_compile_it_once(tmp_path, fresh_memo, monkeypatch):
    out = _run_together(_compile_worker, [(str(tmp_path), "concurrent"), (str(tmp_path), "concurrent")])
    assert sorted(n_builds for n_builds, _ in out) == [0, 1]
    for _, value in out:
        np.testing.assert_allclose(value, 2 * np.sin(X))
    monkeypatch.setenv(CACHE_ENV_VAR, str(tmp_path))
    calls: list[int] = []
    _tiny(calls, "concurrent")
    assert calls == []  # valid on disk: loaded, not rebuilt


# ----------------------------------------------------------------------------- 2. truncated files


@pytest.fixture(scope="module")
def planned_once(tmp_path_factory):
    """TASK planned once into a directory of its own: its reference and its entry's files."""
    directory = tmp_path_factory.mktemp("planned_once")
    ref, report = plan_with_report(TASK, cache_dir=directory)
    assert not report.from_cache
    return ref, plan_cache.entry_paths(directory, plan_cache.cache_key(TASK, PlannerConfig()))


@pytest.fixture()
def planned_entry(tmp_path, planned_once):
    """A cache directory holding a valid entry of TASK (a copy of the files its planning wrote)."""
    ref, paths = planned_once
    for path in paths:
        shutil.copyfile(path, tmp_path / path.name)
    npz, manifest = plan_cache.entry_paths(tmp_path, plan_cache.cache_key(TASK, PlannerConfig()))
    return tmp_path, ref, npz, manifest


@pytest.mark.parametrize(("part", "needle"), [("npz", "does not match its manifest"), ("manifest", "unreadable")])
def test_a_truncated_planner_file_is_detected_and_rebuilt(planned_entry, caplog, part, needle):
    directory, ref, npz, manifest = planned_entry
    path = npz if part == "npz" else manifest
    data = path.read_bytes()
    with path.open("r+b") as fh:  # truncate in place, as an interrupted copy would leave it
        fh.truncate(len(data) // 2)
    with caplog.at_level(logging.WARNING, logger="winding_env.planner.cache"):
        ref2, report2 = plan_with_report(TASK, cache_dir=directory)
    assert not report2.from_cache and needle in caplog.text
    for name in ARRAYS:
        np.testing.assert_allclose(getattr(ref2, name), getattr(ref, name), atol=1e-9)
    json.loads(manifest.read_text())  # rewritten whole
    assert plan_with_report(TASK, cache_dir=directory)[1].from_cache


def _built_elsewhere(tmp_path: Path, tag: str) -> Path:
    """Build the artefact in another process, so that this one has not mapped it and may alter it in place."""
    _run_together(_compile_worker, [(str(tmp_path), tag)])
    (lib,) = (tmp_path / "nmpc").glob("tiny_*.so")
    return lib


def _rebuilt(tmp_path: Path, lib: Path, tag: str, monkeypatch, caplog, needle: str) -> None:
    size = lib.stat().st_size
    monkeypatch.setenv(CACHE_ENV_VAR, str(tmp_path))
    calls: list[int] = []
    with caplog.at_level(logging.WARNING, logger="winding_env.nmpc.codegen"):
        f = _tiny(calls, tag)
    assert calls == [1] and needle in caplog.text
    np.testing.assert_allclose(np.asarray(f(X)).ravel(), 2 * np.sin(X))
    assert lib.stat().st_size != size and nmpc_codegen._artefact_ok(lib)


def test_a_truncated_shared_object_is_detected_and_rebuilt(tmp_path, fresh_memo, monkeypatch, caplog):
    lib = _built_elsewhere(tmp_path, "truncated")
    size = lib.stat().st_size
    with lib.open("r+b") as fh:  # in place, as an interrupted copy would leave it
        fh.truncate(size // 2)
    # The sidecar's digest catches it before dlopen, which can kill the process (SIGBUS) on a truncated ELF.
    _rebuilt(tmp_path, lib, "truncated", monkeypatch, caplog, "corrupted")
    assert lib.stat().st_size == size


def test_a_shared_object_that_fails_to_load_is_rebuilt(tmp_path, fresh_memo, monkeypatch, caplog):
    lib = _built_elsewhere(tmp_path, "unloadable")
    lib.write_bytes(b"not a shared object")
    lib.with_suffix(".sha256").write_text(nmpc_codegen._sha256(lib) + "\n")  # only loading it can tell
    _rebuilt(tmp_path, lib, "unloadable", monkeypatch, caplog, "failed to load")


# ----------------------------------------------------------------------------- 3. unwritable directories


@pytest.fixture()
def private_tmp(tmp_path, monkeypatch):
    """This test's own system temporary directory (where the fallback goes) and a regular file to block paths."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    blocker = tmp_path / "a-regular-file"
    blocker.write_text("not a directory")
    return tmp, blocker


def _warnings(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]


def test_an_unwritable_planner_cache_falls_back_to_a_temporary_directory_with_one_warning(private_tmp, caplog):
    tmp, blocker = private_tmp
    with caplog.at_level(logging.WARNING):
        ref1, report1 = plan_with_report(TASK, cache_dir=blocker / "planner")  # mkdir: NotADirectoryError
        ref2, report2 = plan_with_report(TASK, cache_dir=blocker / "planner")
    warnings = _warnings(caplog)
    assert len(warnings) == 1 and "not writable" in warnings[0], warnings
    assert not report1.from_cache and report2.from_cache
    np.testing.assert_array_equal(ref1.q, ref2.q)
    fallback = tmp / f"tetrawinding-{os.getuid()}" / "planner"
    npz, manifest = plan_cache.entry_paths(fallback, plan_cache.cache_key(TASK, PlannerConfig()))
    assert npz.is_file() and manifest.is_file()


def test_an_unwritable_compiled_cache_falls_back_to_a_temporary_directory_with_one_warning(
    private_tmp, monkeypatch, fresh_memo, caplog
):
    tmp, blocker = private_tmp
    monkeypatch.setenv(CACHE_ENV_VAR, str(blocker / "root"))
    calls: list[int] = []
    with caplog.at_level(logging.WARNING):
        f = _tiny(calls, "unwritable")
        nmpc_codegen.clear_memo()
        _tiny(calls, "unwritable")
    warnings = _warnings(caplog)
    assert len(warnings) == 1 and "not writable" in warnings[0], warnings
    assert calls == [1]  # the second process-level request loaded the fallback's artefact
    np.testing.assert_allclose(np.asarray(f(X)).ravel(), 2 * np.sin(X))
    assert len(list((tmp / f"tetrawinding-{os.getuid()}" / "nmpc").glob("tiny_*.so"))) == 1


def test_the_fallback_is_not_a_directory_planted_by_someone_else(private_tmp):
    tmp, blocker = private_tmp
    elsewhere = tmp / "planted"
    elsewhere.mkdir()
    (tmp / f"tetrawinding-{os.getuid()}").symlink_to(elsewhere)
    first = usable_dir(blocker / "sub")
    assert first.is_dir() and first.parent == tmp and first.name.startswith("tetrawinding-sub-")
    assert usable_dir(blocker / "sub") == first  # one temporary directory per process, not one per call
    assert not any(elsewhere.iterdir())
    writable = tmp / "fine"
    assert usable_dir(writable) == writable and writable.is_dir()


# ----------------------------------------------------------------------------- 4. pruning and the lock


def test_stale_artefacts_are_pruned_but_recent_and_locked_ones_are_kept(tmp_path, monkeypatch, fresh_memo):
    monkeypatch.setenv(CACHE_ENV_VAR, str(tmp_path))
    monkeypatch.setattr(nmpc_codegen, "KEEP_PER_STEM", 3)
    monkeypatch.setattr(nmpc_codegen, "PRUNE_IDLE_S", 3600.0)
    directory = tmp_path / "nmpc"
    calls: list[int] = []
    libs: dict[str, Path] = {}
    for tag in ("a", "b", "c", "d", "e"):
        before = set(directory.glob("tiny_*.so"))
        nmpc_codegen.clear_memo()
        _tiny(calls, tag)
        (libs[tag],) = set(directory.glob("tiny_*.so")) - before
    assert len(calls) == 5
    now = time.time()
    hour = 3600.0
    for tag, idle in {"a": 10.0, "b": 5 * hour, "c": 0.5 * hour, "d": 3 * hour, "e": 4 * hour}.items():
        os.utime(libs[tag], (now - idle, now - idle))
    crashed = directory / f"{libs['a'].stem}.x1y2z3.so.tmp"  # left by a killed build
    crashed.write_bytes(b"partial")
    os.utime(crashed, (now - 2 * hour, now - 2 * hour))
    live = directory / f"{libs['b'].stem}.sha256.tmp"
    live.write_bytes(b"being written")

    nmpc_codegen.clear_memo()
    _tiny(calls, "b")  # a load from disk marks b as used now
    assert len(calls) == 5

    # Another process is loading e: it holds e's lock while the new artefact is built.
    ctx = mp.get_context("spawn")
    locked, release = ctx.Event(), ctx.Event()
    holder = ctx.Process(target=_hold_lock, args=(str(libs["e"].with_suffix(".lock")), locked, release))
    holder.start()
    try:
        assert locked.wait(TIMEOUT)
        nmpc_codegen.clear_memo()
        _tiny(calls, "new")
        assert len(calls) == 6
    finally:
        release.set()
        holder.join(TIMEOUT)
    # By use: new, b (now), a (10 s) are the 3 kept; c is beyond them but used 30 min ago, e is
    # locked; d (3 h idle) goes, with its sidecar and lock.
    for tag in ("a", "b", "c", "e"):
        assert libs[tag].is_file() and libs[tag].with_suffix(".sha256").is_file(), tag
    d = libs["d"]
    assert not d.exists() and not d.with_suffix(".sha256").exists() and not d.with_suffix(".lock").exists()
    assert not crashed.exists() and live.exists()
    for tag in ("a", "c", "e"):
        nmpc_codegen.clear_memo()
        np.testing.assert_allclose(np.asarray(_tiny(calls, tag)(X)).ravel(), 2 * np.sin(X))
    assert len(calls) == 6  # kept artefacts load without a rebuild ...
    nmpc_codegen.clear_memo()
    _tiny(calls, "d")
    assert len(calls) == 7  # ... and a pruned one is rebuilt when asked for again


def test_a_waiter_locks_the_new_lock_file_when_the_holder_deleted_the_old_one(tmp_path):
    path = tmp_path / "entry.lock"
    acquired, release = threading.Event(), threading.Event()
    held_by_waiter: list[bool] = []

    def waiter() -> None:
        with exclusive_lock(path) as held:
            held_by_waiter.append(held)
            acquired.set()
            release.wait(TIMEOUT)

    thread = threading.Thread(target=waiter)
    with exclusive_lock(path) as held:
        assert held
        thread.start()
        time.sleep(0.5)  # the waiter blocks on this lock file (flock: per open file, also across threads)
        assert not acquired.is_set()
        path.unlink()  # as pruning does, under the lock
    try:
        assert acquired.wait(TIMEOUT) and held_by_waiter == [True]
        with exclusive_lock(path, blocking=False) as held_here:
            assert not held_here  # the waiter holds the lock of the file now at `path`, not of the deleted one
    finally:
        release.set()
        thread.join(TIMEOUT)
    with exclusive_lock(path, blocking=False) as held_here:
        assert held_here


# ----------------------------------------------------------------------------- the key's JSON


def _planner_jsonable_before_the_merge(obj: Any) -> Any:
    """The planner cache's own converter, replaced by the shared ``cache_paths.jsonable`` (the reference here)."""
    if isinstance(obj, dict):
        return {str(k): _planner_jsonable_before_the_merge(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_planner_jsonable_before_the_merge(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


@pytest.mark.parametrize("layers", [None, 1], ids=["default-task", "one-layer"])
def test_the_shared_jsonable_keeps_every_byte_of_the_planner_cache_key(layers):
    import hashlib
    from dataclasses import asdict

    from winding_env import robot
    from winding_env.cache_paths import jsonable
    from winding_env.envs import EnvConfig

    config = EnvConfig(layers=layers)
    assert config.planner.nozzle is None  # without a nozzle its settings stay out of the key: the old bytes
    assert config.planner.method == "ipopt"  # the default step solver stays out of it too
    planner = {k: v for k, v in asdict(config.planner).items() if k not in (*plan_cache._NOZZLE_FIELDS, "method")}
    dump = {"sort_keys": True, "separators": (",", ":"), "allow_nan": True}
    for part in (asdict(config.task), planner):
        assert json.dumps(jsonable(part), **dump) == json.dumps(_planner_jsonable_before_the_merge(part), **dump)
    doc = {"format": plan_cache.FORMAT_VERSION, "task": _planner_jsonable_before_the_merge(asdict(config.task)),
           "planner": _planner_jsonable_before_the_merge(planner),
           "urdf_sha256": hashlib.sha256(Path(robot.URDF_PATH).read_bytes()).hexdigest()}
    expected = hashlib.sha256(json.dumps(doc, **dump).encode()).hexdigest()
    assert plan_cache.cache_key(config.task, config.planner) == expected


def test_jsonable_turns_numpy_values_into_the_python_numbers_they_hold():
    from winding_env.cache_paths import jsonable

    doc = {1: (np.float32(0.5), np.int64(3), np.bool_(True)), "a": np.arange(3), "s": np.str_("x")}
    out = jsonable(doc)
    assert out == {"1": [0.5, 3, True], "a": [0, 1, 2], "s": "x"}
    assert [type(v) for v in out["1"]] == [float, int, bool] and type(out["a"][0]) is int
    assert json.dumps(out) == '{"1": [0.5, 3, true], "a": [0, 1, 2], "s": "x"}'
