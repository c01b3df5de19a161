"""scripts/landscape.py under conditions: the schedules it evaluates are the env's, and its calibration reading."""

from __future__ import annotations

import json
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from script_loader import load_script

import winding_env  # noqa: F401  (registers the id)
from winding_env.scenarios import PRESETS

SHORT = {"layers": 1, "edges": 2}


ls = load_script("landscape")


@pytest.mark.parametrize(("name", "overrides"), [("tension", {}), ("wear", {"payload_mass": 3.0})])
def test_schedule_is_the_one_reset_draws(name, overrides):
    env = gym.make("TetraWinding-v0", scenario=name, **SHORT, **overrides)
    for seed in (0, 7):
        env.reset(seed=seed)
        assert ls.scenario_schedule(PRESETS[name], seed, overrides) == env.unwrapped.schedule
    env.close()


def test_a_repetition_of_the_schedule_is_evaluated_under_its_conditions():
    # stepping the scenario's env to repetition 2 and evaluating repetition 2 directly agree
    x = 3.0
    q, r = 10 ** (x / 2), 10 ** (-x / 2)
    env = gym.make("TetraWinding-v0", scenario="wear", **SHORT)
    env.reset(seed=4, options={"Q": [q] * 3, "R": [r] * 6})
    action = env.unwrapped.weights_to_action([q] * 3, [r] * 6)
    for _ in range(2):
        _, _, _, _, info = env.step(action)
    env.close()
    points = ls.points_of(PRESETS["wear"], [4], [0, 2], {}, None)
    assert points[1].conditions == env.unwrapped.schedule[2][0] != points[0].conditions
    from winding_env.parallel import make_executor

    with make_executor("serial") as executor:
        rows = ls.evaluate(points, [(q, r, x)], {**SHORT, "wall_clock_kpis": True}, executor)
    assert rows[1]["conditions"] == info["conditions"]
    np.testing.assert_allclose(rows[1]["rmse_mm"], info["kpi"]["rmse_mm"], rtol=1e-9)
    np.testing.assert_allclose(rows[1]["max_error_mm"], info["kpi"]["max_error_mm"], rtol=1e-9)
    assert rows[0]["rmse_mm"] != rows[1]["rmse_mm"]  # the worn plant is another plant


def test_argument_parsers():
    assert ls.parse_x("2:3:0.25") == [2.0, 2.25, 2.5, 2.75, 3.0]
    assert ls.parse_x("1.5,4") == [1.5, 4.0]
    assert ls.parse_ints("0-3", "--seed") == [0, 1, 2, 3] and ls.parse_ints("5,1", "--seed") == [5, 1]
    viscous = ls.per_joint("viscous_friction")
    assert viscous("2") == 2.0 and viscous("1,2,3,4,5,6") == (1, 2, 3, 4, 5, 6)
    assert ls.parse_layers("product") is None and ls.parse_layers("4") == 4
    for bad in ("3:2:0.5", "1:2:0", "13", "a,b"):
        with pytest.raises(Exception, match="x"):
            ls.parse_x(bad)
    with pytest.raises(Exception, match="six"):
        viscous("1,2")
    with pytest.raises(Exception, match="lie in"):
        viscous("1000")


def _row(scenario: str, seed: int, rep: int, x: float, met: bool, rmse: float) -> dict[str, Any]:
    cond = {"payload_mass": 1.0, "thread_tension": 0.0, "viscous_friction": [0.0] * 6,
            "coulomb_friction": [0.0] * 6, "servo_bandwidth": [250.0] * 6, "joint_noise_std": 0.0}
    return {"scenario": scenario, "seed": seed, "repetition": rep, "x": x, "targets_met": met, "rmse_mm": rmse,
            "max_error_mm": 2 * rmse, "product": "tetra80", "conditions": cond}


def test_calibration_reads_the_nominal_best_and_where_it_misses():
    xs = [2.0, 3.0, 4.0]
    rows = [_row("nominal", 0, 0, x, met, rmse) for x, met, rmse in ((2, False, 1.5), (3, True, 0.4), (4, True, 0.3))]
    # "drift": x=4 (nominal-best) misses at rep 1, where x=3 meets; at rep 2 nothing meets
    pattern = {0: (False, True, True), 1: (False, True, False), 2: (False, False, False)}
    rows += [_row("drift", 0, rep, x, met, 0.5 + rep) for rep, mets in pattern.items()
             for x, met in zip(xs, mets, strict=True)]
    cal = ls.calibration(rows, xs)
    assert cal["nominal_meeting"] == [3.0, 4.0] and cal["nominal_best"] == 4.0
    s = cal["summary"]["drift"]
    assert s["misses"] == 2 and s["miss_at"] == [(0, 1), (0, 2)] and s["misses_no_x_meets"] == 1
    assert s["meet_at_some_miss"] == [3.0] and s["meet_at_every_miss"] == [] and s["meet_everywhere"] == []
    assert s["worst_miss"]["repetition"] == 2 and s["worst_miss"]["meeting_x"] == []
    assert cal["table"]["drift"]["3"] == {"rmse_mm": 2.5, "max_error_mm": 5.0, "met": 2, "n": 3}
    text = ls.calibration_markdown(cal, xs, "cmd")
    assert "| nominal | 1.50/3.00 0/1 | 0.40/0.80* | 0.30/0.60* |" in text
    assert "| drift | 3 | 2 |" in text


def test_calibrate_end_to_end_writes_conditions(tmp_path):
    out = tmp_path / "cal"
    assert ls.main(["--layers", "1", "--edges", "2", "--calibrate", "--scenarios", "shift", "--seed", "1",
                    "--x", "2,3.5", "--out", str(out)]) == 0
    data = json.loads((out / "landscape.json").read_text())
    rows = data["rows"]
    shifted = [r for r in rows if r["scenario"] == "shift" and r["conditions"]["payload_mass"] > 1.0]
    assert len(rows) == 2 * (1 + 21) and shifted  # nominal's repetition 0 and every repetition of shift
    header = (out / "landscape.csv").read_text().splitlines()[0].split(",")
    assert {"scenario", "seed", "repetition", "product", "x", "servo_bandwidth", "thread_tension"} <= set(header)
    text = (out / "calibration.md").read_text()
    assert "| shift |" in text and "nominal-best" in text and data["calibration"]["nominal_best"] in (2.0, 3.5, None)
