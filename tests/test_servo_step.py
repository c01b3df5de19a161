"""The compiled physics steps and the direct unconstrained Gauss-Newton steps: the same bits as the Python paths."""

import logging
import sysconfig

import numpy as np
import pytest
from loop_parts import SHORT, logs_equal, short_loop_parts

from winding_env import servo
from winding_env.conditions import Conditions
from winding_env.nmpc import codegen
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
    assert substeps(*good, np.empty((4, 6))) in (True, False)
    with pytest.raises(ValueError, match="out must be"):
        substeps(*good, np.empty((3, 6)))
    with pytest.raises(ValueError, match="expected 6"):
        substeps(args, np.zeros(5), *good[2:], np.empty((4, 6)))
    with pytest.raises(TypeError):
        substeps(args[:-1], *good[1:], np.empty((4, 6)))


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
    ref, ctrl, plant = loop_parts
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
