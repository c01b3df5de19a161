"""The planned references shipped with the package: what the registered envs load, read behind the user's cache.

On an empty cache root, ``gym.make`` of a shipped configuration plans nothing (the planner logs every plan it
builds, and the shipped entry's load); a bad shipped entry is logged and replanned, never used; every
configuration the registered ids and the preset scenarios load is shipped. The slow tier replans one shipped
entry and compares it with the shipped arrays.
"""

import json
import logging
import os
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import winding_env  # noqa: F401  (registers the ids)
from agents.readings.planner_bench import shipped_configurations
from winding_env.envs.task import _task_data
from winding_env.planner import PlannerConfig, plan_with_report
from winding_env.planner import cache as plan_cache
from winding_env.reference import TaskConfig

ARRAYS = ("t", "p", "q", "u", "waypoints", "waypoint_samples")


@pytest.fixture
def empty_cache(tmp_path, monkeypatch, caplog):
    """A fresh cache root without plans (its compiled NMPC code shared with the session's, which the envs would
    otherwise compile again); the per-process memo of task data forgotten; the planner's records captured."""
    compiled = Path(os.environ["TETRAWINDING_CACHE"]) / "nmpc"
    compiled.mkdir(parents=True, exist_ok=True)
    (tmp_path / "nmpc").symlink_to(compiled, target_is_directory=True)
    monkeypatch.setenv("TETRAWINDING_CACHE", str(tmp_path))
    _task_data.cache_clear()
    caplog.set_level(logging.INFO, logger="winding_env.planner")
    yield tmp_path
    _task_data.cache_clear()


def _planned(caplog) -> list[str]:
    """The planner's records of a plan it built (``build_plan`` logs one per plan)."""
    return [r.getMessage() for r in caplog.records
            if r.name == "winding_env.planner.openloop" and r.getMessage().startswith("planned ")]


def _shipped_loads(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if "from the shipped references" in r.getMessage()]


def _shipped_arrays(key: str) -> dict[str, np.ndarray]:
    npz, _ = plan_cache.entry_paths(plan_cache.SHIPPED_DIR, key)
    with np.load(npz) as data:
        return {name: data[name] for name in ARRAYS}


def test_every_configuration_the_ids_and_presets_load_is_shipped():
    wanted = {c.key: c.label for c in shipped_configurations()}
    assert len(wanted) == 8  # v0, v1 x tetra80, tetra80-fast (changeover) x 4 layers, 1 layer
    missing = sorted(label for key, label in wanted.items() if key not in plan_cache.shipped_keys())
    assert not missing, f"not shipped (scripts/planner_bench.py --ship winding_env/planner/shipped): {missing}"
    stale = sorted(k[:12] for k in plan_cache.shipped_keys() - set(wanted))
    assert not stale, f"shipped entries no configuration loads: {stale}"


def test_every_shipped_entry_is_valid_and_feasible():
    for key in plan_cache.shipped_keys():
        hit = plan_cache.load(plan_cache.SHIPPED_DIR, key)
        assert hit is not None, key[:12]
        ref, report = hit
        assert report["feasible"] and report["failed_solves"] == 0 and ref.n_samples == report["n_samples"]


@pytest.mark.parametrize("env_id", ["TetraWinding-v0", "TetraWinding-v1"])
def test_gym_make_of_a_shipped_configuration_plans_nothing(env_id, empty_cache, caplog):
    env = gym.make(env_id, layers=1, scenario="changeover")  # both products of the preset
    try:
        ref = env.unwrapped.reference
    finally:
        env.close()
    assert _planned(caplog) == []
    assert len(_shipped_loads(caplog)) == 2  # tetra80 and tetra80-fast
    assert not list((empty_cache / "planner").glob("plan-*.npz"))  # nothing was written to the user's cache
    config = next(c for c in shipped_configurations() if (c.env_id, c.product, c.layers) == (env_id, "tetra80", 1))
    shipped = _shipped_arrays(config.key)
    for name in ARRAYS:
        np.testing.assert_array_equal(np.asarray(getattr(ref, name)), shipped[name])


def test_the_default_task_plans_nothing(empty_cache, caplog):
    env = gym.make("TetraWinding-v0")
    env.close()
    assert _planned(caplog) == [] and len(_shipped_loads(caplog)) == 1


def test_another_configuration_plans_and_caches_as_before(empty_cache, caplog):
    task = TaskConfig(layers=1, edges=1)
    ref, report = plan_with_report(task)
    assert not report.from_cache and len(_planned(caplog)) == 1 and _shipped_loads(caplog) == []
    assert plan_with_report(task)[1].from_cache  # cached in the user's directory, as before
    assert len(_planned(caplog)) == 1


def test_a_bad_shipped_entry_is_logged_and_replanned(tmp_path, monkeypatch, caplog):
    """A corrupted copy of the short task's entry in a stand-in shipped directory is never used."""
    task = TaskConfig(layers=1, edges=1)
    source = tmp_path / "plans"
    ref, _ = plan_with_report(task, cache_dir=source, shipped=False)
    shipped = tmp_path / "shipped"
    shipped.mkdir()
    key = plan_cache.cache_key(task, PlannerConfig())
    for path in plan_cache.entry_paths(source, key):
        shutil.copyfile(path, shipped / path.name)
    npz, manifest = plan_cache.entry_paths(shipped, key)
    data = bytearray(npz.read_bytes())
    data[len(data) // 2] ^= 0xFF
    npz.write_bytes(bytes(data))
    monkeypatch.setattr(plan_cache, "SHIPPED_DIR", shipped)
    caplog.set_level(logging.INFO, logger="winding_env.planner")
    fresh = tmp_path / "fresh"
    ref2, report2 = plan_with_report(task, cache_dir=fresh)
    assert not report2.from_cache and "does not match its manifest digest" in caplog.text
    assert len(_planned(caplog)) == 1
    np.testing.assert_array_equal(np.asarray(ref2.q), np.asarray(ref.q))
    assert plan_cache.load(fresh, key) is not None  # the replanned entry went to the user's cache
    assert json.loads(manifest.read_text())["key"] == key  # the shipped directory was left as it was


def test_entry_dir_finds_a_shipped_entry_behind_the_users_cache(empty_cache, caplog):
    config = next(c for c in shipped_configurations() if c.layers == 1 and c.env_id == "TetraWinding-v0"
                  and c.product == "tetra80")
    assert plan_cache.entry_dir(plan_cache.default_cache_dir(), config.key) == plan_cache.SHIPPED_DIR
    assert plan_cache.entry_dir(plan_cache.default_cache_dir(), config.key, shipped=False) is None


@pytest.mark.slow
def test_replanning_a_shipped_entry_gives_the_shipped_reference(tmp_path):
    """Today's planner on v0's 1-layer task (about 1 min) against its shipped entry: bit-identical on the machine
    that planned the shipped entries, within 1e-9 (m, rad) elsewhere."""
    config = next(c for c in shipped_configurations() if (c.env_id, c.product, c.layers)
                  == ("TetraWinding-v0", "tetra80", 1))
    ref, report = plan_with_report(config.task, config.planner, use_cache=False)
    assert report.feasible and not report.from_cache
    shipped = _shipped_arrays(config.key)
    for name in ARRAYS:
        np.testing.assert_allclose(np.asarray(getattr(ref, name)), shipped[name], rtol=0.0, atol=1e-9, err_msg=name)


@pytest.mark.parametrize("env_id", ["TetraWinding-v0", "TetraWinding-v1"])
def test_the_exact_check_gives_the_numbers_the_shipped_reports_hold(env_id):
    """The post-check evaluates the exact distances only where a minimum can lie: the same numbers as the
    exhaustive check that wrote the shipped reports."""
    from winding_env.planner.collision import max_polyline_distance
    from winding_env.planner.openloop import tcp_positions, verify_reference

    config = next(c for c in shipped_configurations() if (c.env_id, c.product, c.layers) == (env_id, "tetra80", 1))
    ref, report = plan_cache.load(plan_cache.SHIPPED_DIR, config.key)
    q, u = np.asarray(ref.q), np.asarray(ref.u)
    p, _, flange = tcp_positions(q, np.array(config.task.tcp_offset))
    numbers, violations = verify_reference(config.task, config.planner, q, u, p, flange)
    assert not violations
    for name, value in numbers.items():
        assert value == report[name], name
    assert max_polyline_distance(p, np.asarray(ref.waypoints)) == report["max_path_distance"]
