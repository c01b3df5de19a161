"""The benchmark's statistics: scrap, bootstrap intervals, paired tests and regret, checked by hand."""

from __future__ import annotations

import itertools
import json
import time
from typing import Any

import numpy as np
import pytest
from standin import FakeWindingEnv

from agents.base import Tuner
from agents.benchmark import episode_metrics, report
from agents.benchmark.metrics import is_scrap
from agents.benchmark.stats import bootstrap_interval, paired_comparison, ratio_of_means, sign_flip_p_value
from winding_env.envs import weights as wmap


def _ev(e: list[float], met: bool = False, **info: Any) -> dict[str, Any]:
    return {"targets_met": met, "e": e, "purpose": "update", "kpi": {"control_effort": 1.0}, "info": info}


# ---------------------------------------------------------------------------------------------- scrap
def test_a_repetition_is_scrap_past_twice_a_target_or_aborted_or_colliding():
    assert not is_scrap(_ev([1.0, -1.0, -1.0, 1.0]))  # at twice the target: not past it
    assert is_scrap(_ev([-0.5, -1.0, -1.0, 1.01]))  # max error past twice its target
    assert is_scrap(_ev([-0.5, 1.5, -1.0, 0.0]))  # the control rate
    assert is_scrap(_ev([-0.5, -1.0, -1.0, 0.0, -0.5, 1.2]))  # v1: the nozzle 1.2 mm into the core
    assert is_scrap(_ev([-0.5, -1.0, -1.0, 0.0], aborted=True))
    assert is_scrap(_ev([-0.5, -1.0, -1.0, 0.0, -0.5, 0.5], collision={"link": "wrist_3"}))
    assert not is_scrap(_ev([-0.5, -1.0, -1.0, 0.0, -0.5, 0.5], collision=None))


def test_episode_scrap_and_worst_max_error_by_hand():
    # max errors (e[3] + 1) * 2 mm: 1, 5, 3, 2.2 mm; scrap: the 5 mm one (e = 1.5) and the aborted one
    evs = [_ev([-0.5, 0, 0, -0.5], met=True), _ev([0.5, 0, 0, 1.5]), _ev([0.2, 0, 0, 0.5], aborted=True),
           _ev([0.1, 0, 0, 0.1])]
    m = episode_metrics(evs)
    assert m["scrap"] == pytest.approx(2 / 4)
    assert m["worst_max_error_mm"] == pytest.approx(5.0)
    assert m["mean_max_error_mm"] == pytest.approx((1 + 5 + 3 + 2.2) / 4)
    assert m["yield"] == pytest.approx(1 / 4)


# ---------------------------------------------------------------------------------------------- stats
def test_sign_flip_test_exact_by_hand():
    assert sign_flip_p_value([1.0, 1.0, 1.0]) == pytest.approx(2 / 8)  # only all + and all - are as extreme
    assert sign_flip_p_value([2.0, 1.0]) == pytest.approx(2 / 4)  # means 1.5, 0.5, -0.5, -1.5
    assert sign_flip_p_value([1.0, -1.0]) == 1.0
    assert sign_flip_p_value([0.0, 0.0, 0.0]) == 1.0
    d = [0.3, 0.1, 0.2, -0.05, 0.4]
    means = [abs(np.dot(s, d)) / 5 for s in itertools.product((1, -1), repeat=5)]
    assert sign_flip_p_value(d) == pytest.approx(np.mean(np.array(means) >= abs(np.mean(d)) - 1e-15))


def test_sign_flip_test_beyond_the_exact_size_is_a_seeded_monte_carlo():
    p = sign_flip_p_value([1.0] * 20, n_resamples=2000, seed=3)
    assert p == sign_flip_p_value([1.0] * 20, n_resamples=2000, seed=3)
    assert 0.0 < p < 0.01  # exact: 2 / 2^20; the estimate cannot go below 1 / (1 + resamples)
    assert sign_flip_p_value([1.0, -1.0] * 10, n_resamples=2000) > 0.9


def test_bootstrap_interval_brackets_the_mean_and_is_reproducible():
    v = [0.0, 0.2, 0.4, 0.9, 1.0]
    lo, hi = bootstrap_interval(v)
    assert lo < np.mean(v) < hi and lo >= 0.0 and hi <= 1.0
    assert (lo, hi) == bootstrap_interval(v)
    assert bootstrap_interval(v, level=0.5)[1] - bootstrap_interval(v, level=0.5)[0] < hi - lo
    assert bootstrap_interval([0.7]) == (0.7, 0.7)
    assert bootstrap_interval([0.3, 0.3, 0.3]) == pytest.approx((0.3, 0.3))


@pytest.mark.parametrize("bad", [[], [np.nan], [1.0, np.inf]])
def test_statistics_refuse_empty_or_non_finite_values(bad):
    with pytest.raises(ValueError):
        bootstrap_interval(bad)
    with pytest.raises(ValueError):
        sign_flip_p_value(bad)


def test_bad_level_and_unpaired_lengths_are_refused():
    with pytest.raises(ValueError, match="level"):
        bootstrap_interval([0.1, 0.2], level=1.0)
    with pytest.raises(ValueError, match="one per seed"):
        paired_comparison([0.1, 0.2], [0.1])


def test_paired_comparison_by_hand():
    p = paired_comparison([0.5, 0.7, 0.7, 0.9], [0.5, 0.4, 0.8, 0.6])
    assert p["mean_difference"] == pytest.approx((0 + 0.3 - 0.1 + 0.3) / 4)
    assert (p["wins"], p["ties"], p["losses"]) == (2, 1, 1)
    assert p["n"] == 4 and p["interval"][0] <= p["mean_difference"] <= p["interval"][1]
    assert p["p_value"] == pytest.approx(sign_flip_p_value([0.0, 0.3, -0.1, 0.3]))


def test_ratio_of_means_by_hand():
    r = ratio_of_means([0.1, 0.3, 0.2], [0.2, 0.4, 0.0])
    assert r["ratio"] == pytest.approx(0.6 / 0.6) and r["n"] == 3
    lo, hi = r["interval"]
    assert lo <= r["ratio"] <= hi and lo > 0
    # a resample drawing the last seed alone has no ratio: (1/3)^3 of them, about 370 of 10^4
    assert 0 < r["undefined"] < 1000
    assert ratio_of_means([0.1, 0.3, 0.2], [0.2, 0.4, 0.0]) == r
    none = ratio_of_means([0.1, 0.2], [0.0, 0.0])
    assert none["ratio"] is None and none["interval"] is None
    with pytest.raises(ValueError, match="one per seed"):
        ratio_of_means([0.1, 0.2], [0.1])
    with pytest.raises(ValueError, match="level"):
        ratio_of_means([0.1, 0.2], [0.1, 0.3], level=0.0)
    with pytest.raises(ValueError):
        ratio_of_means([np.nan], [1.0])


# ---------------------------------------------------------------------------------------------- summary
def _episode(tuner: str, seed: int, met: list[bool], scrap: list[bool], scenario: str = "wear") -> dict[str, Any]:
    evs = [_ev([-0.5, 0, 0, 1.5 if s else -0.5], met=m) for m, s in zip(met, scrap, strict=True)]
    return {"tuner": tuner, "scenario": scenario, "seed": seed, "metrics": episode_metrics(evs), "evaluations": evs}


def test_summary_rows_carry_intervals_paired_tests_and_regret_by_hand():
    eps = [_episode("fixed-nominal-best", 0, [True, False], [False, True]),
           _episode("fixed-nominal-best", 1, [False, False], [False, False]),
           _episode("oracle", 0, [True, True], [False, False]), _episode("oracle", 1, [True, False], [False, False]),
           _episode("ilc", 1, [True, True], [False, False]), _episode("ilc", 0, [False, False], [True, True])]
    rows = {r["tuner"]: r for r in report.summarise(eps, {"ilc": 0})}
    ilc = rows["ilc"]
    assert ilc["seeds"] == [0, 1] and ilc["stats"]["yield"]["mean"] == pytest.approx(0.5)
    assert ilc["stats"]["scrap"]["mean"] == pytest.approx(0.5)
    assert ilc["intervals"]["yield"] == pytest.approx(bootstrap_interval([0.0, 1.0]))
    # by seed: ilc yields 0, 1; the baseline 0.5, 0; scrap 1, 0 against 0.5, 0
    assert ilc["paired"]["against"] == "fixed-nominal-best"
    assert ilc["paired"]["yield"]["mean_difference"] == pytest.approx((-0.5 + 1.0) / 2)
    assert (ilc["paired"]["yield"]["wins"], ilc["paired"]["yield"]["losses"]) == (1, 1)
    assert ilc["paired"]["scrap"]["mean_difference"] == pytest.approx((0.5 + 0.0) / 2)
    # regret: the oracle's yields 1, 0.5 against ilc's 0, 1
    assert ilc["regret"]["mean"] == pytest.approx((1.0 + -0.5) / 2)
    assert "paired" not in rows["fixed-nominal-best"] and "regret" not in rows["oracle"]
    # the headroom: the oracle's 1, 0.5 against the baseline's 0.5, 0; ilc's gains -0.5, +1 of it
    assert ilc["headroom"]["headroom"] == pytest.approx(0.5)
    assert ilc["headroom"]["share"] == pytest.approx(0.25 / 0.5)
    assert ilc["headroom"]["seeds"] == [0, 1]
    assert "headroom" not in rows["fixed-nominal-best"] and "headroom" not in rows["oracle"]
    text = report.report_text(list(rows.values()))
    assert "| wear | ilc | +0.25 [" in text and "p = 1, 1/0/1 |" in text
    assert "| wear | 0.50 [0.50, 0.50] | **ilc** | 0.50 [" in text
    # ilc scraps 1 against 0.5 on seed 0 and ties on seed 1
    assert "- wear: ilc scraps +0.250 [" in text and "worse/equal/better on 1/1/0 seeds" in text
    assert "scrap (fraction" in text and "| ilc | 0.50 | 0.50 | 0 |" in text


def test_summary_of_episodes_without_the_new_metrics_still_reads():
    ep = _episode("ilc", 0, [True], [False])
    for key in ("scrap", "worst_max_error_mm"):
        del ep["metrics"][key]
    (row,) = report.summarise([ep], {})
    assert "scrap" not in row["intervals"] and row["stats"]["scrap"]["mean"] is None
    assert "| wear | ilc | 1.00 [1.00, 1.00] | - |" in report.markdown_table([row])


# ---------------------------------------------------------------------------------------------- overhead
class SlowTuner(Tuner):
    """Spends a known time in every ask and tell, so that its measured overhead is known."""

    name = "slow"

    def ask(self) -> np.ndarray:
        time.sleep(0.02)
        return wmap.weights_to_action([100.0] * 3, [0.01] * 6)

    def tell(self, action: np.ndarray, obs: np.ndarray, reward: float, info: dict[str, Any]) -> None:
        time.sleep(0.01)


def test_the_tuners_own_compute_is_measured_apart_from_the_repetitions():
    res = SlowTuner().run(FakeWindingEnv(terminate=False), budget=5, seed=0)
    # 4 asks (the first repetition is the reset) and 5 tells
    assert 4 * 0.02 + 5 * 0.01 <= res.tuner_time_s < res.wall_time_s
    assert res.tuner_time_s < 4 * 0.02 + 5 * 0.01 + 0.5
    assert res.to_dict()["tuner_time_s"] == res.tuner_time_s
    assert type(res).from_dict(res.to_dict()).tuner_time_s == res.tuner_time_s


def test_the_overhead_is_kept_beside_the_metrics_and_tabled_apart_by_hand():
    eps = [_episode("ilc", 0, [True, True], [False, False]), _episode("ilc", 1, [True, True], [False, False]),
           _episode("ilc", 0, [True, True], [False, False], scenario="shift"),
           _episode("bo", 0, [True, True], [False, False])]
    for ep, ms in zip(eps, (2.0, 4.0, 30.0, 100.0), strict=True):
        ep.update(tuner_ms_per_rep=ms, wall_time_s=1.0 + 2e-3 * ms, replayed=0)
    rows = report.summarise(eps, {})
    assert all("tuner_ms_per_rep" not in r["stats"] for r in rows)  # wall-clock: not a metric
    assert rows[0]["overhead"] == {"tuner_ms_per_rep": 3.0, "values": [2.0, 4.0]}
    assert report.repetition_seconds(eps) == pytest.approx(0.5)  # (wall - tuner) / 2 repetitions, every episode
    text = report.overhead_table(rows, 0.5).splitlines()
    assert text[2] == "| ilc | 4 | 30 | 0.8 % | 0 |"  # median of 2, 4, 30 ms; 4 ms of a 0.5 s repetition
    assert text[3] == "| bo | 100 | 100 | 20 % | 0 |"
    assert "ms/rep" not in report.markdown_table(rows)  # table.md stays deterministic


def test_the_offline_repetitions_of_a_row_are_in_the_table_the_overhead_and_the_episodes(tmp_path):
    from agents.benchmark.runner import offline_repetitions

    eps = [_episode("ilc-robust", 0, [True, True], [False, False]),
           _episode("ff-robust", 0, [True, True], [False, False]),
           _episode("mine:Tuner", 0, [True, False], [False, False]), _episode("fixed-identity", 0, [True], [False])]
    summaries = [("ilc-robust", {"n_offline_repetitions": 25, "n_offline_run_here": 0}),
                 ("ff-robust", {"n_offline_repetitions": 25}), ("mine:Tuner", {"n_offline_repetitions": 7}),
                 ("fixed-identity", {})]
    # the job's repetitions (the sweep found in a cache costs them too), or what a tuner reports of its own
    cost = offline_repetitions(["ilc-robust", "ff-robust", "mine:Tuner", "fixed-identity"],
                               {"ilc-sweep": {"repetitions": 25}}, summaries)
    assert cost == {"ilc-robust": 25, "ff-robust": 25, "mine:Tuner": 7}
    for ep in eps:
        ep.update(tuner_ms_per_rep=1.0, wall_time_s=1.0, replayed=0, offline_repetitions=cost.get(ep["tuner"], 0))
        for i, ev in enumerate(ep["evaluations"]):
            ev.update(index=i + 1, weights={"Q": [1.0] * 3, "R": [1.0] * 6})  # what repetitions.csv reads
    rows = report.summarise(eps, cost)
    table = report.markdown_table(rows).splitlines()
    assert [line.rsplit("|", 2)[1].strip() for line in table[2:]] == ["25", "25", "7", "0"]
    overhead = report.overhead_table(rows).splitlines()
    assert overhead[0].endswith("| offline reps |") and overhead[2].endswith("| 25 |") and overhead[4].endswith("| 7 |")
    episodes_csv, _ = report.write_csvs(tmp_path, eps)
    lines = episodes_csv.read_text().splitlines()
    assert lines[0].endswith(",offline_repetitions") and [line.rsplit(",", 1)[1] for line in lines[1:]] == \
        ["25", "25", "7", "0"]



def test_no_headroom_no_share_and_no_harm_is_said():
    eps = [_episode("fixed-nominal-best", 0, [True, True], [False, False]),
           _episode("oracle", 0, [True, True], [False, False]), _episode("ilc", 0, [True, False], [False, False])]
    rows = {r["tuner"]: r for r in report.summarise(eps, {})}
    assert rows["ilc"]["headroom"]["headroom"] == 0.0 and rows["ilc"]["headroom"]["share"] is None
    assert report.headroom_table(list(rows.values())) == ""
    text = report.report_text(list(rows.values()))
    assert "share of it each tuner captures" not in text
    assert "no tuner scraps more than the baseline on any scenario." in text
    # without the baseline there is nothing to scrap more than
    alone = report.report_text(report.summarise([eps[2]], {}))
    assert "scraps more" not in alone and "scrapping more" not in alone


def test_the_best_adaptive_row_is_marked_and_runs_split_by_scenario_read_as_one_table(tmp_path):
    a = [_episode("fixed-nominal-best", 0, [False, False], [False, False]),
         _episode("oracle", 0, [True, True], [False, False]),
         _episode("fixed-robust", 0, [True, True], [False, False]),  # all of the headroom, but a fixed reference
         _episode("ilc", 0, [True, False], [False, False])]
    b = [{**ep, "scenario": "spool"} for ep in a]
    for ep in a + b:
        ep["offline_repetitions"] = {"fixed-robust": 9, "ilc": 0}.get(ep["tuner"], 13)
    text = report.headroom_table(report.summarise(a, {}))
    assert "| wear | 1.00 [1.00, 1.00] | fixed-robust | 1.00 [" in text and "| **ilc** | 0.50 [" in text
    paths = []
    for name, eps in (("a", a), ("b", b)):
        paths.append(tmp_path / f"{name}.json")
        paths[-1].write_text(json.dumps({"episodes": eps}))
    offline = {"fixed-nominal-best": 13, "oracle": 13, "fixed-robust": 9, "ilc": 0}
    assert report.table_from(*paths) == report.report_text(report.summarise(a + b, offline))
    assert "| spool | ilc |" in report.table_from(*paths) and "| wear | ilc |" in report.table_from(*paths)
    against_ilc = report.table_from(*paths, baseline="ilc")
    assert "| yield - ilc | scrap - ilc |" in against_ilc and "| wear | fixed-robust | +0.50 [" in against_ilc
    with pytest.raises(ValueError, match="at least one"):
        report.table_from()
    (tmp_path / "empty.json").write_text("{}")
    with pytest.raises(ValueError, match="no episodes"):
        report.table_from(tmp_path / "empty.json")
