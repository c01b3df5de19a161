"""NMPC backends: their table, agreement with IPOPT, compiled IPOPT, compiled-artefact cache, failure fallback."""

import dataclasses
import logging
import os

import casadi as ca
import gymnasium as gym
import numpy as np
import pytest

import winding_env  # noqa: F401
from winding_env.cache_paths import CACHE_ENV_VAR
from winding_env.envs.config import config_from_kwargs
from winding_env.kpi import compute_kpis
from winding_env.nmpc import BACKENDS, SOLVERS, ControllerConfig, TrackingNMPC
from winding_env.nmpc import codegen as nmpc_codegen
from winding_env.nmpc import ipopt as nmpc_ipopt
from winding_env.nmpc.config import BACKEND_TABLE, STRUCTURE_FIELDS, backend_spec
from winding_env.plant import PlantConfig, PybulletPlant
from winding_env.reference import TaskConfig, build_reference
from winding_env.rollout import horizon_reference, run_repetition

SHORT = {"layers": 1, "edges": 2}  # two edges: the settings compared still span the landscape (the checks below)
SETTINGS = {
    "identity": (np.ones(3), np.ones(6)),
    "good": (np.full(3, 100.0), np.full(6, 0.01)),
    "aggressive_stable": (np.full(3, 200.0), np.full(6, 0.01)),  # saturates, not chaotic
}
COMPARED = ("rmse_mm", "max_error_mm", "rms_du")
#: Pose-aware tracking with both terms on (tests/test_pose_aware.py has the rest of its tests).
POSE = {"pose_aware": True, "axis_weight": 0.1, "posture_weight": 0.01}
POSE_COMPARED = (*COMPARED, "tilt_rms_deg", "tilt_max_deg")


def _kpis(solver: str, **kwargs) -> dict[str, dict[str, float]]:
    env = gym.make("TetraWinding-v0", solver=solver, **SHORT, **kwargs)
    try:
        out = {}
        for name, (q, r) in SETTINGS.items():
            _, info = env.reset(options={"Q": q, "R": r})
            out[name] = info["kpi"]
        return out
    finally:
        env.close()


def test_backends_are_one_table():
    assert SOLVERS == tuple(spec.name for spec in BACKEND_TABLE) == tuple(BACKENDS)
    for spec in BACKEND_TABLE:
        assert BACKENDS[spec.name] is spec.load() and spec.load().name == spec.name
        assert backend_spec(spec.name) is spec
    # every field of ControllerConfig is the problem's structure or an option of exactly one backend
    options = [name for spec in BACKEND_TABLE for name in spec.options]
    assert len(options) == len(set(options))
    assert sorted(options + list(STRUCTURE_FIELDS)) == sorted(f.name for f in dataclasses.fields(ControllerConfig))
    with pytest.raises(ValueError, match="unknown NMPC solver 'nope'; available: 'rti', 'ipopt'"):
        backend_spec("nope")


def test_default_backend_is_rti():
    assert ControllerConfig().solver == "rti"
    env = gym.make("TetraWinding-v0", **SHORT)
    try:
        assert env.unwrapped.config.controller.solver == "rti"
    finally:
        env.close()
    with pytest.raises(ValueError, match="unknown NMPC solver"):
        ControllerConfig(solver="nope")


def test_rti_agrees_with_ipopt_within_one_percent():
    ipopt, rti = _kpis("ipopt"), _kpis("rti")
    for name in SETTINGS:
        assert rti[name]["solver_failures"] == 0
        for key in COMPARED:
            assert rti[name][key] == pytest.approx(ipopt[name][key], rel=0.01), (name, key)
    # The settings span the landscape: the comparison is not between three identical runs.
    assert ipopt["identity"]["rmse_mm"] > 10 * ipopt["good"]["rmse_mm"]
    assert ipopt["aggressive_stable"]["rms_du"] > 1.1 * ipopt["good"]["rms_du"]


def test_rti_agrees_with_ipopt_within_one_percent_with_the_pose_terms():
    ipopt, rti = _kpis("ipopt", **POSE), _kpis("rti", **POSE)
    for name in SETTINGS:
        assert rti[name]["solver_failures"] == 0
        for key in POSE_COMPARED:
            assert rti[name][key] == pytest.approx(ipopt[name][key], rel=0.01), (name, key)
    assert ipopt["identity"]["rmse_mm"] > 10 * ipopt["good"]["rmse_mm"]
    assert ipopt["identity"]["tilt_max_deg"] > 10 * ipopt["good"]["tilt_max_deg"]
    assert ipopt["aggressive_stable"]["max_error_mm"] > 1.1 * ipopt["good"]["max_error_mm"]


def test_rti_repetition_depends_only_on_its_weights():
    env = gym.make("TetraWinding-v0", wall_clock_kpis=False, **SHORT)
    try:
        q, r = SETTINGS["good"]
        _, first = env.reset(options={"Q": q, "R": r})
        env.reset(options={"Q": np.full(3, 1e3), "R": np.full(6, 1e-2)})
        _, again = env.reset(options={"Q": q, "R": r})
        assert first["kpi"] == again["kpi"]
        np.testing.assert_array_equal(first["trajectory"]["u"], again["trajectory"]["u"])
    finally:
        env.close()


@pytest.fixture(scope="module")
def short_task():
    task = TaskConfig(layers=1, edges=3)  # three edges: the QP iteration cap fails some solves there
    ref = build_reference(task)
    plant = PybulletPlant(PlantConfig(), np.array(task.tcp_offset))
    yield task, ref, plant
    plant.close()


def test_qp_iteration_cap_failures_fall_back_and_are_counted(short_task):
    task, ref, plant = short_task
    ctrl = TrackingNMPC(ControllerConfig(tcp_offset=task.tcp_offset, solver="rti", qp_max_iter=1))
    log, abort = run_repetition(ref, ctrl, plant, np.full(3, 1e3), np.full(6, 1e-2))
    assert abort is None
    kpi = compute_kpis(log)
    assert kpi["n_steps"] == ref.n_samples - 1
    assert kpi["solver_failures"] > 0
    assert np.all(np.isfinite(log.u))
    assert np.all(np.abs(log.u) <= np.array(winding_env.robot.joint_limits().qd_max) + 1e-12)


def test_failed_solve_applies_the_shifted_previous_plan(short_task):
    task, ref, _ = short_task
    ctrl = TrackingNMPC(ControllerConfig(tcp_offset=task.tcp_offset, solver="rti"))
    ctrl.set_weights(*SETTINGS["good"])
    k = 100
    good = ctrl.solve(ref.q[k], np.zeros(6), ref.u[k - 1], horizon_reference(ref.p, k, 10))
    assert not good.failed
    plan = ctrl._plan.copy()
    bad_q = np.full(6, np.nan)
    for i in (1, 2):
        res = ctrl.solve(bad_q, np.zeros(6), good.u, horizon_reference(ref.p, k + i, 10))
        assert res.failed
        np.testing.assert_array_equal(res.u, plan[i])
    res = ctrl.solve(ref.q[k + 3], np.zeros(6), res.u, horizon_reference(ref.p, k + 3, 10))
    assert not res.failed


def test_solver_function_is_shared_and_weights_are_parameters(short_task):
    task, ref, _ = short_task
    a = TrackingNMPC(ControllerConfig(tcp_offset=task.tcp_offset, solver="rti"))
    b = TrackingNMPC(ControllerConfig(tcp_offset=task.tcp_offset, solver="rti"))
    assert a.solver_function is b.solver_function
    args = (ref.q[50], np.zeros(6), ref.u[49], horizon_reference(ref.p, 50, 10))
    a.set_weights(np.ones(3), np.ones(6))
    b.set_weights(np.full(3, 1e4), np.full(6, 1e-4))
    assert np.linalg.norm(a.solve(*args).u - b.solve(*args).u) > 1e-3


def _tiny_build(counter: list[int]):
    def build():
        counter.append(1)
        x = ca.SX.sym("x", 2)
        return [ca.Function("tw_test_tiny", [x], [ca.sin(x) * 2.0])]

    return build


def test_compiled_artefact_cache_reuses_and_detects_corruption(tmp_path, monkeypatch, caplog):
    monkeypatch.setenv(CACHE_ENV_VAR, str(tmp_path))
    tmp_path = tmp_path / "nmpc"
    nmpc_codegen.clear_memo()
    calls: list[int] = []
    fingerprint = nmpc_codegen.source_fingerprint("tiny test function v1")
    f1 = nmpc_codegen.compiled_function(_tiny_build(calls), ["tw_test_tiny"], "tiny", fingerprint)["tw_test_tiny"]
    assert calls == [1]
    libs = list(tmp_path.glob("tiny_*.so"))
    assert len(libs) == 1 and libs[0].with_suffix(".sha256").is_file()
    np.testing.assert_allclose(np.asarray(f1([0.3, -1.0])).ravel(), 2 * np.sin([0.3, -1.0]))

    # Same process: memoised; new process (memo cleared): loaded from disk, not rebuilt.
    nmpc_codegen.compiled_function(_tiny_build(calls), ["tw_test_tiny"], "tiny", fingerprint)
    nmpc_codegen.clear_memo()
    nmpc_codegen.compiled_function(_tiny_build(calls), ["tw_test_tiny"], "tiny", fingerprint)
    assert calls == [1]

    # A corrupted artefact is detected and rebuilt. (Replace the file rather than write into it:
    # this process has the library mapped, and truncating a mapped file crashes it.)
    bad = tmp_path / "bad.tmp"
    bad.write_bytes(b"not a shared object")
    os.replace(bad, libs[0])
    nmpc_codegen.clear_memo()
    with caplog.at_level(logging.WARNING, logger="winding_env.nmpc.codegen"):
        f2 = nmpc_codegen.compiled_function(_tiny_build(calls), ["tw_test_tiny"], "tiny", fingerprint)["tw_test_tiny"]
    assert calls == [1, 1]
    assert "corrupted" in caplog.text
    assert nmpc_codegen._artefact_ok(libs[0])
    np.testing.assert_allclose(np.asarray(f2([0.5, 0.1])).ravel(), 2 * np.sin([0.5, 0.1]))

    # A different problem (fingerprint) is a different artefact.
    other = nmpc_codegen.source_fingerprint("tiny test function v2")
    nmpc_codegen.compiled_function(_tiny_build(calls), ["tw_test_tiny"], "tiny", other)
    assert calls == [1, 1, 1]
    assert len(list(tmp_path.glob("tiny_*.so"))) == 2
    nmpc_codegen.clear_memo()


def _ipopt_env(compiled: bool, pose: dict, horizon: int) -> gym.Env:
    """The short task under IPOPT (compiled or not) with an NMPC horizon of ``horizon`` samples."""
    config = config_from_kwargs(solver="ipopt", ipopt_compiled=compiled, wall_clock_kpis=False, **SHORT, **pose)
    config = dataclasses.replace(config, controller=dataclasses.replace(config.controller, horizon=horizon))
    return gym.make("TetraWinding-v0", config=config)


@pytest.mark.parametrize("horizon", [3, pytest.param(10, marks=pytest.mark.slow)], ids=["N3", "N10"])
@pytest.mark.parametrize("pose", [{}, POSE], ids=["paper", "pose_aware"])
def test_compiled_ipopt_gives_bit_identical_closed_loops(pose, horizon):
    """The compiled NLP functions perform the virtual machine's operations: same iterates, same repetition.

    The fast tier compiles the NLP of a 3-sample horizon (the same generated functions, a fraction of the compile
    time); the slow tier that of the env's 10."""
    runs = {}
    for compiled in (False, True):
        env = _ipopt_env(compiled, pose, horizon)
        try:
            assert env.unwrapped.config.controller.horizon == horizon
            nlp_hessian = env.unwrapped._controller.solver_function.get_function("nlp_hess_l")
            assert nlp_hessian.class_name() == ("External" if compiled else "SXFunction")
            runs[compiled] = [env.reset(options={"Q": SETTINGS[n][0], "R": SETTINGS[n][1]})[1]
                              for n in ("good", "aggressive_stable")]
        finally:
            env.close()
    for plain, compiled in zip(runs[False], runs[True], strict=True):
        assert plain["kpi"] == compiled["kpi"]
        for key, values in plain["trajectory"].items():
            if key != "solve_time_s":
                np.testing.assert_array_equal(values, compiled["trajectory"][key], err_msg=key)
    # The two settings differ (the comparison is not between identical runs).
    assert runs[True][0]["kpi"]["rms_du"] < runs[True][1]["kpi"]["rms_du"]


def _tiny_nlpsol_parts(counter: list[int]):
    x, p = ca.SX.sym("x", 2), ca.SX.sym("p")
    opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes"}
    plain = ca.nlpsol("tw_tiny", "ipopt", {"x": x, "p": p, "f": (x[0] - p) ** 2 + ca.sin(x[1]) ** 2, "g": x[0] + x[1]},
                      opts)

    def generate(workdir):
        counter.append(1)
        return nmpc_ipopt._generate_nlp_source(plain, "tw_tiny_nlp", workdir)

    return plain, generate, (lambda lib: ca.nlpsol("tw_tiny", "ipopt", lib, opts))


def test_compiled_library_builds_once_and_rebuilds_corrupted_artefacts(tmp_path, monkeypatch, caplog):
    monkeypatch.setenv(CACHE_ENV_VAR, str(tmp_path))
    nmpc_codegen.clear_memo()
    calls: list[int] = []
    plain, generate, load = _tiny_nlpsol_parts(calls)
    fingerprint = nmpc_codegen.source_fingerprint("tiny nlp v1")
    solver = nmpc_codegen.compiled_library(generate, load, "tiny_nlp", fingerprint)
    assert calls == [1]
    libs = list((tmp_path / "nmpc").glob("tiny_nlp_*.so"))
    assert len(libs) == 1 and libs[0].with_suffix(".sha256").is_file()
    assert solver.get_function("nlp_hess_l").class_name() == "External"
    args = {"x0": [0.3, 0.2], "p": 0.7, "lbg": 0.5, "ubg": 2.0}
    np.testing.assert_array_equal(np.asarray(solver(**args)["x"]), np.asarray(plain(**args)["x"]))

    # Memoised in the process; from disk (not regenerated) in a new one.
    nmpc_codegen.compiled_library(generate, load, "tiny_nlp", fingerprint)
    nmpc_codegen.clear_memo()
    nmpc_codegen.compiled_library(generate, load, "tiny_nlp", fingerprint)
    assert calls == [1]

    # A corrupted artefact is rebuilt (replace the file: this process has the library mapped).
    bad = tmp_path / "bad.tmp"
    bad.write_bytes(b"not a shared object")
    os.replace(bad, libs[0])
    nmpc_codegen.clear_memo()
    with caplog.at_level(logging.WARNING, logger="winding_env.nmpc.codegen"):
        nmpc_codegen.compiled_library(generate, load, "tiny_nlp", fingerprint)
    assert calls == [1, 1]
    assert "corrupted" in caplog.text
    assert nmpc_codegen._artefact_ok(libs[0])

    # A library that passes its checksum but does not load is rebuilt too.
    failures: list[str] = []

    def load_fails_once(lib):
        if not failures:
            failures.append(lib)
            raise RuntimeError("cannot load")
        return load(lib)

    nmpc_codegen.clear_memo()
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="winding_env.nmpc.codegen"):
        nmpc_codegen.compiled_library(generate, load_fails_once, "tiny_nlp", fingerprint)
    assert calls == [1, 1, 1]
    assert "failed to load" in caplog.text

    # A different fingerprint is a different artefact.
    nmpc_codegen.compiled_library(generate, load, "tiny_nlp", nmpc_codegen.source_fingerprint("tiny nlp v2"))
    assert calls == [1, 1, 1, 1]
    assert len(list((tmp_path / "nmpc").glob("tiny_nlp_*.so"))) == 2
    nmpc_codegen.clear_memo()


def test_ipopt_artefact_key_covers_the_problem_structure():
    base = (10, 0.008, (0.0, 0.0, 0.10))
    key = nmpc_ipopt.ipopt_fingerprint(*base)
    assert nmpc_ipopt.ipopt_fingerprint(*base) == key
    for other in ((8, 0.008, (0.0, 0.0, 0.10)), (10, 0.004, (0.0, 0.0, 0.10)), (10, 0.008, (0.0, 0.0, 0.12)),
                  (*base, True)):
        assert nmpc_ipopt.ipopt_fingerprint(*other) != key
    with pytest.raises(ValueError, match="ipopt_compiled"):
        ControllerConfig(ipopt_compiled="yes")  # type: ignore[arg-type]


def test_cache_dir_honours_the_environment(monkeypatch, tmp_path):
    monkeypatch.delenv(CACHE_ENV_VAR, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert nmpc_codegen.cache_dir() == tmp_path / "xdg" / "tetrawinding" / "nmpc"
    monkeypatch.setenv(CACHE_ENV_VAR, str(tmp_path / "mine"))
    assert nmpc_codegen.cache_dir() == tmp_path / "mine" / "nmpc"
