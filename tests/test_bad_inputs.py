"""Bad input everywhere public, one parametrised case per bad value: the env's keyword arguments, its ``config``,
``reset(options=...)`` and ``step``, the data of conditions, scenarios and products, the task, controller, plant
and target configurations, the tuners' configurations and budgets, and every script flag.

Each case asserts the error type (``ValueError``; for a script flag an argparse error, exit status 2) and that the
message names the argument. Where a simulation could follow, it is made impossible (planning, ``_run`` and
``gym.make`` in the scripts fail the test if reached), so every error is shown to come before anything is planned,
compiled or simulated.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import winding_env  # noqa: F401  (registers the id)
from agents.bo import BOConfig
from agents.feedforward import FeedforwardConfig
from agents.ilc import ILCConfig, ILCTuner
from agents.rl import RLConfig, RLTuner
from agents.space import WeightSpace
from winding_env.conditions import Conditions
from winding_env.envs import tetra_winding
from winding_env.envs.config import EnvConfig, config_from_kwargs
from winding_env.geometry import TetrahedralCore
from winding_env.kpi import KpiTargets, WindingTargets, target_keywords
from winding_env.nmpc import ControllerConfig
from winding_env.planner import plots
from winding_env.plant import PlantConfig
from winding_env.products import Product, get_product, register_product
from winding_env.reference import TaskConfig
from winding_env.scenarios import Change, Scenario, get_scenario

ROOT = Path(__file__).resolve().parents[1]
SHORT = {"layers": 1, "edges": 2}
NAN, INF = float("nan"), float("inf")


def _case_id(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _cases(table: list[tuple[str, list[Any]]]) -> list[Any]:
    """``[(argument, [bad values])]`` -> one pytest param per bad value, with the argument the message must name."""
    return [pytest.param(name, v, id=f"{name}={_case_id(v)}") for name, values in table for v in values]


@pytest.fixture
def no_planning(monkeypatch):
    """Planning a task (the first expensive thing the env does) fails the test."""

    def forbidden(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("validation let a bad argument through to planning")

    monkeypatch.setattr(tetra_winding, "task_data", forbidden)


# ---------------------------------------------------------------------------------------------- env kwargs
ENV_KWARGS = _cases([
    ("layers", [0, -1, 1.5, "2", NAN, True, 21, [1]]),
    ("edges", [0, -2, 1.5, "x", NAN, True, 9999]),
    ("edge_length", [NAN, INF, -0.08, 0, 5, "0.08", True, [0.08]]),
    ("core_center", [[NAN, 0, 0], [0, 0], "abc", [INF, 0, 0], [[1, 2, 3]], 5.0, [2, 0, 0], [True, 0, 0]]),
    ("tcp_speed", [NAN, -1, 0, 5, "fast", True]),
    ("rmse_target_mm", [NAN, -1, 0, INF, "1", True, 1e6, 1e-4]),
    ("rms_du_target", [NAN, -1, 0, INF, 11.0, 1e-6]),
    ("sat_target", [NAN, 0, 2.0, -0.1, 1e-5]),
    ("max_error_target_mm", [NAN, 0, -2, 1e4]),
    ("tilt_target_deg", [NAN, 0, 100]),
    ("alignment_target_deg", [NAN, -5, 91]),
    ("initial_q", [[NAN] * 3, [1] * 2, [0] * 3, [1e7] * 3, "abc", [-1] * 3, 1.0, [[1, 1, 1]], [True] * 3]),
    ("initial_r", [[NAN] * 6, [1] * 5, [2] * 6, [[1] * 6] * 2, [1e-7] * 6]),
    ("reward_weights", [[NAN] * 4, [1] * 3, [-1] * 4, "abcd", [INF] * 4, [[1, 1], [1, 1]], [1] * 6]),
    ("scenario", ["nope", 5, None, {"name": "x", "bad": 1}, {"changes": [{"kind": "zap"}]}, {"changes": 5},
                  {"base": 5}, {"base": {"payload_mass": -1}},
                  {"changes": [{"kind": "step", "at": 1, "set": {"payload_mass": 100}}]},
                  {"changes": [{"kind": "drift", "field": "payload_mass", "rate": [1] * 6}]}]),
    ("presets", ["v9", 1, None, ""]),
    ("product", ["nope", 5, None]),
    ("payload_mass", [NAN, -1, 100, "1", True, [1, 2]]),
    ("thread_tension", [NAN, -1, 1e4]),
    ("viscous_friction", [NAN, -1, [1] * 5, "x", [[1] * 6], [True] * 6]),
    ("coulomb_friction", [NAN, -1, [1] * 7]),
    ("servo_bandwidth", [NAN, 0, 5, 1e5, [250] * 5, [NAN] * 6]),
    ("joint_noise_std", [NAN, -1e-3, 1.0]),
    ("episode_length", [0, -1, 1.5, NAN, True, "10", 10**6]),
    ("abort_error_mm", [NAN, INF, -1, 0, 1, 1e6, "500", True]),
    ("solver", ["foo", 5, None, "RTI"]),
    ("ipopt_compiled", ["yes", 1, None]),
    ("wall_clock_kpis", ["yes", 0]),
    ("winding_errors", ["no", 1]),
    ("part_errors", ["no", 1]),
    ("pose_action", ["yes", 1]),
    ("nozzle_planner", ["on", 1, None]),
    ("plan_rate_target", ["x", 0]),
    ("clearance_target_mm", [NAN, 0, -1, 1e3, "1", True]),
    ("terminate_on_targets", ["yes", 1]),
    ("reference", ["nope", 5, None]),
    ("render_mode", ["human", 5]),
    ("bogus_kwarg", [1]),
])


@pytest.mark.parametrize(("name", "value"), ENV_KWARGS)
def test_env_kwarg_is_rejected_before_planning(name, value, no_planning):
    kwargs = {} if name in ("layers", "edges") else dict(SHORT)
    # gym.make handles render_mode itself (it wraps "human" in HumanRendering): the env's own check is tested
    make = tetra_winding.TetraWindingEnv if name == "render_mode" else lambda **kw: gym.make("TetraWinding-v0", **kw)
    with pytest.raises(ValueError, match=name):
        make(**kwargs, **{name: value})


def _dataclass_path(name: str) -> Any:
    """How the value of keyword ``name`` is given without keywords: the dataclass field that holds it (or None)."""
    for cls, owner in ((KpiTargets, "targets"), (WindingTargets, "winding_targets")):
        field_of = {kw: f for f, kw in target_keywords(cls).items()}
        if name in field_of:
            return lambda v: EnvConfig(**{owner: cls(**{field_of[name]: v})})
    if name in ("edge_length", "core_center", "tcp_speed"):
        return lambda v: Product(**{name: v})
    if name in Conditions.__dataclass_fields__:
        return lambda v: Conditions(**{name: v})
    if name in ("solver", "ipopt_compiled"):
        return lambda v: ControllerConfig(**{name: v})
    if name in EnvConfig.__dataclass_fields__ and name not in ("product", "scenario"):  # those take names here
        return lambda v: EnvConfig(**{name: v})
    return None


@pytest.mark.parametrize(("name", "value"), [p for p in ENV_KWARGS if _dataclass_path(p.values[0]) is not None])
def test_a_value_refused_as_a_keyword_is_refused_in_its_dataclass(name, value):
    """One validation path: the dataclass that holds a keyword's value refuses what the keyword refuses."""
    with pytest.raises(ValueError, match=name):
        _dataclass_path(name)(value)


def test_every_condition_field_is_a_keyword_and_every_target_keyword_sets_its_field():
    import inspect
    from dataclasses import fields

    keywords = inspect.signature(config_from_kwargs).parameters
    assert {f.name for f in fields(Conditions)} <= set(keywords)
    changed = {"payload_mass": 2.5, "rmse_target_mm": 0.5, "sat_target": 0.02, "tilt_target_deg": 20.0}
    config = config_from_kwargs(**changed)
    assert config.scenario.base.payload_mass == 2.5
    assert (config.targets.rmse_mm, config.targets.sat_ratio, config.winding_targets.tilt_max_deg) == (0.5, 0.02, 20.0)
    assert config_from_kwargs() == EnvConfig()  # the keywords' defaults are the dataclasses' own


ENV_COMBINATIONS = [
    pytest.param({"layers": 1, "edges": 9}, "edges", id="edges-beyond-one-layer"),
    pytest.param({"product": "tetra80-2layers", "edges": 17}, "edges", id="edges-beyond-the-product's-layers"),
    pytest.param({**SHORT, "abort_error_mm": 10.0, "max_error_target_mm": 20.0}, "abort_error_mm",
                 id="abort-bound-below-the-max-error-target"),
    pytest.param({**SHORT, "winding_errors": True, "reward_weights": [1] * 4}, "reward_weights",
                 id="reward-weights-of-the-four-errors-with-six"),
    pytest.param({**SHORT, "scenario": {"changes": [{"kind": "step", "at": 1, "product": "cube"}]}}, "product",
                 id="scenario-switching-to-an-unknown-product"),
    pytest.param({"config": EnvConfig(), **SHORT}, "config", id="config-and-keywords"),
]


@pytest.mark.parametrize(("kwargs", "name"), ENV_COMBINATIONS)
def test_env_kwarg_combination_is_rejected_before_planning(kwargs, name, no_planning):
    with pytest.raises(ValueError, match=name):
        gym.make("TetraWinding-v0", **kwargs)


def test_an_unreachable_core_is_rejected_by_name_before_the_planner_runs(monkeypatch):
    """Inside the 1.5 m box but out of the arm's reach: the path's inverse kinematics, not the planner, refuses it."""
    from winding_env.planner import openloop

    def forbidden(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("the open-loop planner ran on an unreachable task")

    monkeypatch.setattr(openloop, "_run_receding_horizon", forbidden)
    with pytest.raises(ValueError, match="core_center"):
        gym.make("TetraWinding-v0", layers=1, edges=1, core_center=(1.4, 0.0, 0.3))


ENV_CONFIG = _cases([
    ("product", ["tetra80", None]),
    ("scenario", ["nominal"]),
    ("planner", [None]),
    ("controller", [None, ControllerConfig(dt=0.01), ControllerConfig(tcp_offset=(0.0, 0.0, 0.2))]),
    ("plant", [None, PlantConfig(substeps=10)]),
    ("targets", [None]),
    ("winding_targets", [None]),
    ("layers", [0, "1", True]),
    ("edges", [0, 1.5]),
    ("episode_length", [0, 1.5]),
    ("reference", ["nope"]),
    ("initial_q", [(0.0, 1.0, 1.0), (1.0, 1.0), (NAN, 1.0, 1.0)]),
    ("initial_r", [(1.0,) * 5, (2.0,) * 6]),
    ("reward_weights", [(1.0,) * 3, (NAN,) * 4, ((1.0, 1.0), (1.0, 1.0))]),
    ("winding_errors", ["yes"]),
    ("part_errors", ["yes"]),
    ("pose_action", [1]),
    ("plan_rate_target", ["no"]),
    ("wall_clock_kpis", [1]),
    ("terminate_on_targets", ["no"]),
    ("abort_error_mm", [NAN, "500", 5.0]),
])


@pytest.mark.parametrize(("name", "value"), ENV_CONFIG)
def test_env_config_field_is_rejected(name, value):
    match = {"controller": "controller", "plant": "plant"}.get(name, name)
    with pytest.raises(ValueError, match=match):
        EnvConfig(**{name: value})


# ---------------------------------------------------------------------------------------------- reset and step
@pytest.fixture(scope="module")
def env():
    e = gym.make("TetraWinding-v0", **SHORT)
    e.reset(seed=0)
    yield e
    e.close()


@pytest.fixture
def no_repetition(env, monkeypatch):
    """Running a repetition fails the test."""

    def forbidden(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("validation let a bad argument through to a repetition")

    monkeypatch.setattr(env.unwrapped, "_run", forbidden)
    return env


RESET_OPTIONS = [
    pytest.param(5, "options", id="not-a-dict"),
    pytest.param(["Q"], "options", id="a-list"),
    pytest.param({"seed": 3}, "options", id="unknown-key"),
    pytest.param({"Q": [NAN] * 3}, r"options\['Q'\]", id="Q-nan"),
    pytest.param({"Q": [1, 1]}, r"options\['Q'\]", id="Q-two-values"),
    pytest.param({"Q": [[1, 1, 1]]}, r"options\['Q'\]", id="Q-nested"),
    pytest.param({"Q": [0] * 3}, r"options\['Q'\]", id="Q-zero"),
    pytest.param({"Q": [1e7] * 3}, r"options\['Q'\]", id="Q-above-bound"),
    pytest.param({"Q": None}, r"options\['Q'\]", id="Q-none"),
    pytest.param({"R": "abc"}, r"options\['R'\]", id="R-string"),
    pytest.param({"R": [2] * 6}, r"options\['R'\]", id="R-above-bound"),
    pytest.param({"R": [INF] * 6}, r"options\['R'\]", id="R-inf"),
    pytest.param({"snapshot": 5}, "snapshot", id="snapshot-not-a-dict"),
    pytest.param({"snapshot": {"version": 1}}, "snapshot", id="snapshot-incomplete"),
    pytest.param({"snapshot": {"version": 99}}, "snapshot", id="snapshot-other-version"),
    pytest.param({"snapshot": {}, "Q": [1] * 3}, "snapshot", id="snapshot-with-Q"),
    pytest.param({"snapshot": {}, "correction": None}, "snapshot", id="snapshot-with-correction"),
    pytest.param({"correction": 5}, "correction", id="correction-not-a-dict"),
    pytest.param({"correction": {"joints": [[0.0] * 6]}}, "correction", id="correction-without-tcp"),
    pytest.param({"correction": {"tcp": [[NAN] * 3]}}, "non-finite", id="correction-nan"),
    pytest.param({"correction": {"tcp": [[0.0] * 2]}}, r"shape \(K, 3\)", id="correction-two-columns"),
    pytest.param({"correction": {"tcp": [[1.0] * 3]}}, "exceeds the bound", id="correction-beyond-bound"),
    pytest.param({"correction": {"tcp": [[0.0] * 3] * 2, "joints": [[0.0] * 6] * 3}}, "samples",
                 id="correction-joints-other-length"),
]


@pytest.mark.parametrize(("options", "match"), RESET_OPTIONS)
def test_reset_option_is_rejected_before_a_repetition(options, match, no_repetition):
    with pytest.raises(ValueError, match=match):
        no_repetition.reset(options=options)


def test_a_snapshot_of_another_configuration_is_rejected(env, no_repetition):
    snap = env.unwrapped.snapshot()
    for bad in ({**snap, "obs": [0.0] * 6}, {**snap, "product": "tetra120"}, {**snap, "schedule": [[{"mass": 1}, "x"]]},
                {**snap, "np_random": 5}):
        with pytest.raises(ValueError, match="snapshot"):
            env.reset(options={"snapshot": bad})


ACTIONS = [
    pytest.param("abc", id="string"),
    pytest.param(None, id="none"),
    pytest.param({"a": 1}, id="dict"),
    pytest.param([NAN] * 9, id="nan"),
    pytest.param([INF] * 9, id="inf"),
    pytest.param([0.0] * 8, id="eight-values"),
    pytest.param([0.0] * 10, id="ten-values"),
    pytest.param(np.zeros((3, 3)), id="3x3"),
    pytest.param(["x"] * 9, id="strings"),
    pytest.param(np.zeros(9, dtype=complex), id="complex"),
    pytest.param([True] * 9, id="bools"),
    pytest.param([[0.0] * 9, [0.0]], id="ragged"),
]


@pytest.mark.parametrize("action", ACTIONS)
def test_step_action_is_rejected_before_a_repetition(action, no_repetition):
    with pytest.raises(ValueError, match="action"):
        no_repetition.step(action)


# ---------------------------------------------------------------------------------------------- data
def _change(kind: str, **spec: Any) -> Any:
    return lambda: Change(kind, spec)


DATA = [
    ("payload_mass", lambda: Conditions(payload_mass="1")),
    ("payload_mass", lambda: Conditions(payload_mass=True)),
    ("servo_bandwidth", lambda: Conditions(servo_bandwidth=[250.0] * 5)),
    ("viscous_friction", lambda: Conditions(viscous_friction=[True] * 6)),
    ("coulomb_friction", lambda: Conditions(coulomb_friction="x")),
    ("joint_noise_std", lambda: Conditions(joint_noise_std=-1.0)),
    ("conditions", lambda: Conditions.from_dict(5)),
    ("payload", lambda: Conditions.from_dict({"payload": 1.0})),
    ("kind", lambda: Change("zap", {})),
    ("kind", lambda: Change(5, {})),
    ("spec", lambda: Change("step", 5)),
    ("set", _change("step", at=1)),
    ("at", _change("step", at=1.5, set={"payload_mass": 1.0})),
    ("at", _change("step", at={"low": 5, "high": 1}, set={"payload_mass": 1.0})),
    ("payload_mass", _change("step", at=1, set={"payload_mass": 100.0})),
    ("payload_mass", _change("step", at=1, set={"payload_mass": [1.0] * 6})),
    ("payload_mass", _change("step", at=1, set={"payload_mass": ["a"] * 6})),
    ("payload_mass", _change("step", at=1, set={"payload_mass": {"low": 0.0, "high": 20.0}})),
    ("servo_bandwidth", _change("step", at=1, scale={"servo_bandwidth": -0.5})),
    ("field", _change("step", at=1, set={"mass": 1.0})),
    ("rate", _change("drift", field="payload_mass", rate=NAN)),
    ("low", _change("drift", field="payload_mass", rate=1.0, low=5.0, high=1.0)),
    ("high", _change("drift", field="payload_mass", rate=1.0, high=20.0)),
    ("sigma", _change("walk", field="thread_tension", sigma=-1.0)),
    ("probability", _change("jumps", field="thread_tension", probability=1.5, size=1.0)),
    ("probability", _change("jumps", field="thread_tension", probability=NAN, size=1.0)),
    ("servo_bandwidth", _change("ramp", field="servo_bandwidth", end=5.0)),
    ("field", _change("ramp", field="mass", end=1.0)),
    ("end", _change("ramp", field="payload_mass")),
    ("speed", _change("drift", field="payload_mass", rate=1.0, speed=2.0)),
    ("name", lambda: Scenario("")),
    ("episode_length", lambda: Scenario("x", episode_length=0)),
    ("product", lambda: Scenario("x", product="cube")),
    ("base", lambda: Scenario("x", base=5)),
    ("changes", lambda: Scenario("x", changes=(5,))),
    ("changes", lambda: Scenario("x", changes=5)),
    ("description", lambda: Scenario("x", description=5)),
    ("scenario", lambda: Scenario.from_dict(5)),
    ("changes", lambda: Scenario.from_dict({"changes": {"kind": "step"}})),
    ("scenario", lambda: get_scenario("hurricane")),
    ("product", lambda: get_product("cube")),
    ("name", lambda: register_product("", Product())),
    ("product", lambda: register_product("tetra-new", 5)),
    ("edge_length", lambda: Product(edge_length="0.08")),
    ("edge_length", lambda: Product(edge_length=True)),
    ("core_center", lambda: Product(core_center=(5.0, 0.0, 0.0))),
    ("core_center", lambda: Product(core_center="abc")),
    ("tcp_speed", lambda: Product(tcp_speed=True)),
    ("layers", lambda: Product(layers="x")),
    ("layers", lambda: Product(layers=2.5)),
    ("core", lambda: TaskConfig(core=5)),
    ("layers", lambda: TaskConfig(layers=0)),
    ("layers", lambda: TaskConfig(layers="x")),
    ("edges", lambda: TaskConfig(layers=1, edges=0)),
    ("edges", lambda: TaskConfig(layers=1, edges="x")),
    ("contact_offset", lambda: TaskConfig(contact_offset=-0.01)),
    ("tcp_offset", lambda: TaskConfig(tcp_offset=(0.0, 0.0))),
    ("tcp_offset", lambda: TaskConfig(tcp_offset=(0.0, 0.0, 2.0))),
    ("tcp_speed", lambda: TaskConfig(tcp_speed=NAN)),
    ("tcp_accel", lambda: TaskConfig(tcp_accel=INF)),
    ("dt", lambda: TaskConfig(dt=0.0)),
    ("velocity_margin", lambda: TaskConfig(velocity_margin=1.5)),
    ("edge_length", lambda: TetrahedralCore(edge_length=NAN)),
    ("edge_length", lambda: TetrahedralCore(edge_length="x")),
    ("center", lambda: TetrahedralCore(center=(0.0, 0.0))),
    ("yaw", lambda: TetrahedralCore(yaw=NAN)),
    ("horizon", lambda: ControllerConfig(horizon=0)),
    ("horizon", lambda: ControllerConfig(horizon=NAN)),
    ("horizon", lambda: ControllerConfig(horizon="x")),
    ("dt", lambda: ControllerConfig(dt=-1.0)),
    ("solver", lambda: ControllerConfig(solver="x")),
    ("max_iter", lambda: ControllerConfig(max_iter=INF)),
    ("tol", lambda: ControllerConfig(tol=0.0)),
    ("kkt_tol", lambda: ControllerConfig(kkt_tol=2.0)),
    ("max_solve_time", lambda: ControllerConfig(max_solve_time=0.0)),
    ("gn_step_tol", lambda: ControllerConfig(gn_step_tol=-1.0)),
    ("tcp_offset", lambda: ControllerConfig(tcp_offset=(0.0, 0.0, 1.0))),
    ("qp_max_iter", lambda: ControllerConfig(qp_max_iter=1.5)),
    ("gn_iterations", lambda: ControllerConfig(gn_iterations=0)),
    ("ipopt_compiled", lambda: ControllerConfig(ipopt_compiled=1)),
    ("physics_dt", lambda: PlantConfig(physics_dt=0.0)),
    ("physics_dt", lambda: PlantConfig(physics_dt="x")),
    ("substeps", lambda: PlantConfig(substeps=NAN)),
    ("substeps", lambda: PlantConfig(substeps=1.5)),
    ("rmse_mm", lambda: KpiTargets(rmse_mm=0.0)),
    ("rms_du", lambda: KpiTargets(rms_du=NAN)),
    ("sat_ratio", lambda: KpiTargets(sat_ratio="x")),
    ("max_error_mm", lambda: KpiTargets(max_error_mm=True)),
    ("tilt_max_deg", lambda: WindingTargets(tilt_max_deg=0.0)),
    ("alignment_rms_deg", lambda: WindingTargets(alignment_rms_deg=100.0)),
]


@pytest.mark.parametrize(("name", "build"), [pytest.param(n, b, id=f"{n}-{i}") for i, (n, b) in enumerate(DATA)])
def test_data_definition_is_rejected(name, build):
    with pytest.raises(ValueError, match=name):
        build()


# ---------------------------------------------------------------------------------------------- tuners
TUNER_CONFIGS = [pytest.param(cls, name, v, id=f"{cls.__name__}.{name}={_case_id(v)}")
                 for cls, table in (
    (ILCConfig, [("param", ["x", 5]), ("scale", ["x"]), ("mode", ["x"]), ("differences", ["x"]),
                 ("refresh", ["x"]), ("delta", [NAN, -1, INF, "x", 7.0]),
                 ("alpha", [(NAN,) * 4, (1,) * 3, (-1,) * 4, "abcd", (INF,) * 4, (0,) * 4]),
                 ("beta", [NAN, 0, INF, "x"]), ("margin", [NAN, -1, 2.0]), ("l_max", [0, 1.5, NAN, "3"]),
                 ("eps", [NAN, -1, "x"]), ("stop_on_targets", ["yes"]), ("max_step", [0, NAN, INF]),
                 ("min_step", [NAN, -1]), ("initial_q", [(NAN,) * 3, (1,) * 2, (0,) * 3]),
                 ("initial_r", [(1,) * 5, (2,) * 6]), ("sensitivity", [5]), ("monitor", ["yes", 1]),
                 ("alpha", [(1,) * 5, (NAN,) * 6]), ("tune_pose", ["yes", 1]),
                 ("initial_pose", [(0.1,), (1e3, 1.0), (0.1, NAN), "ab"]), ("safe", ["yes", 1]),
                 ("safe_step", [0, -1, NAN, INF, 7.0, "x"]), ("law", ["x", 5, None]),
                 ("trust_radius", [0, -1, NAN, INF, 13.0, "x"]), ("rearm_radius", [0, -1, NAN, INF, 3.5, "x"]),
                 ("rearm_below", [0, -0.5, NAN, INF, 1.5, "x"])]),
    (BOConfig, [("param", ["x"]), ("budget", [0, 1.5, NAN, "x"]), ("n_initial_points", [-1, 1.5, NAN]),
                ("initial_point_generator", ["x", 5]), ("xi", [NAN, -1, INF]), ("exploration_ratio", [NAN, -1]),
                ("sigma_floor", [NAN, -1]), ("n_candidates", [0, -1, 1.5]), ("transform", ["x"]),
                ("gp_restarts", [-1, 1.5]), ("acq_optimizer", ["x"]), ("batch_size", [0, 1.5, 65, True])]),
    (RLConfig, [("algo", ["x"]), ("param", ["x"]), ("learning_rate", [NAN, -1, 0, INF]),
                ("learning_starts", [-1, 1.5]), ("batch_size", [0, 1.5]), ("gamma", [NAN, -0.1, 1.5]),
                ("n_steps", [0, 1]), ("net_arch", [(0,), (-1,), "ab", (1.5,), 64]), ("gradient_steps", [0, 1.5]),
                ("device", [5, "gpu"]), ("buffer_size", [0, 1.5, True]), ("torch_threads", [-1, 2.5]),
                ("stop_on_targets", ["no", 0]), ("reward", ["x", 5, None]),
                ("initial_weights", ["abc", {"Q": [1.0] * 3}, {"Q": [1.0] * 3, "R": [0.0] * 6},
                                     {"Q": [1.0] * 3, "R": [1.0] * 6, "pose": [1.0]}, {"Q": [NAN] * 3, "R": [1.0] * 6},
                                     {"Q": [1.0] * 3, "R": [1.0] * 6, "S": [1.0]}, {"Q": "abc", "R": [1.0] * 6}])]),
    (FeedforwardConfig, [("gain", [0, -0.5, 2.0, NAN, "x", True]), ("lead", [-1, 51, 1.5, "2"]),
                         ("q_filter", ["x", 5]), ("window", [0, 4, 203, 1.5]), ("cutoff_hz", [0, 62.5, NAN]),
                         ("joints", ["yes", 1]), ("growth_tolerance", [-0.1, 11, NAN]),
                         ("max_backoffs", [-1, 11, 1.5]), ("reset_ratio", [0.4, 101, NAN])]),
    (WeightSpace, [("structure", ["x"]), ("scale", ["x"]), ("base_q", [(NAN,) * 3, (1,) * 2, (1e7,) * 3]),
                   ("base_r", [(2,) * 6, "abcdef"]), ("pose", ["yes", 1]), ("tune_pose", ["yes", 1]),
                   ("base_pose", [(0.1,), (1e3, 1.0), (0.1, 1e4), (NAN, 1.0)])]),
) for name, values in table for v in values]


@pytest.mark.parametrize(("cls", "name", "value"), TUNER_CONFIGS)
def test_tuner_config_field_is_rejected(cls, name, value):
    with pytest.raises(ValueError, match=name):
        cls(**{name: value})


@pytest.mark.parametrize("budget", [0, -1, 1.5, NAN, "3", True])
def test_tuner_run_budget_is_rejected_before_a_repetition(budget, no_repetition):
    with pytest.raises(ValueError, match="budget"):
        ILCTuner().run(no_repetition, budget=budget)


def test_tuner_run_hold_without_budget_is_rejected(no_repetition):
    with pytest.raises(ValueError, match="budget"):
        ILCTuner().run(no_repetition, hold=True)


@pytest.mark.parametrize("budget", [0, 1.5, "10", None])
def test_rl_learn_budget_is_rejected_before_training(budget, no_repetition):
    with pytest.raises(ValueError, match="budget"):
        RLTuner().learn(no_repetition, budget=budget)


def test_every_tuner_config_field_has_a_case():
    """A field added to a tuner configuration needs its bad values here."""
    from dataclasses import fields

    covered = {(p.values[0], p.values[1]) for p in TUNER_CONFIGS}
    for cls in (ILCConfig, BOConfig, RLConfig, FeedforwardConfig, WeightSpace):
        missing = [f.name for f in fields(cls) if (cls, f.name) not in covered]
        assert not missing, f"{cls.__name__} fields without a bad-input case: {missing}"


# ---------------------------------------------------------------------------------------------- scripts


@pytest.fixture(scope="module")
def scripts():
    names = ("tune", "demo", "plot_path", "solver_bench", "compare", "landscape", "soak", "convergence")
    return {name: importlib.import_module(f"agents.cli.{name}") for name in names}


@pytest.fixture(scope="module")
def a_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("bad-inputs") / "a_file.txt"
    path.write_text("not a directory")
    return path


#: (script, argv, the flag the error must name); ``FILE`` stands for an existing regular file.
FILE = "<file>"
SCRIPT_CASES = [
    ("tune", ["--agent", "x"], "--agent"),
    ("tune", [], "--agent"),
    ("tune", ["--agent", "ilc", "--layers", "0"], "--layers"),
    ("tune", ["--agent", "ilc", "--layers", "x"], "--layers"),
    ("tune", ["--agent", "ilc", "--layers", "21"], "--layers"),
    ("tune", ["--agent", "ilc", "--edges", "0"], "--edges"),
    ("tune", ["--agent", "ilc", "--layers", "1", "--edges", "9"], "--edges"),
    ("tune", ["--agent", "ilc", "--seed", "-1"], "--seed"),
    ("tune", ["--agent", "ilc", "--seed", "1.5"], "--seed"),
    ("tune", ["--agent", "ilc", "--out", FILE], "--out"),
    ("tune", ["--agent", "ilc", "--joint-noise-std", "nan"], "--joint-noise-std"),
    ("tune", ["--agent", "ilc", "--joint-noise-std", "-1e-3"], "--joint-noise-std"),
    ("tune", ["--agent", "ilc", "--joint-noise-std", "1"], "--joint-noise-std"),
    ("tune", ["--agent", "bo", "--budget", "0"], "--budget"),
    ("tune", ["--agent", "bo", "--budget", "1.5"], "--budget"),
    ("tune", ["--agent", "ilc", "--param", "x"], "--param"),
    ("tune", ["--agent", "bo", "--param", "ratio"], "param"),
    ("tune", ["--agent", "rl", "--param", "ratio"], "param"),
    ("tune", ["--agent", "ilc", "--mode", "x"], "--mode"),
    ("tune", ["--agent", "ilc", "--scale", "x"], "--scale"),
    ("tune", ["--agent", "ilc", "--delta", "nan"], "--delta"),
    ("tune", ["--agent", "ilc", "--delta", "0"], "--delta"),
    ("tune", ["--agent", "ilc", "--delta", "7"], "--delta"),
    ("tune", ["--agent", "ilc", "--differences", "x"], "--differences"),
    ("tune", ["--agent", "ilc", "--alpha", "1", "1", "1", "nan"], "--alpha"),
    ("tune", ["--agent", "ilc", "--alpha", "1", "1", "1", "-1"], "--alpha"),
    ("tune", ["--agent", "ilc", "--alpha", "1", "1", "1"], "--alpha"),
    ("tune", ["--agent", "ilc", "--alpha", "0", "0", "0", "0"], "--alpha"),
    ("tune", ["--agent", "ilc", "--beta", "0"], "--beta"),
    ("tune", ["--agent", "ilc", "--beta", "inf"], "--beta"),
    ("tune", ["--agent", "ilc", "--margin", "-1"], "--margin"),
    ("tune", ["--agent", "ilc", "--margin", "2"], "--margin"),
    ("tune", ["--agent", "ilc", "--refresh", "x"], "--refresh"),
    ("tune", ["--agent", "ilc", "--l-max", "0"], "--l-max"),
    ("tune", ["--agent", "ilc", "--sensitivity", "/nonexistent/S.npy"], "--sensitivity"),
    ("tune", ["--agent", "ilc", "--sensitivity", FILE], "--sensitivity"),
    ("tune", ["--agent", "ilc", "--save-sensitivity", "S.txt"], "--save-sensitivity"),
    ("tune", ["--agent", "ilc", "--save-sensitivity", "/nonexistent/dir/S.npy"], "--save-sensitivity"),
    ("tune", ["--agent", "bo", "--xi", "-1"], "--xi"),
    ("tune", ["--agent", "bo", "--xi", "nan"], "--xi"),
    ("tune", ["--agent", "bo", "--n-initial-points", "-1"], "--n-initial-points"),
    ("tune", ["--agent", "rl", "--algo", "x"], "--algo"),
    ("tune", ["--agent", "rl", "--eval-seeds", "0", "-1"], "--eval-seeds"),
    ("tune", ["--agent", "rl", "--model", "/nonexistent/model.zip"], "--model"),
    ("tune", ["--agent", "ilc", "--bogus"], "--bogus"),
    ("compare", ["--layers", "0"], "--layers"),
    ("compare", ["--edges", "-1"], "--edges"),
    ("compare", ["--layers", "1", "--edges", "9"], "--edges"),
    ("compare", ["--seed", "-1"], "--seed"),
    ("compare", ["--out", FILE], "--out"),
    ("compare", ["--bo-budget", "0"], "--bo-budget"),
    ("compare", ["--bo-param", "x"], "--bo-param"),
    ("compare", ["--ilc-reps", "0"], "--ilc-reps"),
    ("compare", ["--rl-model", "/nonexistent/model.zip"], "--rl-model"),
    ("compare", ["--rl-algo", "x"], "--rl-algo"),
    ("compare", ["--rl-param", "x"], "--rl-param"),
    ("landscape", ["--layers", "0"], "--layers"),
    ("landscape", ["--presets", "v9"], "--presets"),
    ("landscape", ["--edges", "0"], "--edges"),
    ("landscape", ["--layers", "1", "--edges", "9"], "--edges"),
    ("landscape", ["--setting", "1e7,1"], "--setting"),
    ("landscape", ["--setting", "nan,1"], "--setting"),
    ("landscape", ["--setting", "100"], "--setting"),
    ("landscape", ["--setting", "100,2"], "--setting"),
    ("landscape", ["--solver", "x"], "--solver"),
    ("landscape", ["--payload-mass", "-1"], "--payload-mass"),
    ("landscape", ["--payload-mass", "100"], "--payload-mass"),
    ("landscape", ["--payload-mass", "nan"], "--payload-mass"),
    ("landscape", ["--servo-bandwidth", "0"], "--servo-bandwidth"),
    ("landscape", ["--servo-bandwidth", "inf"], "--servo-bandwidth"),
    ("landscape", ["--seed", "-1"], "--seed"),
    ("landscape", ["--out", FILE], "--out"),
    ("landscape", ["--x", "13"], "--x"),
    ("landscape", ["--x", "3:2:0.5"], "--x"),
    ("landscape", ["--x", "a"], "--x"),
    ("landscape", ["--scenario", "storm"], "--scenario"),
    ("landscape", ["--scenarios", "wear,storm"], "--scenarios"),
    ("landscape", ["--calibrate", "--scenario-file", FILE], "--scenario-file"),  # not JSON
    ("landscape", ["--calibrate", "--scenario-file", "no/such/scenario.json"], "--scenario-file"),
    ("landscape", ["--repetition", "-1"], "--repetition"),
    ("landscape", ["--repetition", "x"], "--repetition"),
    ("landscape", ["--seed", "a-b"], "--seed"),
    ("landscape", ["--seeds", "-1"], "--seeds"),
    ("landscape", ["--seeds", "3-1"], "--seeds"),
    ("landscape", ["--thread-tension", "-1"], "--thread-tension"),
    ("landscape", ["--viscous-friction", "1,2"], "--viscous-friction"),
    ("landscape", ["--coulomb-friction", "nan"], "--coulomb-friction"),
    ("landscape", ["--servo-bandwidth", "5"], "--servo-bandwidth"),
    ("landscape", ["--joint-noise-std", "1"], "--joint-noise-std"),
    ("landscape", ["--product", "cube"], "--product"),
    ("landscape", ["--executor", "threads"], "--executor"),
    ("landscape", ["--workers", "0"], "--workers"),
    ("landscape", ["--scheduler", "tcp://h:1"], "--scheduler"),
    ("tune", ["--agent", "ilc", "--resume", FILE], "--resume"),
    ("tune", ["--agent", "ilc", "--executor", "threads"], "--executor"),
    ("tune", ["--agent", "ilc", "--workers", "0"], "--workers"),
    ("tune", ["--agent", "ilc", "--scheduler", "nowhere"], "--scheduler"),
    ("tune", ["--agent", "ilc", "--scheduler", "tcp://h:1"], "--scheduler"),
    ("tune", ["--agent", "bo", "--batch-size", "0"], "--batch-size"),
    ("tune", ["--agent", "ilc", "--batch-size", "2"], "--batch-size"),
    ("tune", ["--agent", "rl", "--scenario", "storm"], "--scenario"),
    ("tune", ["--agent", "rl", "--train-seeds", "5-2"], "--train-seeds"),
    ("tune", ["--agent", "rl", "--train-seeds", "x"], "--train-seeds"),
    ("tune", ["--agent", "rl", "--eval-seeds", "-1"], "--eval-seeds"),
    ("tune", ["--agent", "rl", "--checkpoint-every", "-1"], "--checkpoint-every"),
    ("compare", ["--resume", FILE], "--resume"),
    ("compare", ["--bo-seeds", "-1"], "--bo-seeds"),
    ("compare", ["--bo-seeds", "1", "x"], "--bo-seeds"),
    ("compare", ["--executor", "threads"], "--executor"),
    ("compare", ["--workers", "x"], "--workers"),
    ("compare", ["--executor", "dask", "--scheduler", "nowhere"], "--scheduler"),
    ("demo", ["--layers", "0"], "--layers"),
    ("demo", ["--edges", "x"], "--edges"),
    ("demo", ["--layers", "1", "--edges", "9"], "--edges"),
    ("demo", ["--seed", "-1"], "--seed"),
    ("demo", ["--out", FILE], "--out"),
    ("demo", ["--ship-sweep", FILE], "--ship-sweep"),
    ("plot_path", ["--layers", "0"], "--layers"),
    ("plot_path", ["--edges", "0"], "--edges"),
    ("plot_path", ["--layers", "1", "--edges", "9"], "--edges"),
    ("plot_path", ["--out", FILE], "--out"),
    ("plot_path", ["--cache-dir", FILE], "--cache-dir"),
    ("soak", ["--cycles", "-1"], "--cycles"),
    ("soak", ["--repetitions", "x"], "--repetitions"),
    ("soak", ["--warmup", "-1"], "--warmup"),
    ("soak", ["--rss-limit-mb", "0"], "--rss-limit-mb"),
    ("soak", ["--rss-limit-mb", "nan"], "--rss-limit-mb"),
    ("soak", ["--layers", "0"], "--layers"),
    ("soak", ["--edges", "0"], "--edges"),
    ("soak", ["--layers", "1", "--edges", "9"], "--edges"),
    ("soak", ["--seed", "-1"], "--seed"),
    ("soak", ["--json", "soak.txt"], "--json"),
    ("soak", ["--json", FILE + "/soak.json"], "--json"),
    ("solver_bench", ["--layers", "0"], "--layers"),
    ("solver_bench", ["--scale-layers", "x"], "--scale-layers"),
    ("solver_bench", ["--scale-episode-length", "0"], "--scale-episode-length"),
    ("solver_bench", ["--rounds", "0"], "--rounds"),
    ("solver_bench", ["--repeats", "0"], "--repeats"),
    ("solver_bench", ["--compare-env", "TetraWinding-v9"], "--compare-env"),
    ("solver_bench", ["--env", "TetraWinding-v1", "--compare-env", "TetraWinding-v1"], "--compare-env"),
    ("tune", ["--agent", "ilc", "--law", "x"], "--law"),
    ("tune", ["--agent", "ilc", "--law", "robust", "--param", "tied"], "param"),  # the robust law's one space
    ("convergence", ["--layers", "0"], "--layers"),
    ("convergence", ["--edges", "0"], "--edges"),
    ("convergence", ["--layers", "1", "--edges", "9"], "--edges"),
    ("convergence", ["--tuners", "ilc-typo"], "--tuners"),
    ("convergence", ["--tuners", "ilc,ilc-safe"], "--tuners"),
    ("convergence", ["--agent", "no_such_module:Tuner"], "--agent"),
    ("convergence", ["--log-q", "7"], "--log-q"),
    ("convergence", ["--log-q", "x"], "--log-q"),
    ("convergence", ["--log-r", "1"], "--log-r"),
    ("convergence", ["--sobol", "0"], "--sobol"),
    ("convergence", ["--sobol-seed", "-1"], "--sobol-seed"),
    ("convergence", ["--q-range", "1"], "--q-range"),
    ("convergence", ["--q-range", "3,1"], "--q-range"),
    ("convergence", ["--r-range", "-7,0"], "--r-range"),
    ("convergence", ["--env", "TetraWinding-v1", "--axis", "1e3", "--posture", "1"], "--axis"),
    ("convergence", ["--env", "TetraWinding-v1", "--axis", "1"], "--axis"),
    ("convergence", ["--env", "TetraWinding-v1", "--axis", "1", "--posture", "0"], "--posture"),
    ("convergence", ["--axis", "1", "--posture", "1"], "--axis"),  # v0 has no pose weights
    ("convergence", ["--seeds", "-1"], "--seeds"),
    ("convergence", ["--budget", "0"], "--budget"),
    ("convergence", ["--out", FILE], "--out"),
    ("convergence", ["--executor", "threads"], "--executor"),
    ("convergence", ["--workers", "0"], "--workers"),
    ("convergence", ["--scheduler", "tcp://h:1"], "--scheduler"),
    ("solver_bench", ["--against", FILE], "--against"),
    ("solver_bench", ["--against", ".", "--profile"], "--against"),
    *[(name, [*pre, "--env", bad], "--env")
      for name, pre in (("tune", ["--agent", "ilc"]), ("compare", []), ("landscape", []), ("demo", []),
                        ("plot_path", []), ("soak", []), ("solver_bench", []), ("convergence", []))
      for bad in ("TetraWinding-v9", "tetrawinding-v1", "")],
]


def test_the_benchmarks_no_figures_flag_takes_no_value(capsys):
    from agents.cli import benchmark

    with pytest.raises(SystemExit) as err:
        benchmark.main(["--no-figures=yes", "--out", "never-written"])
    assert err.value.code == 2
    assert "argument --no-figures: ignored explicit argument 'yes'" in capsys.readouterr().err


@pytest.mark.parametrize(("script", "argv", "flag"),
                         [pytest.param(s, a, f, id=f"{s}:{' '.join(a)}") for s, a, f in SCRIPT_CASES])
def test_script_flag_is_an_argparse_error_before_anything_runs(script, argv, flag, scripts, a_file, monkeypatch,
                                                               capsys):
    mod = scripts[script]

    def forbidden(*args: Any, **kwargs: Any) -> None:
        raise AssertionError(f"{script}: a bad flag got past argparse")

    monkeypatch.setattr(gym, "make", forbidden)
    for planning in (mod, plots):  # plot_path plans through winding_env.planner.plots
        if hasattr(planning, "plan_with_report"):
            monkeypatch.setattr(planning, "plan_with_report", forbidden)
    argv = [a.replace(FILE, str(a_file)) for a in argv]
    with pytest.raises(SystemExit) as exit_info:
        mod.main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert f"error: argument {flag}" in err or (flag in err and "error:" in err), err


#: Bad values of the benchmark's RL flags (``FILE``: an existing file that is no saved policy).
BENCHMARK_RL_CASES = [
    (["--rl-scenario", "storm"], "--rl-scenario"),
    (["--rl-scenario", "wear,random"], "--rl-scenario"),
    (["--seeds", "1000"], "--seeds"),  # a training seed, without --training-seeds
    (["--training-seeds", "1001", "--tuners", "fixed-robust"], "--training-seeds"),  # fixed-robust's sample
    (["--training-seeds", "1200", "--tuners", "rl", "--rl-budget", "400"], "--training-seeds"),  # RL's ones
    (["--tuners", "rl", "--model", FILE], "--model"),
    (["--model", "/nonexistent/model.zip"], "--model"),
]


@pytest.mark.parametrize(("argv", "flag"), [pytest.param(a, f, id=" ".join(a)) for a, f in BENCHMARK_RL_CASES])
def test_benchmark_rl_flag_is_an_argparse_error_before_anything_runs(argv, flag, a_file, tmp_path, monkeypatch,
                                                                      capsys):
    from agents.cli import benchmark

    def forbidden(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("benchmark: a bad flag got past argparse")

    monkeypatch.setattr(gym, "make", forbidden)
    argv = [a.replace(FILE, str(a_file)) for a in argv]
    with pytest.raises(SystemExit) as exit_info:
        benchmark.main(["--layers", "1", "--scenarios", "random", *argv, "--out", str(tmp_path / "run")])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert f"error: argument {flag}" in err or (flag in err and "error:" in err), err
    assert not (tmp_path / "run").exists()


def test_every_script_flag_has_a_case(scripts):
    """A flag added to a script needs its bad values here (flags without a value, like --refine, excepted)."""
    import argparse

    for name, mod in scripts.items():
        if hasattr(mod, "build_parser"):
            parser = mod.build_parser()
        else:  # landscape builds its parser in main: catch it there
            parsers: list[argparse.ArgumentParser] = []
            original = argparse.ArgumentParser.parse_args

            def capture(self: argparse.ArgumentParser, *args: Any, seen: list = parsers, **kwargs: Any) -> Any:
                seen.append(self)
                raise SystemExit(0)

            argparse.ArgumentParser.parse_args = capture  # type: ignore[method-assign]
            try:
                with pytest.raises(SystemExit):
                    mod.main([])
            finally:
                argparse.ArgumentParser.parse_args = original  # type: ignore[method-assign]
            parser = parsers[0]
        flags = {opt for action in parser._actions for opt in action.option_strings
                 if opt.startswith("--") and action.nargs != 0 and not isinstance(action, argparse._HelpAction)}
        covered = {f for s, _, f in SCRIPT_CASES if s == name}
        assert not flags - covered, f"{name}: flags without a bad-input case: {sorted(flags - covered)}"


@pytest.mark.parametrize("argv", [["--training-seeds", "999"], ["--training-seeds", "1000", "1000"],
                                  ["--training-seeds", "1000-999"], ["--training-seeds", "x"],
                                  ["--training-seeds", "1000", "--seeds", "0"]],
                         ids=lambda a: " ".join(a))
def test_benchmark_training_seeds_are_an_argparse_error_before_anything_runs(argv, monkeypatch, capsys, tmp_path):
    from agents.cli import benchmark

    def forbidden(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("benchmark: a bad --training-seeds got past argparse")

    monkeypatch.setattr(gym, "make", forbidden)
    with pytest.raises(SystemExit) as exit_info:
        benchmark.main([*argv, "--scenarios", "nominal", "--tuners", "fixed-identity", "--out", str(tmp_path / "x")])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "--training-seeds" in err and "error:" in err, err
    assert not (tmp_path / "x").exists()

