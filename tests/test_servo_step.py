"""The compiled physics steps, the compiled control step and the direct unconstrained Gauss-Newton steps: the same
bits as the Python paths."""

import dataclasses
import logging
import sysconfig

import numpy as np
import pytest
from loop_parts import SHORT, logs_equal, short_loop_parts

from winding_env import robot, servo
from winding_env.conditions import Conditions
from winding_env.nmpc import TrackingNMPC, codegen
from winding_env.plant import PlantConfig, PybulletPlant
from winding_env.reference import TaskConfig, build_reference
from winding_env.rollout import run_repetition

TCP = np.array(TaskConfig(**SHORT).tcp_offset)
#: Everything the servo law can meet: payload, tension, viscous and Coulomb friction, a slow servo.
LOADED = Conditions(payload_mass=1.7, thread_tension=12.0, viscous_friction=(2.0, 1.5, 1.0, 0.5, 0.3, 0.2),
                    coulomb_friction=(1.0, 1.0, 0.5, 0.3, 0.2, 0.1), servo_bandwidth=(180.0,) * 6)


@pytest.fixture(scope="module")
def plants():
    compiled, python = PybulletPlant(PlantConfig(), TCP), PybulletPlant(PlantConfig(), TCP, compiled=False)
    if not compiled.compiled:
        compiled.close(), python.close()
        pytest.skip("no C compiler or Python headers: the compiled physics steps are not built here")
    assert not python.compiled
    yield compiled, python
    compiled.close(), python.close()


def _commands(rng, steps, scale):
    """A random walk of joint-velocity commands, with some far past the torque and speed limits."""
    u = np.cumsum(rng.normal(0.0, scale, (steps, 6)), axis=0)
    u[steps // 2 : steps // 2 + 5] *= 40.0  # torque saturation and anti-windup
    u[-3] = [np.inf, 0.0, 0.0, 0.0, 0.0, 0.0]  # a command at (past) the speed limit
    return u


@pytest.mark.parametrize("conditions", [Conditions(), LOADED], ids=["nominal", "loaded"])
def test_the_compiled_physics_steps_are_the_python_ones_bit_for_bit(plants, conditions):
    compiled, python = plants
    q0 = build_reference(TaskConfig(**SHORT)).q[0]
    rng = np.random.default_rng(7)
    anchor = np.array([0.9, 0.2, 0.4])
    for plant in plants:
        plant.reset(q0, conditions)
    saturated = 0
    for k, u in enumerate(_commands(rng, 60, 0.02)):
        a = compiled.step(u, anchor if k % 3 else None)
        b = python.step(u, anchor if k % 3 else None)
        for field in ("q", "qd", "tau"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=f"step {k}: {field}")
        assert a.saturated == b.saturated, k
        saturated += a.saturated
        np.testing.assert_array_equal(compiled.tcp_position(), python.tcp_position())
        np.testing.assert_array_equal(compiled.tool_axis(), python.tool_axis())
    assert 0 < saturated < 60  # both branches of the clip and of the anti-windup were taken


def test_a_step_reports_the_state_without_letting_it_be_changed(plants):
    compiled, _ = plants
    compiled.reset(build_reference(TaskConfig(**SHORT)).q[0])
    step = compiled.step(np.full(6, 0.01))
    with pytest.raises(ValueError):
        step.q[0] = 1.0  # read-only: it is the plant's state too
    np.testing.assert_array_equal(step.q, compiled.q)
    np.testing.assert_array_equal(step.qd, compiled.qd)


def test_the_compiled_loop_rejects_malformed_arguments(plants):
    compiled, _ = plants
    compiled.reset(build_reference(TaskConfig(**SHORT)).q[0])
    compiled.step(np.zeros(6))
    substeps = servo.compiled_substeps()
    assert substeps is not None
    args = compiled._compiled_args  # the call the plant makes, with one argument broken
    gains = (np.ones(6), np.ones(6))
    good = (args, np.zeros(6), *gains, None, None, compiled.q, compiled.qd, np.zeros(6))
    saturated, tame = substeps(*good, np.empty((4, 6)))
    assert saturated in (True, False) and tame is True
    with pytest.raises(ValueError, match="out must be"):
        substeps(*good, np.empty((3, 6)))
    with pytest.raises(ValueError, match="expected 6"):
        substeps(args, np.zeros(5), *good[2:], np.empty((4, 6)))
    with pytest.raises(TypeError):
        substeps(args[:-1], *good[1:], np.empty((4, 6)))


def test_the_physics_steps_call_pybullets_c_api_on_the_plants_own_client(plants):
    compiled, _ = plants
    compiled.reset(build_reference(TaskConfig(**SHORT)).q[0])
    compiled.step(np.zeros(6))
    assert type(compiled._compiled_args[-1]).__name__ == "PyCapsule"  # attached: not the Python objects


def test_without_pybullets_symbol_table_the_steps_call_python_with_one_warning(monkeypatch, caplog):
    import winding_env.servo as servo_module

    monkeypatch.setattr(servo_module, "symbol_values", lambda path, names: {})  # as from a stripped object
    servo_module._bound.cache_clear()
    q0 = build_reference(TaskConfig(**SHORT)).q[0]
    python, attached = PybulletPlant(PlantConfig(), TCP), None
    try:
        with caplog.at_level(logging.WARNING, logger="winding_env"):
            python.reset(q0, LOADED)
            python.step(np.full(6, 0.01), np.array([0.9, 0.2, 0.4]))
            python.step(np.full(6, 0.01))
        if not python.compiled:
            pytest.skip("no C compiler or Python headers: the compiled physics steps are not built here")
        assert python._compiled_args[-1] is None
        assert sum("C API cannot be attached" in r.getMessage() for r in caplog.records) == 1
        monkeypatch.undo()
        servo_module._bound.cache_clear()
        attached = PybulletPlant(PlantConfig(), TCP)
        attached.reset(q0, LOADED)
        for plant in (python, attached):
            plant.reset(q0, LOADED)
        for k in range(10):
            a = attached.step(np.full(6, 0.01 * k), np.array([0.9, 0.2, 0.4]))
            b = python.step(np.full(6, 0.01 * k), np.array([0.9, 0.2, 0.4]))
            np.testing.assert_array_equal(a.q, b.q)
            np.testing.assert_array_equal(a.qd, b.qd)
        assert attached._compiled_args[-1] is not None
    finally:
        servo_module._bound.cache_clear()
        python.close()
        if attached is not None:
            attached.close()


def test_a_step_on_a_closed_client_raises_instead_of_touching_freed_memory():
    import pybullet as pb

    plant = PybulletPlant(PlantConfig(), TCP)
    try:
        plant.reset(build_reference(TaskConfig(**SHORT)).q[0])
        plant.step(np.zeros(6))
        if not plant.compiled or plant._compiled_args[-1] is None:
            pytest.skip("the compiled physics steps or PyBullet's C API are not available here")
        args = plant._compiled_args
        pb.disconnect(physicsClientId=plant.client_id)
        with pytest.raises(pb.error, match="not connected"):  # what PyBullet raises, and the env catches
            servo.compiled_substeps()(args, np.zeros(6), np.ones(6), np.ones(6), None, None, np.zeros(6),
                                      np.zeros(6), np.zeros(6), np.empty((4, 6)))
        plant.reset(build_reference(TaskConfig(**SHORT)).q[0])  # a new server, a new handle
        assert plant.step(np.zeros(6)).q.shape == (6,)
        assert plant._compiled_args[-1] is not args[-1]
    finally:
        plant.close()


def test_the_symbol_table_reader(tmp_path):
    import pybullet as pb

    from winding_env.servo.elf import ElfError, symbol_values

    found = symbol_values(pb.__file__, ["b3ConnectPhysicsDirect", "no_such_symbol"])
    assert set(found) <= {"b3ConnectPhysicsDirect"}  # exported: in the dynamic table even when stripped
    assert "b3ConnectPhysicsDirect" in found and found["b3ConnectPhysicsDirect"][0] > 0
    text = tmp_path / "not_elf.so"
    text.write_bytes(b"#!/bin/sh\n" * 10)
    with pytest.raises(ElfError, match="not a 64-bit"):
        symbol_values(text, ["x"])
    truncated = tmp_path / "truncated.so"
    with open(pb.__file__, "rb") as library:
        truncated.write_bytes(library.read(64))
    with pytest.raises(ElfError, match="past the end"):
        symbol_values(truncated, ["x"])


@pytest.fixture
def fresh_build(tmp_path, monkeypatch):
    monkeypatch.setenv("TETRAWINDING_CACHE", str(tmp_path))
    servo.compiled_substeps.cache_clear()
    codegen.clear_memo()  # the next load looks at the (fresh) cache directory
    yield
    servo.compiled_substeps.cache_clear()
    codegen.clear_memo()


def test_without_a_compiler_the_plant_runs_python_with_one_warning(fresh_build, monkeypatch, caplog):
    monkeypatch.setenv("CC", "/nonexistent/cc")
    with caplog.at_level(logging.WARNING, logger="winding_env"):
        assert servo.compiled_substeps() is None
        assert servo.compiled_substeps() is None  # once per process
        plant = PybulletPlant(PlantConfig(), TCP)
    try:
        assert not plant.compiled
        plant.reset(build_reference(TaskConfig(**SHORT)).q[0])
        assert plant.step(np.zeros(6)).q.shape == (6,)
    finally:
        plant.close()
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING and "physics steps" in r.getMessage()]
    assert len(warnings) == 1


def test_without_the_python_headers_the_plant_runs_python(fresh_build, monkeypatch, tmp_path, caplog):
    paths = {**sysconfig.get_paths(), "include": str(tmp_path / "no-headers")}
    monkeypatch.setattr(sysconfig, "get_paths", lambda *a, **k: paths)
    with caplog.at_level(logging.WARNING, logger="winding_env"):
        assert servo.compiled_substeps() is None
    assert any("Python.h" in r.getMessage() for r in caplog.records)


def test_the_extension_is_cached_under_its_key(fresh_build, tmp_path):
    if codegen._compiler() is None:
        pytest.skip("no C compiler")
    first = servo.compiled_substeps()
    assert first is not None
    libs = sorted((tmp_path / "nmpc").glob(f"{servo.MODULE}_*.so"))
    assert len(libs) == 1 and libs[0].with_suffix(".sha256").is_file()


@pytest.fixture(scope="module")
def loop_parts():
    yield from short_loop_parts()



@pytest.mark.parametrize("weights", [(100.0, 0.01), (1e4, 1e-3)], ids=["good", "saturating"])
def test_the_direct_unconstrained_steps_give_the_step_functions_bits(loop_parts, monkeypatch, weights):
    ref, shared, plant = loop_parts
    ctrl = TrackingNMPC(shared.config, compiled=False)  # the backend's Python path, not the compiled control step
    q, r = np.full(3, weights[0]), np.full(6, weights[1])
    backend = ctrl._backend  # the path under test is the backend's
    direct = backend._unconstrained_steps
    taken = []

    def counted() -> bool:
        taken.append(direct())
        return taken[-1]

    monkeypatch.setattr(backend, "_unconstrained_steps", counted)
    fast, abort = run_repetition(ref, ctrl, plant, q, r)
    monkeypatch.setattr(backend, "_unconstrained_steps", lambda: False)
    full, abort_full = run_repetition(ref, ctrl, plant, q, r)
    assert abort == abort_full
    logs_equal(fast, full)
    assert any(taken)
    if weights[0] > 500.0:
        assert not all(taken)  # the QP ran too: the fallback to the step function was exercised


class _Counted:
    """The compiled control step, counting the samples it solved and those it left to the Python path."""

    def __init__(self, extension):
        self.extension, self.solved, self.left = extension, 0, 0

    def unconstrained(self, *args):
        elapsed = self.extension.unconstrained(*args)
        if elapsed is None:
            self.left += 1
        else:
            self.solved += 1
        return elapsed


@pytest.mark.parametrize("pose_aware", [False, True], ids=["plain", "pose-aware"])
@pytest.mark.parametrize("weights", [(100.0, 0.01), (1e4, 1e-3)], ids=["good", "saturating"])
def test_the_compiled_control_step_gives_the_python_paths_bits(loop_parts, weights, pose_aware):
    ref, shared, plant = loop_parts
    config = dataclasses.replace(shared.config, pose_aware=pose_aware)
    compiled, python = TrackingNMPC(config), TrackingNMPC(config, compiled=False)
    if not compiled.compiled:
        pytest.skip("no C compiler or Python headers: the compiled control step is not built here")
    assert not python.compiled
    counted = _Counted(compiled._compiled_step)
    compiled._compiled_step = counted
    q, r = np.full(3, weights[0]), np.full(6, weights[1])
    pose = {"axis_weight": 0.5, "posture_weight": 0.2,
            "tool_axis_ref": np.array([robot.flange_pose(qk)[:3, 2] for qk in ref.q])} if pose_aware else {}
    fast, abort = run_repetition(ref, compiled, plant, q, r, **pose)
    full, abort_full = run_repetition(ref, python, plant, q, r, **pose)
    assert abort == abort_full
    logs_equal(fast, full)
    assert counted.solved > 0
    if weights[0] > 500.0:
        assert counted.left > 0  # the QP ran too: the Python path took over from the compiled step


@pytest.mark.parametrize("case", ["good", "saturating", "pose-aware", "no payload", "loaded", "tension alone", "noise",
                                  "aborts"])
def test_the_compiled_loop_gives_the_python_loops_bits(plants, loop_parts, monkeypatch, case):
    compiled_plant, python_plant = plants
    ref, shared, _ = loop_parts
    config = dataclasses.replace(shared.config, pose_aware=case == "pose-aware")
    weights = (1e4, 1e-3) if case == "saturating" else (100.0, 0.01)
    kwargs: dict = {"conditions": Conditions(payload_mass=0.0)} if case == "no payload" else {}
    if case in ("loaded", "tension alone"):  # every load, friction and clip; or the thread's pull without a payload
        conditions = LOADED if case == "loaded" else Conditions(payload_mass=0.0, thread_tension=8.0)
        kwargs.update(conditions=conditions, anchors=np.repeat(np.array([[0.9, 0.2, 0.4]]), ref.n_samples, axis=0))
    if case == "noise":  # each run draws from a generator of its own, seeded alike
        kwargs["joint_noise_std"] = 1e-4
    if case == "aborts":
        kwargs["abort_error"] = 2e-4  # past the bound within the first steps: the Python loop makes that check
    if case == "pose-aware":
        kwargs.update(axis_weight=0.5, posture_weight=0.2,
                      tool_axis_ref=np.array([robot.flange_pose(qk)[:3, 2] for qk in ref.q]))
    used = []
    original = compiled_plant.compiled_loop
    monkeypatch.setattr(compiled_plant, "compiled_loop", lambda *args: used.append(original(*args)) or used[-1])
    q, r = np.full(3, weights[0]), np.full(6, weights[1])
    rngs = [np.random.default_rng(11), np.random.default_rng(11)]
    fast, abort = run_repetition(ref, TrackingNMPC(config), compiled_plant, q, r, rng=rngs[0], **kwargs)
    full, abort_full = run_repetition(ref, TrackingNMPC(config, compiled=False), python_plant, q, r, rng=rngs[1],
                                      **kwargs)
    assert rngs[0].random() == rngs[1].random()  # the same draws were made
    assert used and used[0] is not None  # the compiled loop ran
    assert abort == abort_full
    logs_equal(fast, full)
    np.testing.assert_array_equal(compiled_plant.q, python_plant.q)  # the plant's state after it, too
    np.testing.assert_array_equal(compiled_plant.tcp_position(), python_plant.tcp_position())
    np.testing.assert_array_equal(compiled_plant._integral, python_plant._integral)
    if case == "aborts":
        assert abort is not None and abort.reason == "tcp_error" and 0 < abort.step < 50
    else:
        assert abort is None
    if case == "saturating":
        assert fast.saturated.any()


def test_a_timed_repetition_runs_the_python_loop(plants, loop_parts, monkeypatch):
    compiled_plant, _ = plants
    ref, shared, _ = loop_parts
    used = []
    monkeypatch.setattr(compiled_plant, "compiled_loop", lambda *args: used.append(args))
    steps = []
    run_repetition(ref, TrackingNMPC(shared.config), compiled_plant, np.full(3, 100.0), np.full(6, 0.01),
                   on_step=steps.append)
    assert not used and len(steps) == ref.n_samples - 1  # the hook saw every step of the Python loop


def test_the_compiled_control_step_refuses_a_context_that_does_not_fit(loop_parts):
    _, ctrl, _ = loop_parts
    if not ctrl.compiled:
        pytest.skip("no C compiler or Python headers: the compiled control step is not built here")
    extension = ctrl._compiled_step
    backend = ctrl._backend.compiled_step_parts()
    offsets = tuple(ctrl._slices[name].start for name in ("q0", "u_prev", "p_ref", "h", "M")) + (-1, -1)
    fields = (ctrl._params, offsets, ctrl._x0, ctrl._plan, None, None, None, None)
    with pytest.raises(ValueError, match="do not fit"):
        extension.context((ctrl._params, (*offsets[:3], 10**6, *offsets[4:]), *fields[2:]), backend)
    with pytest.raises(TypeError):
        extension.context((np.zeros(93, dtype=np.float32), *fields[1:]), backend)
    with pytest.raises(TypeError):
        extension.context(fields[:-1], backend)
    with pytest.raises(TypeError, match="callable"):
        extension.context(fields, backend)
    with pytest.raises(ValueError):  # a read-only array cannot be written
        frozen = ctrl._x0.copy()
        frozen.flags.writeable = False
        extension.context((ctrl._params, fields[1], frozen, *fields[3:]), backend)


# ------------------------------------------------------------------------------------ the side-by-side bench
def test_a_worker_that_imports_another_checkouts_package_is_refused(tmp_path):
    from agents.readings.solver_bench import run_against

    # no package there: the worker imports the installed one, which is not the checkout's
    with pytest.raises(RuntimeError, match="not its own winding_env"):
        run_against(str(tmp_path), layers=1, repeats=1)


def test_the_same_checkout_twice_is_refused():
    from pathlib import Path

    from agents.readings.solver_bench import run_against

    here = Path(__file__).resolve().parents[1]
    with pytest.raises(ValueError, match="is this one"):
        run_against(str(here), here=str(here))


@pytest.mark.slow
def test_side_by_side_against_a_copy_of_this_checkout(tmp_path):
    import shutil
    from pathlib import Path

    from agents.readings.solver_bench import against_text, run_against

    here = Path(__file__).resolve().parents[1]
    shutil.copytree(here / "winding_env", tmp_path / "winding_env",
                    ignore=shutil.ignore_patterns("__pycache__"))
    result = run_against(str(tmp_path), layers=1, repeats=2)
    assert result["base"]["imported"].startswith(str(tmp_path.resolve()))
    assert result["new"]["imported"].startswith(str(here / "winding_env"))
    assert result["same_kpis"] and len(result["rtf_ratio_per_round"]) == 2
    assert result["rtf_ratio"] > 0 and result["base"]["physics_floor_s"] > 0
    assert "ratio new / base" in against_text(result)
