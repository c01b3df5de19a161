"""The safe monitoring ILC (``ILCConfig.paper(safe=True)``, the benchmark's ``ilc-safe``): adaptation that does no harm.

A stand-in plant with a window of good weights in x = log10(Q/R) that moves with the repetition: its RMSE error
falls with x (the soft side), its control-rate error rises with x (the stiff side), both linear with slope
1/0.5 per decade, so a part is scrap (an error past 1) half a decade outside the window.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from standin import SLOPE, WindowEnv

from agents.benchmark.metrics import is_scrap
from agents.ilc import ILCConfig, ILCTuner

S_TRUE = np.array([[-1.0 / SLOPE], [1.0 / SLOPE], [0.0], [0.0]])  # de/dx (ratio space)
START = 2.0  # x of the warm start: the middle of the first window


def warm(x: float = START) -> dict[str, tuple[float, ...]]:
    return {"initial_q": (10 ** (x / 2),) * 3, "initial_r": (10 ** (-x / 2),) * 6}


def safe_ilc(S: np.ndarray = S_TRUE, **kw: Any) -> ILCTuner:
    return ILCTuner(ILCConfig.paper(monitor=True, safe=True, param="ratio", **warm(), **kw), S=S)


def xs(result: Any) -> list[float]:
    return [float(np.mean(np.log10(e.weights["Q"])) - np.mean(np.log10(e.weights["R"]))) for e in result.evaluations]


def scrap(result: Any) -> int:
    return sum(is_scrap({"e": list(e.e), "info": {"targets_met": e.targets_met, "kpi": {}}})
               for e in result.evaluations)


def moving(at: int, to: tuple[float, float]) -> Callable[[int], tuple[float, float]]:
    return lambda n: (1.5, 2.5) if n <= at else to


def test_it_recovers_after_an_abrupt_change_without_a_single_probe():
    budget = 16
    res = safe_ilc().run(WindowEnv(moving(4, (2.4, 3.4))), budget=budget, seed=0, hold=True)
    purposes = [e.purpose for e in res.evaluations]
    assert "sensitivity" not in purposes and len(purposes) == budget
    assert purposes[:4] == ["initial", "hold", "hold", "hold"]
    met = [e.targets_met for e in res.evaluations]
    assert all(met[:4]) and not met[4]  # the change: the held weights miss
    back = met.index(True, 4)
    assert back <= 7 and all(met[back:])  # two steps of at most 0.25 decade, then held again
    steps = np.diff(xs(res))
    assert np.max(np.abs(steps)) <= 0.25 + 1e-9
    assert scrap(res) == 0 and res.summary["n_fallbacks"] == 0


def test_it_never_steps_further_than_safe_step_past_the_weights_seen_making_no_scrap():
    res = safe_ilc().run(WindowEnv(moving(1, (3.5, 4.5))), budget=12, seed=0, hold=True)  # 1.5 decades away
    x = xs(res)
    hi = START
    for xi, ev in zip(x, res.evaluations, strict=True):
        assert xi <= hi + 0.25 + 1e-9  # the box of x known to make no scrap, widened by one safe step at most
        if float(np.max(ev.e)) <= 1.0:
            hi = max(hi, xi)
    assert max(x) == pytest.approx(START + 0.25)  # every part from x = 2 to 2.25 is scrap: it goes no further
    assert sum(e.purpose == "update" for e in res.evaluations) <= 3  # and then backs off


def test_where_no_weights_help_it_does_no_harm_and_backs_off():
    budget = 20
    hopeless = lambda n: (1.5, 2.5) if n <= 2 else (2.4, 1.8)  # noqa: E731  (no x meets from repetition 3 on)
    res = safe_ilc().run(WindowEnv(hopeless), budget=budget, seed=0, hold=True)
    held_miss = 0.8  # the held weights' worst error there (x = 2: the RMSE side misses by 0.4 decade)
    assert scrap(res) == 0
    assert max(float(np.max(e.e)) for e in res.evaluations) <= held_miss + 1e-9  # never worse than holding
    n_steps = sum(e.purpose == "update" for e in res.evaluations)
    # it tried (to 0.6), and then held to the end: a step did worse, and its best, 0.6, is past half-way to the scrap
    # line (rearm_below): every later miss is guarded, none re-arms
    purposes = [e.purpose for e in res.evaluations]
    last_step = max(i for i, p in enumerate(purposes) if p == "update")
    assert 1 <= n_steps <= 3 and res.summary["n_fallbacks"] == 1 and res.summary["n_rearms"] == 1
    assert res.summary["n_guarded"] == len(purposes) - 1 - last_step and last_step < 8
    # without that guard it tries again after 1, 3, 7 misses (the exponential back-off), never worse than holding
    tries = safe_ilc(rearm_below=1.0).run(WindowEnv(hopeless), budget=budget, seed=0, hold=True)
    assert 2 <= sum(e.purpose == "update" for e in tries.evaluations) <= 6 and tries.summary["n_fallbacks"] >= 2
    assert scrap(tries) == 0 and max(float(np.max(e.e)) for e in tries.evaluations) <= held_miss + 1e-9
    # the monitoring law it replaces probes half a decade each time it re-arms, and scraps parts doing so
    old = ILCTuner(ILCConfig.paper(monitor=True, param="ratio", **warm())).run(WindowEnv(hopeless), budget=budget,
                                                                                seed=0, hold=True)
    assert scrap(old) > scrap(res) and sum(e.purpose == "sensitivity" for e in old.evaluations) > 0


def test_a_step_that_does_not_help_falls_back_to_the_best_weights_and_defers_the_next_arming():
    wrong = -S_TRUE  # a stale sensitivity with the wrong sign: the first step goes the wrong way
    res = safe_ilc(S=wrong).run(WindowEnv(moving(1, (2.2, 3.2))), budget=10, seed=0, hold=True)
    ev = res.evaluations
    x = xs(res)
    assert [e.purpose for e in ev[:4]] == ["initial", "hold", "update", "hold"]
    assert x[2] < START and not ev[2].targets_met  # the wrong way: worse than the held weights
    assert x[3] == pytest.approx(START, abs=1e-12)  # fallen back to the weights it left
    assert res.summary["n_fallbacks"] >= 1
    assert ev[4].purpose == "hold"  # back-off: one missed held repetition sat out before the next arming
    # the secant of that step corrected S: the next arming steps the right way and meets the targets
    again = next(i for i in range(5, len(ev)) if ev[i].purpose == "update")
    assert x[again] > START
    assert any(e.targets_met for e in ev[again:])


def test_safe_needs_monitoring_a_given_s_and_no_perturbation_refresh():
    with pytest.raises(ValueError, match="needs monitor=True"):
        ILCConfig.paper(safe=True)
    with pytest.raises(ValueError, match="refresh must be 'secant' or 'none'"):
        ILCConfig.paper(safe=True, monitor=True, refresh="perturb")
    for bad in (0.0, -0.1, 7.0, float("nan")):
        with pytest.raises(ValueError, match="safe_step"):
            ILCConfig.paper(safe=True, monitor=True, safe_step=bad)
    with pytest.raises(ValueError, match="safe must be True or False"):
        ILCConfig.paper(safe=1, monitor=True)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="never probes on real parts: give S"):
        ILCTuner(ILCConfig.paper(monitor=True, safe=True, param="ratio")).run(WindowEnv(lambda n: (1.5, 2.5)), budget=2)


def test_the_sweep_sensitivity_is_the_central_difference_one_sided_at_the_ends():
    from agents.benchmark.offline import sweep_sensitivity

    xs_ = [1.0, 1.5, 2.0]
    errs = [[3.0, -1.0], [2.0, 0.0], [0.0, 4.0]]
    np.testing.assert_allclose(sweep_sensitivity(xs_, errs, 1.5), [[-3.0], [5.0]])  # (e(2) - e(1)) / 1
    np.testing.assert_allclose(sweep_sensitivity(xs_, errs, 1.0), [[-2.0], [2.0]])  # forward at the low end
    np.testing.assert_allclose(sweep_sensitivity(xs_, errs, 2.0), [[-4.0], [8.0]])  # backward at the high end
    with pytest.raises(ValueError, match="not a setting"):
        sweep_sensitivity(xs_, errs, 1.25)
    with pytest.raises(ValueError, match="ascending"):
        sweep_sensitivity([1.0, 1.0], errs[:2], 1.0)
    with pytest.raises(ValueError, match="differ in length"):
        sweep_sensitivity(xs_, [[1.0], [2.0, 3.0], [1.0]], 1.0)


def test_the_benchmark_row_starts_from_the_offline_weights_and_sensitivity():
    from agents.benchmark.protocol import make_tuner

    offline = {"weights": {"Q": [10.0] * 3, "R": [0.1] * 6}, "sensitivity": S_TRUE.tolist()}
    tuner = make_tuner("ilc-safe", offline)
    assert isinstance(tuner, ILCTuner) and tuner.config.safe and tuner.config.param == "ratio"
    res = tuner.run(WindowEnv(moving(3, (2.4, 3.4))), budget=10, seed=0, hold=True)
    assert xs(res)[0] == pytest.approx(START) and "sensitivity" not in [e.purpose for e in res.evaluations]
    assert res.evaluations[-1].targets_met
