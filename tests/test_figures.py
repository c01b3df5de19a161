"""The benchmark's figures: which tuners are drawn, integer repetition ticks, legends outside the data, the
interval chart read back, and the figures made again from a benchmark.json."""

from __future__ import annotations

import json
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import pytest

from agents.base import jsonable
from agents.benchmark import episode_metrics, figures, report
from agents.benchmark.stats import bootstrap_interval

#: A v1 run's tuners, in table order.
RUN = ("fixed-identity", "fixed-nominal-best", "fixed-robust", "bo-offline", "bo-online-tied", "ilc", "ilc-monitor",
       "ilc-monitor-warm", "ilc-safe", "bo-tv", "bo-et", "bo-safe", "rl", "oracle")


def _episode(tuner: str, scenario: str, seed: int, reps: int = 3, level: float = -0.2) -> dict[str, Any]:
    """An episode of ``reps`` repetitions whose errors are ``level`` (+ a seeded jitter), a 1 -> 4 kg step at
    repetition 2 and a product change at repetition 3."""
    rng = np.random.default_rng(seed)
    evs = []
    for i in range(reps):
        e = [float(level + 0.1 * rng.standard_normal()) for _ in range(6)]
        evs.append({"index": i, "targets_met": max(e) <= 0, "e": e, "purpose": "update",
                    "kpi": {"control_effort": 1.0}, "weights": {"Q": [1.0] * 3, "R": [0.1] * 6},
                    "info": {"conditions": {"payload_mass": 1.0 if i < 1 else 4.0, "thread_tension": 5.0},
                             "product": "small" if i < 2 else "large", "abrupt_change": i == 1}})
    return {"tuner": tuner, "scenario": scenario, "seed": seed, "metrics": episode_metrics(evs), "evaluations": evs}


def _run(tuners: tuple[str, ...] = RUN, scenarios: tuple[str, ...] = ("shift",), seeds: tuple[int, ...] = (100, 101),
         reps: int = 3) -> list[dict[str, Any]]:
    return [_episode(t, s, seed, reps, level=-0.5 + 0.05 * k) for s in scenarios for k, t in enumerate(tuners)
            for seed in seeds]


# ---------------------------------------------------------------------------------------------- selection
def test_the_default_lines_are_the_oracle_the_best_fixed_weights_and_the_adaptive_tuners():
    assert figures.select_lines(RUN) == ["oracle", "fixed-nominal-best", "fixed-robust", "ilc-monitor-warm",
                                         "ilc-safe", "bo-tv", "bo-et", "bo-safe"]
    # a v0 run without the warm-started adaptive tuners: the first four adaptive ones of the run
    v0 = ("fixed-identity", "fixed-nominal-best", "bo-offline", "bo-offline-tied", "bo-online", "bo-online-tied",
          "ilc", "ilc-monitor", "ilc-monitor-ratio", "rl")
    assert figures.select_lines(v0) == ["fixed-nominal-best", "bo-online", "bo-online-tied", "ilc", "ilc-monitor"]
    assert figures.select_lines(("fixed-identity", "ilc", "my.pkg:Tuner")) == ["ilc", "my.pkg:Tuner"]
    # nothing of either: the run's first tuners
    assert figures.select_lines(("fixed-identity", "bo-offline")) == ["fixed-identity", "bo-offline"]
    static = tuple(f"fixed-{k}" for k in range(8))
    assert figures.select_lines(static) == list(static[: figures.MAX_LINES])


def test_lines_given_are_drawn_in_their_order_and_must_be_in_the_run():
    assert figures.select_lines(RUN, ["rl", "oracle"]) == ["rl", "oracle"]
    with pytest.raises(ValueError, match="bo-ghost; the run has fixed-identity"):
        figures.select_lines(RUN, ["rl", "bo-ghost"])
    with pytest.raises(ValueError, match="none given"):
        figures.select_lines(RUN, [])


def test_the_references_keep_their_colours_whatever_else_is_drawn():
    a, b = figures.colours(["oracle", "ilc"]), figures.colours(["fixed-robust", "bo-tv", "oracle", "ilc"])
    assert a["oracle"] == b["oracle"] == "black"
    assert len(set(b.values())) == 4


# ---------------------------------------------------------------------------------------------- a scenario
def test_a_scenarios_figure_draws_the_selection_with_integer_ticks_and_its_legends_outside():
    fig = figures.scenario_figure("shift", _run())
    try:
        layout = figures.layout_of(fig)
        tuners = [t for t in figures.select_lines(RUN)]
        rmse = fig.axes[0]
        drawn = [line.get_label() for line in rmse.get_lines() if not line.get_label().startswith("_")]
        assert drawn[: len(tuners)] == [f"{t} (2 seeds)" for t in tuners]
        assert layout.legends[0] == (*(f"{t} (2 seeds)" for t in tuners), "target", "scrap (2 x target)")
        assert layout.legends[1] == ("payload_mass: 1 -> 4",)  # the condition that changes, in its own panel
        assert len(fig.axes) == 4  # no twin axis on the data
        # three repetitions: the ticks are 1, 2, 3 on every panel (matplotlib's own would put 1.5 and 2.5 there)
        assert layout.xticks == ((1.0, 2.0, 3.0),) * 4
        assert layout.overlaps == ()
        # the median over the two seeds at each repetition, and the target as a line
        eps = sorted((ep for ep in _run() if ep["tuner"] == "oracle"), key=lambda ep: ep["seed"])
        want = np.median([[(ev["e"][0] + 1.0) * 1.0 for ev in ep["evaluations"]] for ep in eps], axis=0)
        assert rmse.get_lines()[0].get_ydata() == pytest.approx(want)
        assert any(list(line.get_ydata()) == [1.0, 1.0] for line in rmse.get_lines())  # the 1 mm target
    finally:
        plt.close(fig)


@pytest.mark.parametrize("reps", [1, 2, 7, 40])
def test_repetition_ticks_are_integers_at_any_length(reps):
    fig = figures.scenario_figure("shift", _run(tuners=("fixed-nominal-best", "ilc"), seeds=(1,), reps=reps))
    try:
        layout = figures.layout_of(fig)
        for ticks in layout.xticks:
            assert ticks and all(float(t).is_integer() for t in ticks)
            assert min(ticks) >= 1 and max(ticks) <= reps
        assert layout.overlaps == ()
    finally:
        plt.close(fig)


def test_a_legend_inside_the_data_is_seen():
    fig, ax = plt.subplots()
    try:
        ax.plot([1, 2], [1, 2], label="x")
        ax.legend(loc="center")
        assert figures.layout_of(fig).overlaps == ((0, 0),)
    finally:
        plt.close(fig)


def test_the_band_and_the_episodes_are_checked():
    with pytest.raises(ValueError, match="band must be one of iqr, minmax"):
        figures.scenario_figure("shift", _run(), band="sd")
    with pytest.raises(ValueError, match="no episodes"):
        figures.scenario_figure("shift", [])


def test_a_min_max_band_spans_the_seeds():
    eps = _run(tuners=("ilc",), seeds=(1, 2, 3))
    fig = figures.scenario_figure("shift", eps, band="minmax")
    try:
        (band, *_) = fig.axes[0].collections
        ys = band.get_paths()[0].vertices[:, 1]
        values = [[(ev["e"][0] + 1.0) for ev in ep["evaluations"]] for ep in eps]
        assert ys.max() == pytest.approx(np.max(values)) and ys.min() == pytest.approx(np.min(values))
        assert "min-max band" in fig.get_suptitle()
    finally:
        plt.close(fig)


# ---------------------------------------------------------------------------------------------- across scenarios
def test_the_yield_chart_shows_each_rows_mean_and_interval_per_scenario():
    rows = report.summarise(_run(tuners=("fixed-nominal-best", "ilc", "oracle"), scenarios=("a", "b", "c"),
                                 seeds=(1, 2, 3, 4), reps=4), {})
    fig = figures.interval_chart(rows, "yield")
    try:
        panels = [ax for ax in fig.axes if ax.get_visible()]
        assert [ax.get_title() for ax in panels] == ["a", "b", "c"]
        ilc = next(r for r in rows if r["scenario"] == "b" and r["tuner"] == "ilc")
        ax = panels[1]
        labels = {float(y): t.get_text() for y, t in zip(panels[0].get_yticks(), panels[0].get_yticklabels(),
                                                          strict=True)}
        assert [labels[y] for y in sorted(labels, reverse=True)] == ["fixed-nominal-best", "ilc", "oracle"]  # top down
        bars = ax.containers[1]  # one error bar per tuner, in table order
        (segment,) = bars.lines[2][0].get_segments()
        assert segment[:, 0] == pytest.approx(bootstrap_interval([ep["metrics"]["yield"] for ep in _run(
            tuners=("fixed-nominal-best", "ilc", "oracle"), scenarios=("b",), seeds=(1, 2, 3, 4), reps=4)
            if ep["tuner"] == "ilc"]))
        assert bars.lines[0].get_xdata()[0] == pytest.approx(ilc["stats"]["yield"]["mean"])
        assert figures.layout_of(fig).overlaps == ()
    finally:
        plt.close(fig)
    with pytest.raises(ValueError, match="no summary row has 'yield'"):
        figures.interval_chart([{k: v for k, v in r.items() if k != "intervals"} for r in rows])


def test_figures_are_made_again_from_a_benchmark_json(tmp_path):
    eps = _run(scenarios=("nominal", "shift"), reps=5)
    path = tmp_path / "run" / "benchmark.json"
    path.parent.mkdir()
    data = {"config": {"scenarios": ["nominal", "shift"], "env": {"layers": 1}}, "summary": report.summarise(eps, {}),
            "episodes": eps}
    path.write_text(json.dumps(jsonable(data)))
    paths = report.figures_from(path, tmp_path / "figs")
    assert [p.name for p in paths] == ["benchmark_nominal.png", "benchmark_shift.png", "yield_intervals.png",
                                       "scrap_intervals.png"]
    assert all(p.parent == tmp_path / "figs" and p.stat().st_size > 20_000 for p in paths)
    # a summary of before the intervals: computed again from the episodes
    for row in data["summary"]:
        del row["intervals"]
    path.write_text(json.dumps(jsonable(data)))
    assert len(report.figures_from(path, tmp_path / "again", lines=["oracle"])) == 4
    path.write_text(json.dumps({"summary": []}))
    with pytest.raises(ValueError, match="no episodes"):
        report.figures_from(path, tmp_path / "none")
