"""The landscape under conditions (agents.benchmark.calibration, agents.cli.landscape): the schedules it evaluates are
the env's, and its calibration reading."""

from __future__ import annotations

import json
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import winding_env  # noqa: F401  (registers the id)
from agents.benchmark import calibration as cal
from agents.cli import landscape as cli
from winding_env.scenarios import PRESETS

SHORT = {"layers": 1, "edges": 2}


@pytest.mark.parametrize(("name", "overrides"), [("tension", {}), ("wear", {"payload_mass": 3.0})])
def test_schedule_is_the_one_reset_draws(name, overrides):
    env = gym.make("TetraWinding-v0", scenario=name, **SHORT, **overrides)
    for seed in (0, 7):
        env.reset(seed=seed)
        assert cal.scenario_schedule(PRESETS[name], seed, overrides) == env.unwrapped.schedule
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
    points = cal.points_of(PRESETS["wear"], [4], [0, 2], {}, None)
    assert points[1].conditions == env.unwrapped.schedule[2][0] != points[0].conditions
    from winding_env.parallel import make_executor

    with make_executor("serial") as executor:
        rows = cal.evaluate(points, [(q, r, x)], {**SHORT, "wall_clock_kpis": True}, executor)
    assert rows[1]["conditions"] == info["conditions"]
    np.testing.assert_allclose(rows[1]["rmse_mm"], info["kpi"]["rmse_mm"], rtol=1e-9)
    np.testing.assert_allclose(rows[1]["max_error_mm"], info["kpi"]["max_error_mm"], rtol=1e-9)
    assert rows[0]["rmse_mm"] != rows[1]["rmse_mm"]  # the worn plant is another plant


def test_argument_parsers():
    assert cli.parse_x("2:3:0.25") == [2.0, 2.25, 2.5, 2.75, 3.0]
    assert cli.parse_x("1.5,4") == [1.5, 4.0]
    assert cli.parse_repetition("0-3") == [0, 1, 2, 3] and cli.parse_repetition("5,1") == [5, 1]
    assert cli.parse_repetition("all") is None
    with pytest.raises(Exception, match="--repetition"):
        cli.parse_repetition("x")
    viscous = cli.per_joint("viscous_friction")
    assert viscous("2") == 2.0 and viscous("1,2,3,4,5,6") == (1, 2, 3, 4, 5, 6)
    assert cli.parse_layers("product") is None and cli.parse_layers("4") == 4
    for bad in ("3:2:0.5", "1:2:0", "13", "a,b"):
        with pytest.raises(Exception, match="x"):
            cli.parse_x(bad)
    with pytest.raises(Exception, match="six"):
        viscous("1,2")
    with pytest.raises(Exception, match="lie in"):
        viscous("1000")


def test_list_flags_take_spaces_and_commas_alike():
    parser = cli.build_parser()
    for argv in (["--scenarios", "wear", "shift"], ["--scenarios", "wear,shift"]):
        assert cli._cli.flatten(parser.parse_args(argv).scenarios) == ["wear", "shift"]
    assert parser.parse_args(["--scenarios"]).scenarios == []
    args = parser.parse_args(["--x", "2", "3,3.5", "4:5:0.5", "--repetition", "0-1", "4"])
    assert [x for xs in args.x for x in xs] == [2.0, 3.0, 3.5, 4.0, 4.5, 5.0]
    assert cli._cli.flatten(args.repetition) == [0, 1, 4]
    with pytest.raises(SystemExit):
        parser.parse_args(["--scenarios", "wear", "no-such-preset"])


def test_seeds_flag_and_its_former_name():
    parser = cli.build_parser()
    for flag in ("--seeds", "--seed"):
        assert _flatten(parser.parse_args([flag, "0-2", "5"]).seeds) == [0, 1, 2, 5]
    assert _flatten(parser.parse_args([]).seeds) == [0]
    assert "--seeds" in parser.format_help() and "--seed " not in parser.format_help()  # the old name is hidden


def test_every_condition_has_a_flag():
    # the overrides are read from the flags named after the fields of Conditions
    flags = {opt for action in cli.build_parser()._actions for opt in action.option_strings}
    missing = [f for f in cal.CONDITION_FIELDS if "--" + f.replace("_", "-") not in flags]
    assert cal.CONDITION_FIELDS[0] == "payload_mass" and not missing, missing


def test_nominal_best_rule():
    assert cal.nominal_best_x([(2.0, False, 0.1), (3.0, True, 0.4), (4.0, True, 0.3)]) == 4.0  # not the lowest RMSE
    assert cal.nominal_best_x([(4.0, True, 0.3), (2.5, True, 0.3), (3.0, True, 0.5)]) == 2.5  # a tie: the smaller x
    assert cal.nominal_best_x([(2.0, False, 0.1)]) is None and cal.nominal_best_x([]) is None
    q, r = cal.tied_weights(3.0)
    assert len(q) == 3 and len(r) == 6 and np.isclose(q[0] / r[0], 1e3) and np.isclose(q[0] * r[0], 1.0)
    assert cal.tied_setting(3.0) == (q[0], r[0], 3.0)


def _flatten(items: list[list[int]]) -> list[int]:
    from agents.cli.args import flatten

    return flatten(items)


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
    result = cal.calibration(rows, xs)
    assert result["nominal_meeting"] == [3.0, 4.0] and result["nominal_best"] == 4.0
    s = result["summary"]["drift"]
    assert s["misses"] == 2 and s["miss_at"] == [(0, 1), (0, 2)] and s["misses_no_x_meets"] == 1
    assert s["meet_at_some_miss"] == [3.0] and s["meet_at_every_miss"] == [] and s["meet_everywhere"] == []
    assert s["worst_miss"]["repetition"] == 2 and s["worst_miss"]["meeting_x"] == []
    assert result["table"]["drift"]["3"] == {"rmse_mm": 2.5, "max_error_mm": 5.0, "met": 2, "n": 3}
    text = cal.calibration_markdown(result, xs, "cmd")
    assert "| nominal | 1.50/3.00 0/1 | 0.40/0.80* | 0.30/0.60* |" in text
    assert "| drift | 3 | 2 |" in text
    # headroom: x=4 meets 1 of 3, some x meets 2 of 3: one repetition (rep 1) is the headroom
    assert (s["fixed"], s["oracle"], s["headroom"]) == pytest.approx((1 / 3, 2 / 3, 1 / 3))
    assert "| drift | 3 | 0.33 | 0.67 | 0.33 | no |" in text  # the oracle misses a third: below 85 %
    assert cal.headroom(20, 4, 1) == pytest.approx({"fixed": 0.8, "oracle": 0.95, "headroom": 0.15})
    rows_ok = [r if r["scenario"] == "nominal" else {**r, "targets_met": r["targets_met"] or r["x"] == 3.0}
               for r in rows]  # now x=3 meets everywhere: the oracle 1.00, the headroom 2/3
    assert "| drift | 3 | 0.33 | 1.00 | 0.67 | yes |" in cal.calibration_markdown(cal.calibration(rows_ok, xs), xs, "c")
    for bad in ((0, 0, 0), (3, 1, 2), (3, 4, 0), (3, 1, -1)):
        with pytest.raises(ValueError, match="headroom needs"):
            cal.headroom(*bad)
    no_best = [{**r, "targets_met": False} if r["scenario"] == "nominal" else r for r in rows]
    assert "Headroom: none measured" in cal.calibration_markdown(cal.calibration(no_best, xs), xs, "c")


def test_calibrate_end_to_end_writes_conditions(tmp_path):
    out = tmp_path / "cal"
    assert cli.main(["--layers", "1", "--edges", "2", "--calibrate", "--scenarios", "shift", "--seed", "1",
                    "--x", "2,3.5", "--out", str(out)]) == 0
    data = json.loads((out / "landscape.json").read_text())
    rows = data["rows"]
    shifted = [r for r in rows if r["scenario"] == "shift" and r["conditions"]["payload_mass"] > 1.0]
    assert len(rows) == 2 * (1 + 21) and shifted  # nominal's repetition 0 and every repetition of shift
    header = (out / "landscape.csv").read_text().splitlines()[0].split(",")
    assert {"scenario", "seed", "repetition", "product", "x", "servo_bandwidth", "thread_tension"} <= set(header)
    text = (out / "calibration.md").read_text()
    assert "| shift |" in text and "nominal-best" in text and data["calibration"]["nominal_best"] in (2.0, 3.5, None)
