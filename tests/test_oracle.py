"""The oracle bound and the robust fixed baseline: their choices by hand, and both on a short task end to end."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest

from agents.benchmark.calibration import resolve_scenarios, scenario_draw, scenario_schedule
from agents.benchmark.metrics import is_scrap
from agents.benchmark.offline import robust_choice
from agents.benchmark.oracle import in_bounds, oracle_choice, oracle_evaluations, oracle_settings
from agents.cli import benchmark as bench
from winding_env.scenarios import PRESETS


# ---------------------------------------------------------------------------------------------- by hand
def test_the_oracle_picks_a_setting_that_meets_the_spec_else_no_scrap_with_the_smallest_worst_error():
    # (targets_met, scrap, max_i e_i) per grid x
    assert oracle_choice([(False, False, 0.1), (True, False, -0.2), (True, False, -0.6), (False, False, -0.9)]) == 2
    assert oracle_choice([(False, True, 0.2), (False, False, 0.8), (False, False, 0.5)]) == 2  # no scrap first
    assert oracle_choice([(False, True, 3.0), (False, True, 1.5)]) == 1  # all scrap: the smallest miss
    assert oracle_choice([(True, False, -0.5), (True, False, -0.5)]) == 0  # ties: the first in grid order
    with pytest.raises(ValueError, match="at least one candidate"):
        oracle_choice([])


def _result(x: float, met: bool, e: list[float], collision: bool = False) -> dict[str, Any]:
    """A hand-made grid result of the tied weights x with the error vector e."""
    weights = {"Q": [10 ** (x / 2)] * 3, "R": [10 ** (-x / 2)] * 6}
    return {"obs": e, "reward": -float(np.sum(np.square(e))),
            "info": {"targets_met": met, "weights": weights, "kpi": {"rmse_mm": e[0] + 1.0, "control_effort": 1.0},
                     "conditions": {"payload_mass": 1.0}, "product": "tetra80", "abrupt_change": False,
                     "aborted": None, "collision": {"first": {}} if collision else None, "repetition": 1}}


def test_oracle_evaluations_by_hand():
    grid = (2.0, 3.0, 4.0)
    per_rep = [  # e = [e_rmse, e_du, e_sat, e_max]
        [_result(2.0, True, [-0.1, -0.5, -0.5, -0.2]), _result(3.0, True, [-0.5, -0.5, -0.5, -0.4]),
         _result(4.0, False, [0.5, -0.5, -0.5, 0.2])],  # x = 3: met, the widest margin
        [_result(2.0, False, [3.0, -0.5, -0.5, 2.0]), _result(3.0, False, [0.2, -0.5, -0.5, 0.1], collision=True),
         _result(4.0, False, [0.8, -0.5, -0.5, 0.6])],  # none met: x = 4, the only one that is no scrap
        [_result(2.0, False, [0.3, -0.5, -0.5, 0.0]), _result(3.0, False, [0.2, -0.5, -0.5, 0.1]),
         _result(4.0, True, [-0.05, -0.5, -0.5, -0.1])],  # x = 4
    ]
    evaluations, chosen = oracle_evaluations(per_rep, [False, True, False])
    assert chosen == [1, 2, 2]
    assert [ev["purpose"] for ev in evaluations] == ["oracle"] * 3 and [ev["index"] for ev in evaluations] == [1, 2, 3]
    assert [ev["targets_met"] for ev in evaluations] == [True, False, True]
    assert [ev["e"] for ev in evaluations] == [per_rep[0][1]["obs"], per_rep[1][2]["obs"], per_rep[2][2]["obs"]]
    assert [ev["info"]["abrupt_change"] for ev in evaluations] == [False, True, False]  # the episode's, not the grid's
    assert [ev["info"]["repetition"] for ev in evaluations] == [1, 2, 3]
    for ev, j in zip(evaluations, chosen, strict=True):
        np.testing.assert_allclose(ev["weights"]["Q"], [10 ** (grid[j] / 2)] * 3)
    from agents.benchmark.metrics import episode_metrics

    m = episode_metrics(evaluations)
    assert m["yield"] == pytest.approx(2 / 3)  # some x meets the spec at 2 of the 3 repetitions
    assert m["scrap"] == 0.0  # and at each some x is no scrap
    assert m["changes"] == [2] and m["recoveries"] == [1]
    with pytest.raises(ValueError, match="3 repetitions but 2 change flags"):
        oracle_evaluations(per_rep, [False, True])


def test_the_robust_choice_is_the_highest_rate_then_the_lowest_scrap_then_the_smallest_worst_error():
    assert robust_choice([0.5, 0.8, 0.8, 0.1], [0.0, 0.2, 0.1, 0.0], [0.0] * 4) == 2
    assert robust_choice([0.8, 0.8], [0.1, 0.1], [0.3, -0.2]) == 1
    assert robust_choice([0.2, 0.2], [0.0, 0.0], [0.1, 0.1]) == 0
    with pytest.raises(ValueError):
        robust_choice([0.2], [0.0, 0.1], [0.0])


def test_scenario_draw_is_the_schedule_and_its_change_points():
    from winding_env.scenarios import Change, Scenario

    steps = Scenario("steps", changes=(Change("step", {"at": 2, "set": {"payload_mass": 6.0}}),
                                       Change("step", {"at": {"low": 4, "high": 5}, "set": {"payload_mass": 1.0}})))
    for seed in (0, 7):
        schedule, abrupt = scenario_draw(steps, seed, {"episode_length": 5})
        assert schedule == scenario_schedule(steps, seed, {"episode_length": 5}) and len(schedule) == 6
        jumps = [i for i in range(1, 6) if schedule[i][0].payload_mass != schedule[i - 1][0].payload_mass]
        assert [i for i, a in enumerate(abrupt) if a] == jumps and jumps[0] == 2 and len(jumps) == 2
    schedule, abrupt = scenario_draw(PRESETS["tension"], 3, {"episode_length": 5})  # a walk and random jumps
    assert schedule == scenario_schedule(PRESETS["tension"], 3, {"episode_length": 5}) and len(abrupt) == 6


# ---------------------------------------------------------------------------------------------- end to end
ARGV = ["--layers", "1", "--edges", "1", "--episode-length", "2", "--seeds", "0", "1", "--scenarios", "tension",
        "--grid", "2.5", "4.0", "--executor", "serial", "--no-figures"]


def test_the_oracle_end_to_end_on_a_short_task(tmp_path):
    out = tmp_path / "bench"
    assert bench.main([*ARGV, "--tuners", "oracle", "fixed-nominal-best", "--out", str(out)]) == 0
    data = json.loads((out / "benchmark.json").read_text())
    episodes = {(ep["tuner"], ep["seed"]): ep for ep in data["episodes"]}
    assert [ep["tuner"] for ep in data["episodes"]] == ["oracle"] * 2 + ["fixed-nominal-best"] * 2  # table order
    rows = {row["tuner"]: row for row in data["summary"]}
    assert rows["oracle"]["offline_repetitions"] == 0 and data["oracle"]["grid"] == [2.5, 4.0]
    assert 0 < data["oracle"]["hypothetical_repetitions"] <= 2 * 2 * 3
    for seed in (0, 1):
        oracle, fixed = episodes[("oracle", seed)], episodes[("fixed-nominal-best", seed)]
        assert [ev["purpose"] for ev in oracle["evaluations"]] == ["oracle"] * 3
        assert oracle["tuner_ms_per_rep"] is None and "tuner_ms_per_rep" not in oracle["metrics"]
        assert oracle["metrics"]["yield"] == np.mean([ev["targets_met"] for ev in oracle["evaluations"]])
        # the episode's conditions and change points are the oracle's too
        assert [ev["info"]["abrupt_change"] for ev in oracle["evaluations"]] == \
            [ev["info"]["abrupt_change"] for ev in fixed["evaluations"]]
        for ev_o, ev_f, x in zip(oracle["evaluations"], fixed["evaluations"], oracle["summary"]["x"], strict=True):
            assert ev_o["info"]["conditions"] == ev_f["info"]["conditions"]
            np.testing.assert_allclose(ev_o["weights"]["Q"], [10 ** (x / 2)] * 3)
    regret = rows["fixed-nominal-best"]["regret"]  # the oracle's yield minus the row's, paired by seed
    gaps = [episodes[("oracle", s)]["metrics"]["yield"] - episodes[("fixed-nominal-best", s)]["metrics"]["yield"]
            for s in (0, 1)]
    assert regret["against"] == "oracle" and regret["seeds"] == [0, 1]
    assert regret["mean"] == pytest.approx(np.mean(gaps))
    assert "regret" not in rows["oracle"]
    table = (out / "table.md").read_text()
    assert "| tension | oracle |" in table and "regret (oracle yield - yield)" in table
    assert "oracle" not in data["part_check"]["per_tuner"]  # its parts are hypothetical
    # a resume reads the oracle's repetitions from its log: none is run again, and its episodes are the same
    log = out / "offline" / "oracle.jsonl"
    lines = log.read_text()
    assert lines.count("\n") == 1 + data["oracle"]["hypothetical_repetitions"]
    assert bench.main([*ARGV, "--tuners", "oracle", "fixed-nominal-best", "--resume", str(out)]) == 0
    assert log.read_text() == lines
    again = json.loads((out / "benchmark.json").read_text())
    assert [ep["evaluations"] for ep in again["episodes"] if ep["tuner"] == "oracle"] == \
        [ep["evaluations"] for ep in data["episodes"] if ep["tuner"] == "oracle"]


def test_fixed_robust_end_to_end_on_a_short_task(tmp_path, caplog):
    out = tmp_path / "bench"
    argv = [*ARGV, "--robust-seeds", "1", "--tuners", "oracle", "fixed-robust", "--out", str(out)]
    assert bench.main(argv) == 0
    data = json.loads((out / "benchmark.json").read_text())
    robust = data["offline"]["fixed-robust"]
    # the drift sample: every repetition of the scenario's schedule on the training seed 1000, never a held-out one
    assert robust["seeds"] == [1000] and robust["scenarios"] == ["tension"] and robust["points"] == 3
    assert robust["grid"] == [2.5, 4.0] and len(robust["rates"]) == 2 and robust["rate"] == max(robust["rates"])
    assert 0 < robust["repetitions"] <= 2 * 3 and data["config"]["robust_seeds"] == 1
    assert robust["x"] == [2.5, 4.0][robust_choice(robust["rates"], robust["scrap_rates"], robust["mean_worst_errors"])]
    np.testing.assert_allclose(robust["weights"]["Q"], [10 ** (robust["x"] / 2)] * 3)
    assert robust["at_grid_edge"] is True  # a 2-point grid: either x is an end
    assert "an end of the grid" in caplog.text
    rows = {row["tuner"]: row for row in data["summary"]}
    assert rows["fixed-robust"]["offline_repetitions"] == robust["repetitions"]
    episodes = {(ep["tuner"], ep["seed"]): ep for ep in data["episodes"]}
    for seed in (0, 1):
        oracle, fixed = episodes[("oracle", seed)], episodes[("fixed-robust", seed)]
        assert {ev["purpose"] for ev in fixed["evaluations"]} <= {"initial", "fixed"}
        for ev in fixed["evaluations"]:  # the reset's repetition too
            np.testing.assert_allclose(ev["weights"]["Q"], robust["weights"]["Q"])
        for ev_o, ev_f, x in zip(oracle["evaluations"], fixed["evaluations"], oracle["summary"]["x"], strict=True):
            # fixed-robust winds with one of the oracle's grid settings: the oracle meets the spec wherever it
            # does and is no scrap wherever it is none; where both use the same x the oracle's repetition is the
            # episode's (a deterministic task)
            assert ev_o["targets_met"] >= ev_f["targets_met"] and is_scrap(ev_o) <= is_scrap(ev_f)
            if x == robust["x"]:
                np.testing.assert_allclose(ev_o["e"], ev_f["e"], rtol=1e-9, atol=1e-12)
            elif (ev_o["targets_met"], is_scrap(ev_o)) == (ev_f["targets_met"], is_scrap(ev_f)):
                assert max(ev_o["e"]) <= max(ev_f["e"]) + 1e-9
        assert rows["fixed-robust"]["regret"]["mean"] >= 0.0


def test_the_grid_is_validated(tmp_path, capsys):
    with pytest.raises(SystemExit) as err:
        bench.main([*ARGV, "--tuners", "oracle", "--grid", "3", "3", "--out", str(tmp_path / "x")])
    assert err.value.code == 2 and "--grid" in capsys.readouterr().err


def test_an_oracle_over_levels_of_the_tied_scale_on_v1(tmp_path):
    """On v1 the tied tuners also move the scale of Q and R against the pose weights. The oracle with levels of that
    scale runs every repetition at every x of the first level, and the other levels where none of those meets: its
    yield and scrap are those of the whole cross, and it is never below the one-level oracle."""
    soft = tmp_path / "soft.json"  # a servo so soft that no tied weights of the first level meet the spec
    soft.write_text(json.dumps({"name": "soft", "episode_length": 1, "base": {"servo_bandwidth": 60.0}}))
    argv = ["--env", "TetraWinding-v1", "--layers", "1", "--edges", "1", "--episode-length", "1", "--seeds", "0",
            "--scenarios", "nominal", "--scenario-file", str(soft), "--grid", "3", "3.75", "--executor", "serial",
            "--tuners", "oracle"]
    one, two = tmp_path / "one", tmp_path / "two"
    assert bench.main([*argv, "--out", str(one)]) == 0
    assert bench.main([*argv, "--oracle-levels", "0", "1", "--out", str(two)]) == 0
    a, b = (json.loads((d / "benchmark.json").read_text()) for d in (one, two))
    assert "oracle_levels" not in a["config"] and b["config"]["oracle_levels"] == [0.0, 1.0]
    assert b["oracle"]["levels"] == [0.0, 1.0]
    missed = 0
    for ep_a, ep_b in zip(a["episodes"], b["episodes"], strict=True):
        assert ep_b["summary"]["levels"] == [0.0, 1.0] and "levels" not in ep_a["summary"]
        for ev_a, ev_b, level, n in zip(ep_a["evaluations"], ep_b["evaluations"], ep_b["summary"]["level"],
                                        ep_b["summary"]["settings_per_repetition"], strict=True):
            x = ep_b["summary"]["x"][ev_b["info"]["repetition"] - 1]
            np.testing.assert_allclose(ev_b["weights"]["Q"], [10 ** (x / 2 + level)] * 3)
            np.testing.assert_allclose(ev_b["weights"]["R"], [10 ** (-x / 2 + level)] * 6)
            assert ev_b["weights"]["pose"] == ev_a["weights"]["pose"]  # the pose weights held
            assert (ev_b["targets_met"], -is_scrap(ev_b)) >= (ev_a["targets_met"], -is_scrap(ev_a))
            if ev_a["targets_met"]:  # the first level meets: its choice, nothing else run
                assert n == 2 and level == 0.0
                np.testing.assert_allclose(ev_b["e"], ev_a["e"], rtol=1e-9, atol=1e-12)
            else:  # the other level too, and the least bad of the four
                missed += 1
                assert n == 4
    assert missed == 2 and {ep["scenario"] for ep in b["episodes"]} == {"nominal", "soft"}  # both branches ran
    distinct_a, distinct_b = a["oracle"]["hypothetical_repetitions"], b["oracle"]["hypothetical_repetitions"]
    assert distinct_b == distinct_a + 2 * 1  # the soft plant (one distinct condition) at the other level's 2 x
    log = [json.loads(line) for line in (two / "offline" / "oracle.jsonl").read_text().splitlines()[1:]]
    assert len(log) == distinct_b and len({tuple(r["obs"]) for r in log}) == len(log)  # the levels differ on v1


def test_the_oracle_leaves_out_the_settings_outside_the_weight_bounds(tmp_path):
    # Q = 10^(x/2 + level) >= 1 and R = 10^(-x/2 + level) <= 1: x = 2 at level -1 sits on Q's bound, at -2 below it
    assert in_bounds(2.0, -1.0) and not in_bounds(2.0, -2.0) and in_bounds(4.0, -2.0) and not in_bounds(2.0, 2.5)
    assert oracle_settings([2.0, 3.75, 4.5], [0.0, -2.0, 1.0, -3.0]) == [[0, 1, 2], [2], [0, 1, 2], []]
    with pytest.raises(ValueError, match="weight bounds"):
        oracle_settings([2.0, 3.0], [-2.0, 0.0])
    # end to end, on the plant no first-level x holds: level -2 runs at x = 4.5 alone, and says what it left out
    soft = tmp_path / "soft.json"
    soft.write_text(json.dumps({"name": "soft", "episode_length": 1, "base": {"servo_bandwidth": 60.0}}))
    out = tmp_path / "run"
    assert bench.main(["--env", "TetraWinding-v1", "--layers", "1", "--edges", "1", "--episode-length", "1", "--seeds",
                       "0", "--scenarios", "--scenario-file", str(soft), "--grid", "3", "4.5", "--executor", "serial",
                       "--tuners", "oracle", "--oracle-levels", "0", "-2", "--out", str(out)]) == 0
    data = json.loads((out / "benchmark.json").read_text())
    (ep,) = data["episodes"]
    assert ep["summary"]["out_of_bounds"] == [[-2.0, 3.0]]
    assert ep["summary"]["settings_per_repetition"] == [3, 3]  # two x at level 0, one at level -2
    assert data["oracle"]["hypothetical_repetitions"] == 2 + 1  # one distinct plant
    for ev, level, x in zip(ep["evaluations"], ep["summary"]["level"], ep["summary"]["x"], strict=True):
        assert (level, x) != (-2.0, 3.0)
        assert min(ev["weights"]["Q"]) >= 1.0


def test_a_first_level_with_no_setting_within_the_bounds_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as err:
        bench.main([*ARGV, "--tuners", "oracle", "--grid", "2", "3", "--oracle-levels", "-2", "0",
                    "--out", str(tmp_path / "x")])
    assert err.value.code == 2 and "weight bounds" in capsys.readouterr().err


@pytest.mark.parametrize("levels", [["0", "0"], ["nan"]])
def test_the_oracle_levels_are_validated(tmp_path, capsys, levels):
    with pytest.raises(SystemExit) as err:
        bench.main([*ARGV, "--tuners", "oracle", "--oracle-levels", *levels, "--out", str(tmp_path / "x")])
    assert err.value.code == 2 and "--oracle-levels" in capsys.readouterr().err


def test_the_benchmark_reads_the_envs_preset_table_unless_told(tmp_path):
    """v1 reads its own presets; ``--presets v0`` runs v1 under v0's (how its first results were run); the
    episodes and the oracle read the same table."""
    from agents.benchmark.runner import benchmark_config
    from winding_env.scenarios import V1_PRESETS

    kw = {"tuners": ["oracle"], "scenarios": ["spool"], "seeds": [0], "episode_length": 2, "layers": 1}
    v1 = benchmark_config(**kw, env_id="TetraWinding-v1")
    v1_as_v0 = benchmark_config(**kw, env_id="TetraWinding-v1", presets="v0")
    assert "presets" not in v1["env"] and v1_as_v0["env"]["presets"] == "v0"
    resolved, _ = resolve_scenarios(["spool"], "TetraWinding-v1", v1["env"])
    assert resolved == [V1_PRESETS["spool"]]
    resolved, _ = resolve_scenarios(["spool"], "TetraWinding-v1", v1_as_v0["env"])
    assert resolved == [PRESETS["spool"]]
    assert resolve_scenarios(["spool"])[0] == [PRESETS["spool"]]  # v0
    with pytest.raises(SystemExit):
        bench.main([*ARGV, "--tuners", "oracle", "--presets", "v9", "--out", str(tmp_path / "x")])
