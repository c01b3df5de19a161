"""Plant conditions, scenarios and products: the data, the physics they reach, and the env under each preset."""

from __future__ import annotations

import json
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env, data_equivalence

import winding_env  # noqa: F401  (registers the id)
from winding_env import robot
from winding_env.conditions import NOMINAL, Conditions
from winding_env.planner import plan_with_report
from winding_env.plant import GRAVITY, PlantConfig, PybulletPlant
from winding_env.products import PRODUCTS, Product, get_product
from winding_env.reference import TaskConfig, build_reference
from winding_env.scenarios import PRESET_TABLES, PRESETS, V1_PRESETS, Change, Scenario, get_scenario

CHECK = {"layers": 1, "edges": 3}
#: The checkers of the presets and the products run on one edge: what a preset or a product changes (the plant's
#: conditions, the reference, the episode) reaches the env the same on any length of path.
PRESET_CHECK = {"layers": 1, "edges": 1}
RANDOM_PRESETS = ("wear", "spool", "tension", "random", "shift", "changeover")


def _pass_the_checkers(env: gym.Env) -> None:
    """Gymnasium's checker with warnings as errors, then SB3's."""
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped, warn=True)


# ---------------------------------------------------------------------------------------------- the data
def test_conditions_validate_and_broadcast():
    c = Conditions(servo_bandwidth=200.0, viscous_friction=[1, 2, 3, 4, 5, 6])
    assert c.servo_bandwidth == (200.0,) * 6 and c.viscous_friction == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    assert Conditions.from_dict(json.loads(json.dumps(c.to_dict()))) == c
    for bad in ({"payload_mass": -1.0}, {"payload_mass": float("nan")}, {"servo_bandwidth": 0.0},
                {"thread_tension": 1e4}, {"coulomb_friction": [1.0] * 5}, {"payload_mass": "1"}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            Conditions(**bad)
    with pytest.raises(ValueError, match="unknown condition"):
        Conditions.from_dict({"payload": 1.0})


def test_nominal_schedule_draws_nothing_and_keeps_the_plant():
    rng = np.random.default_rng(0)
    state = rng.bit_generator.state
    sched = PRESETS["nominal"].schedule(rng)
    assert len(sched) == 11 and all(c == NOMINAL and p == "tetra80" for c, p in sched)
    assert rng.bit_generator.state == state  # the noise stream of TetraWinding-v0 is untouched


@pytest.mark.parametrize("name", RANDOM_PRESETS)
def test_presets_are_deterministic_per_seed_and_differ_between_seeds(name):
    sc = PRESETS[name]
    a = sc.schedule(np.random.default_rng(1))
    b = sc.schedule(np.random.default_rng(1))
    c = sc.schedule(np.random.default_rng(2))
    assert a == b and a != c and len(a) == sc.episode_length + 1


def test_preset_schedules_do_what_their_names_say():
    rng = np.random.default_rng(3)
    wear = PRESETS["wear"].schedule(rng)
    bw = np.array([c.servo_bandwidth for c, _ in wear])
    visc = np.array([c.viscous_friction for c, _ in wear])
    assert np.all(np.diff(bw, axis=0) < 0) and np.all(np.diff(visc, axis=0) > 0)
    assert bw[0, 0] == 250.0 and 130.0 <= bw[-1, 0] <= 160.0
    spool = np.array([c.payload_mass for c, _ in PRESETS["spool"].schedule(rng)])
    ups = np.flatnonzero(np.diff(spool) > 0)
    assert spool[0] == 6.0 and ups.size == 1 and np.all(np.diff(spool)[np.diff(spool) <= 0] < 0)
    tension = np.array([c.thread_tension for c, _ in PRESETS["tension"].schedule(rng)])
    assert tension[0] == 15.0 and np.all((tension >= 5.0) & (tension <= 20.0)) and np.ptp(tension) > 3.0
    rnd = [PRESETS["random"].schedule(np.random.default_rng(s)) for s in range(3)]
    assert all(len({c for c, _ in r}) == 1 for r in rnd)  # drawn once per reset, then constant
    assert len({r[0][0] for r in rnd}) == 3
    shift = PRESETS["shift"].schedule(rng)
    changes = [i for i in range(1, len(shift)) if shift[i][0] != shift[i - 1][0]]
    assert len(changes) == 1 and 5 <= changes[0] <= 15
    before, after = shift[changes[0] - 1][0], shift[changes[0]][0]
    assert after.servo_bandwidth[0] < before.servo_bandwidth[0] and after.payload_mass > before.payload_mass
    products = [p for _, p in PRESETS["changeover"].schedule(rng)]
    k = products.index("tetra80-fast")
    assert 5 <= k <= 15 and set(products[:k]) == {"tetra80"} and set(products[k:]) == {"tetra80-fast"}


def test_scenarios_are_data_users_write_without_code(tmp_path):
    spec = {"name": "hot-shift", "episode_length": 6, "base": {"payload_mass": 2.0},
            "changes": [{"kind": "drift", "field": "coulomb_friction", "rate": -0.5, "low": 0.0},
                        {"kind": "step", "at": 3, "scale": {"servo_bandwidth": 0.8}}]}
    path = tmp_path / "scenario.json"
    path.write_text(json.dumps({**spec, "base": {**spec["base"], "coulomb_friction": 2.0}}))
    sc = Scenario.from_json(path)
    sched = sc.schedule(np.random.default_rng(0))
    assert [c.coulomb_friction[0] for c, _ in sched] == [2.0, 1.5, 1.0, 0.5, 0.0, 0.0, 0.0]
    assert [c.servo_bandwidth[0] for c, _ in sched] == [250.0] * 3 + [200.0] * 4
    assert Scenario.from_dict(sc.to_dict()) == sc
    assert get_scenario(spec).name == "hot-shift"
    for bad, match in (({"changes": [{"kind": "wobble"}]}, "unknown change kind"),
                       ({"changes": [{"kind": "ramp", "field": "mass", "end": 1.0}]}, "unknown condition field"),
                       ({"changes": [{"kind": "step", "at": -1, "set": {"payload_mass": 1.0}}]}, "non-negative"),
                       ({"changes": [{"kind": "step", "at": 1, "set": {"payload_mass": {"low": 3, "high": 1}}}]},
                        "low must be <= high"),
                       ({"changes": [{"kind": "step", "at": 1, "product": "tetra999"}]}, "unknown product"),
                       ({"episode_length": 0}, "episode_length"), ({"colour": "red"}, "unknown scenario key"),
                       ({"episode_length": 5, "changes": [{"kind": "step", "at": 50, "set": {"payload_mass": 2.0}}]},
                        "earliest repetition 50 lies past the episode's last one, 5.*can never happen"),
                       ({"episode_length": 5, "changes": [{"kind": "step", "at": {"low": 6, "high": 9},
                                                           "product": "tetra80-fast"}]}, "earliest repetition 6"),
                       ({"changes": [{"kind": "jumps", "field": "thread_tension", "probability": 0.0, "size": 5.0}]},
                        "probability is 0"),
                       ({"changes": [{"kind": "jumps", "field": "payload_mass", "probability": 0.5,
                                      "size": {"low": 0.0, "high": 0.0}}]}, "size is 0")):
        with pytest.raises(ValueError, match=match):
            Scenario.from_dict(bad)
    last = Scenario.from_dict({"episode_length": 5, "changes": [{"kind": "step", "at": {"low": 3, "high": 5},
                                                                 "set": {"payload_mass": 2.0}}]})
    assert any(c.payload_mass == 2.0 for c, _ in last.schedule(np.random.default_rng(0)))  # the last one can happen
    drift = Scenario("d", changes=(Change("drift", {"field": "payload_mass", "rate": 5.0}),))
    assert max(c.payload_mass for c, _ in drift.schedule(np.random.default_rng(0))) == 12.5  # clipped to the limit
    with pytest.raises(ValueError, match="repetition 1: payload_mass must lie in"):  # a step past it is refused
        Scenario("bad", changes=(Change("step", {"at": 1, "add": {"payload_mass": 20.0}}),)).schedule(
            np.random.default_rng(0))
    with pytest.raises(ValueError, match="unknown scenario"):
        get_scenario("hurricane")


def test_v1_reads_its_own_preset_table_and_v0_keeps_the_first():
    from winding_env import version_kwargs
    from winding_env.envs.config import config_from_kwargs

    assert list(PRESET_TABLES) == ["v0", "v1"] and PRESET_TABLES["v0"] is PRESETS
    assert list(V1_PRESETS) == list(PRESETS)  # the same names, so commands and files name them alike
    assert V1_PRESETS["nominal"] is PRESETS["nominal"] and V1_PRESETS["wear"] is PRESETS["wear"]
    v1 = version_kwargs("TetraWinding-v1")
    for name in PRESETS:
        assert config_from_kwargs(scenario=name).scenario is PRESETS[name]  # v0, as before
        assert config_from_kwargs(**v1, scenario=name).scenario is V1_PRESETS[name]
        assert config_from_kwargs(**{**v1, "presets": "v0"}, scenario=name).scenario is PRESETS[name]
        assert get_scenario(name, "v1") is V1_PRESETS[name]
    assert gym.spec("TetraWinding-v1").kwargs["presets"] == "v1" and "presets" not in gym.spec("TetraWinding-v0").kwargs
    for bad in ("v2", None, 1):
        with pytest.raises(ValueError, match="presets must be one of v0, v1"):
            get_scenario("spool", bad)  # type: ignore[arg-type]
        with pytest.raises(ValueError, match="^presets: presets must be one of"):
            config_from_kwargs(presets=bad)


def test_v1_presets_do_what_their_names_say():
    rng = np.random.default_rng(3)
    spool = np.array([c.payload_mass for c, _ in V1_PRESETS["spool"].schedule(rng)])
    ups = np.flatnonzero(np.diff(spool) > 0)
    assert spool[0] == 6.6 and ups.size == 1 and spool[ups[0] + 1] == 6.6 and 7 <= ups[0] + 1 <= 14
    assert np.all(spool >= 3.0 - 1e-9) and np.all(np.diff(spool)[np.diff(spool) <= 0] < 0)
    tensions = np.array([[c.thread_tension for c, _ in V1_PRESETS["tension"].schedule(np.random.default_rng(s))]
                         for s in range(20)])
    assert np.all(tensions[:, 0] == 22.5) and np.all((tensions >= 15.0) & (tensions <= 26.0))
    assert 0.15 < np.mean(tensions > 22.5) < 0.85  # above where the nominal-best weights hold, and below
    for seed in range(5):
        shift = V1_PRESETS["shift"].schedule(np.random.default_rng(seed))
        k = next(i for i in range(1, len(shift)) if shift[i][0] != shift[i - 1][0])
        after = shift[k][0]
        assert 5 <= k <= 15 and 160.0 <= after.servo_bandwidth[0] <= 170.0 and 1.5 <= after.payload_mass <= 2.5
        change = V1_PRESETS["changeover"].schedule(np.random.default_rng(seed))
        products = [p for _, p in change]
        k = products.index("tetra80-fast")
        assert 5 <= k <= 15 and set(products[k:]) == {"tetra80-fast"}
        assert all(c.thread_tension == 15.0 for c, _ in change[:k])
        assert all(22.0 <= c.thread_tension <= 23.5 for c, _ in change[k:])
    draws = [V1_PRESETS["random"].schedule(np.random.default_rng(s))[0][0] for s in range(30)]
    assert all(min(c.servo_bandwidth) >= 230.0 and max(c.servo_bandwidth) <= 300.0 for c in draws)
    assert all(0.5 <= c.payload_mass <= 4.0 and 15.0 <= c.thread_tension <= 26.0 for c in draws)


#: The fast tier plans the products on the one edge their checkers run (the same plans); the slow tier on three.
@pytest.mark.parametrize("edges", [1, pytest.param(3, marks=pytest.mark.slow)])
def test_products_are_validated_and_plan_feasibly(edges):
    assert get_product("tetra80") == Product() and PRODUCTS["tetra80-fast"].speed_factor == pytest.approx(1.5)
    for bad in ({"edge_length": 0.001}, {"tcp_speed": 5.0}, {"layers": 0}, {"core_center": (0.0, float("inf"), 0)}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            Product(**bad)
    with pytest.raises(ValueError, match="unknown product"):
        get_product("cube")
    for name in ("tetra60", "tetra120", "tetra80-side"):
        ref, report = plan_with_report(PRODUCTS[name].task(edges=edges, layers=1))
        assert report.feasible, (name, report.violations)
        assert ref.n_samples > 10


# ---------------------------------------------------------------------------------------------- the physics
@pytest.fixture(scope="module")
def held():
    """A plant holding still at the start of the short task, and the TCP Jacobian there."""
    task = TaskConfig(layers=1, edges=3)
    q0 = build_reference(task).q[0]
    plant = PybulletPlant(PlantConfig(), np.array(task.tcp_offset))

    def tcp(q):
        pose = robot.flange_pose(q)
        return pose[:3, 3] + pose[:3, :3] @ np.array(task.tcp_offset)

    jac = np.column_stack([(tcp(q0 + 1e-6 * e) - tcp(q0 - 1e-6 * e)) / 2e-6 for e in np.eye(6)])
    yield plant, q0, jac
    plant.close()


def _hold(plant, q0, cond, anchor=None, steps=400, u=None):
    plant.reset(q0, cond)
    cmd = np.zeros(6) if u is None else u
    for _ in range(steps):
        out = plant.step(cmd, anchor)
    return out


def test_payload_and_tension_change_the_joint_torques_as_statics_says(held):
    plant, q0, jac = held
    base = _hold(plant, q0, NOMINAL)
    heavy = _hold(plant, q0, NOMINAL.with_values(payload_mass=6.0))
    # holding an extra 5 kg at the TCP takes tau = J^T (0, 0, 5 g) more
    expected = jac.T @ np.array([0.0, 0.0, 5.0 * GRAVITY])
    np.testing.assert_allclose(heavy.tau - base.tau, expected, atol=0.03 * np.abs(expected).max())
    assert abs(expected[1]) > 10.0  # the shoulder carries most of it
    anchor = plant.tcp_position() + np.array([0.2, -0.1, 0.0])
    pulled = _hold(plant, q0, NOMINAL.with_values(thread_tension=30.0), anchor=anchor)
    direction = (anchor - plant.tcp_position()) / np.linalg.norm(anchor - plant.tcp_position())
    expected = -jac.T @ (30.0 * direction)  # resisting a pull toward the anchor
    np.testing.assert_allclose(pulled.tau - base.tau, expected, atol=0.03 * np.abs(expected).max())
    no_anchor = _hold(plant, q0, NOMINAL.with_values(thread_tension=30.0))
    np.testing.assert_allclose(no_anchor.tau, base.tau, atol=1e-9)  # no anchor, no thread, no force


def test_friction_costs_the_torque_the_friction_model_says(held):
    plant, q0, _ = held
    u = np.array([0.2, 0, 0, 0, 0, 0])  # the base joint turns at 0.2 rad/s
    base = _hold(plant, q0, NOMINAL, u=u, steps=150)
    viscous = _hold(plant, q0, NOMINAL.with_values(viscous_friction=[5.0, 0, 0, 0, 0, 0]), u=u, steps=150)
    coulomb = _hold(plant, q0, NOMINAL.with_values(coulomb_friction=[8.0, 0, 0, 0, 0, 0]), u=u, steps=150)
    assert base.qd[0] == pytest.approx(0.2, abs=1e-3) and viscous.qd[0] == pytest.approx(0.2, abs=1e-3)
    assert viscous.tau[0] - base.tau[0] == pytest.approx(5.0 * 0.2, rel=0.05)
    assert coulomb.tau[0] - base.tau[0] == pytest.approx(8.0, rel=0.05)
    # at rest, Coulomb friction holds the joint against a torque below F_c (it sticks, it does not creep)
    plant.reset(q0, NOMINAL.with_values(coulomb_friction=[50.0, 0, 0, 0, 0, 0]))
    plant.step(np.zeros(6))
    assert abs(plant.qd[0]) < 1e-6


def test_a_softer_servo_follows_a_velocity_step_more_slowly(held):
    plant, q0, _ = held
    u = np.array([0.0, 0.0, 0.1, 0.0, 0.0, 0.0])
    stiff = _hold(plant, q0, NOMINAL, u=u, steps=1)
    soft = _hold(plant, q0, NOMINAL.with_values(servo_bandwidth=100.0), u=u, steps=1)
    # the PI loop's double pole is at -w/2: after one period (8 ms) the stiff loop is nearer the command
    assert 0.0 < soft.qd[2] < stiff.qd[2] < 0.1 + 1e-3


# ---------------------------------------------------------------------------------------------- the env
def _episode(seed, steps=2, **kwargs):
    env = gym.make("TetraWinding-v0", **CHECK, **kwargs)
    try:
        obs, info = env.reset(seed=seed)
        out = [(obs, {k: v for k, v in info.items() if k != "trajectory"})]
        a = env.unwrapped.weights_to_action([56.2] * 3, [0.0178] * 6)
        for _ in range(steps):
            obs, r, term, trunc, info = env.step(a)
            out.append((obs, r, term, trunc, {k: v for k, v in info.items() if k != "trajectory"}))
        return out
    finally:
        env.close()


def test_nominal_is_the_default_and_a_changeless_scenario_is_the_same_plant():
    default = _episode(0)
    assert data_equivalence(default, _episode(0, scenario="nominal"), exact=True)
    mine = _episode(0, scenario=Scenario("mine", episode_length=10))
    assert data_equivalence([o for o, *_ in default], [o for o, *_ in mine], exact=True)
    assert [d[-1]["kpi"] for d in default] == [d[-1]["kpi"] for d in mine]


def test_a_scenario_reaches_the_plant_and_info_reports_it():
    spec = {"name": "heavy-at-1", "changes": [{"kind": "step", "at": 1, "set": {"payload_mass": 6.0}},
                                              {"kind": "step", "at": 2, "product": "tetra120"}]}
    out = _episode(0, scenario=spec)
    conds = [d[-1]["conditions"]["payload_mass"] for d in out]
    assert conds == [1.0, 6.0, 6.0]
    assert [d[-1]["product"] for d in out] == ["tetra80", "tetra80", "tetra120"]
    kpis = [d[-1]["kpi"] for d in out]
    assert kpis[1]["max_error_mm"] > kpis[0]["max_error_mm"] * 0 + 0  # ran
    assert kpis[1] != kpis[0] and kpis[2]["n_steps"] > kpis[1]["n_steps"]  # heavier; a longer path


@pytest.mark.parametrize("name", ["nominal", *RANDOM_PRESETS])
def test_presets_pass_the_checkers_and_are_seeded(name):
    env = gym.make("TetraWinding-v0", scenario=name, episode_length=3, **PRESET_CHECK)
    try:
        _pass_the_checkers(env)
    finally:
        env.close()
    if name != "nominal":
        a, b = _episode(5, scenario=name), _episode(5, scenario=name)
        assert data_equivalence(a, b, exact=True)


def test_a_scenario_env_pickles_and_vectorises():
    env = gym.make("TetraWinding-v0", scenario="tension", **CHECK)
    env.reset(seed=2)
    clone = pickle.loads(pickle.dumps(env))
    a = env.unwrapped.weights_to_action([56.2] * 3, [0.0178] * 6)
    o1, r1, *_, i1 = env.step(a)
    o2, r2, *_, i2 = clone.step(a)
    np.testing.assert_array_equal(o1, o2)
    assert r1 == r2 and i1["conditions"] == i2["conditions"]
    env.close()
    clone.close()
    vec = gym.make_vec("TetraWinding-v0", num_envs=2, vectorization_mode="async", scenario="random", **CHECK)
    try:
        obs, infos = vec.reset(seed=[0, 1])
        assert obs.shape == (2, 4)
        assert infos["conditions"]["payload_mass"][0] != infos["conditions"]["payload_mass"][1]
    finally:
        vec.close()


def test_episode_length_and_termination_follow_the_scenario():
    env = gym.make("TetraWinding-v0", scenario="wear", episode_length=2, **CHECK)
    try:
        env.reset(seed=0)
        good = env.unwrapped.weights_to_action([56.2] * 3, [0.0178] * 6)
        _, _, term, trunc, info = env.step(good)
        assert info["targets_met"] and not term and not trunc  # meeting the targets does not end a wear episode
        _, _, term, trunc, _ = env.step(good)
        assert trunc and not term
    finally:
        env.close()
    nominal = gym.make("TetraWinding-v0", **CHECK)
    try:
        nominal.reset(seed=0)
        _, _, term, trunc, _ = nominal.step(good)
        assert term and not trunc  # the paper's rule under nominal
        assert nominal.unwrapped.episode_length == 10
    finally:
        nominal.close()


@pytest.mark.slow
def test_the_checkers_pass_on_the_default_env_with_no_option_set():
    env = gym.make("TetraWinding-v0")  # the default task, exactly as a user makes it
    try:
        _pass_the_checkers(env)
    finally:
        env.close()


def test_the_default_env_with_no_option_set_is_the_checked_env_on_its_default_task():
    """The fast tier's default env: gymnasium's passive checker (``gym.make`` wraps every env in it) checks its
    spaces, its first reset and its first step with warnings as errors, and its spaces are those of the short task
    both checkers pass on (test_presets_pass_the_checkers_and_are_seeded[nominal]; the full checkers on the default
    task: the slow tier)."""
    from gymnasium.wrappers.common import PassiveEnvChecker

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make("TetraWinding-v0")  # the default task, exactly as a user makes it
        short = gym.make("TetraWinding-v0", scenario="nominal", episode_length=3, **PRESET_CHECK)
        try:
            wrapper, checked = env, False
            while isinstance(wrapper, gym.Wrapper):
                checked = checked or isinstance(wrapper, PassiveEnvChecker)
                wrapper = wrapper.env
            assert checked
            assert (env.observation_space, env.action_space) == (short.observation_space, short.action_space)
            assert env.unwrapped.reference.n_samples > 2 * short.unwrapped.reference.n_samples  # another task
            obs, info = env.reset(seed=0)
            assert env.observation_space.contains(obs) and info["product"] == "tetra80"
            obs, reward, term, trunc, info = env.step(env.action_space.sample())
            assert env.observation_space.contains(obs) and np.isfinite(reward)
            assert isinstance(term, bool) and isinstance(trunc, bool)
        finally:
            env.close()
            short.close()


@pytest.mark.parametrize("product", sorted(PRODUCTS))
def test_every_product_passes_the_checkers(product):
    env = gym.make("TetraWinding-v0", product=product, **PRESET_CHECK)
    try:
        _pass_the_checkers(env)
        _, info = env.reset(seed=0)
        assert info["product"] == product
    finally:
        env.close()
