"""The robust ILC law on a changing plant (``ILCConfig(monitor=True)``, the benchmark's ``ilc-robust``).

On the stand-in whose window of good x moves with the repetition (``standin.WindowEnv``), with the sweep of its
first window as the law's nominal sweep: the law holds a commissioned start, steps by ``rearm_radius`` after a
miss, returns to the weights it held when a step does worse, follows a stability edge that moves down, and where
the window closes scraps no more than the fixed weights. The benchmark row's warm start and its offline count are
checked here too; the short real task for the sweep's cache.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from standin import SLOPE, FakeWindingEnv, WindowEnv

from agents.benchmark.metrics import is_scrap
from agents.fixed import FixedWeightsTuner
from agents.ilc import ILCConfig, ILCTuner
from agents.ilc.sweep import SWEEP_GRID, NominalSweep

START = 2.0  # the middle of the first window: the sweep meets there, a commissioned start
S_TRUE = np.array([[-1.0 / SLOPE], [1.0 / SLOPE], [0.0], [0.0]])


def window_sweep(lo: float = 1.5, hi: float = 2.5, wrong: bool = False) -> NominalSweep:
    """The stand-in's errors over the sweep's grid at the window ``[lo, hi]`` (``wrong``: its RMSE error rises with
    x as its control-rate error does, a sweep whose shape the plant does not have)."""
    errs = []
    for x in SWEEP_GRID:
        soft, stiff = (lo - x) / SLOPE, (x - hi) / SLOPE
        errs.append((stiff if wrong else soft, stiff, -1.0, -1.0))
    return NominalSweep(SWEEP_GRID, tuple(errs), tuple(max(e) <= 0 for e in errs), (False,) * len(SWEEP_GRID))


def warm(x: float = START) -> dict[str, tuple[float, ...]]:
    return {"initial_q": (10 ** (x / 2),) * 3, "initial_r": (10 ** (-x / 2),) * 6}


def robust(sweep: NominalSweep | None = None, **kw: Any) -> ILCTuner:
    return ILCTuner(ILCConfig(monitor=True, **warm(), **kw), sweep=sweep or window_sweep())


def run(tuner: Any, window: Callable[[int], tuple[float, float]], budget: int) -> Any:
    return tuner.run(WindowEnv(window), budget=budget, seed=0, hold=True)


def xs(result: Any) -> list[float]:
    return [float(np.mean(np.log10(e.weights["Q"])) - np.mean(np.log10(e.weights["R"]))) for e in result.evaluations]


def scrap(result: Any) -> int:
    return sum(is_scrap({"e": list(e.e), "info": {}}) for e in result.evaluations)


def met(result: Any) -> int:
    return sum(e.targets_met for e in result.evaluations)


def fixed() -> FixedWeightsTuner:
    return FixedWeightsTuner([10 ** (START / 2)] * 3, [10 ** (-START / 2)] * 6)


# ---------------------------------------------------------------------------------------------- the law
def test_a_commissioned_start_is_held_and_a_miss_steps_by_the_rearm_radius():
    res = run(robust(), lambda n: (1.5, 2.5) if n <= 4 else (2.2, 3.2), budget=10)
    purposes = [e.purpose for e in res.evaluations]
    assert purposes[:5] == ["initial", "hold", "hold", "hold", "hold"]  # the start met: held, no step, no probe
    assert not res.evaluations[4].targets_met and purposes[5] == "update"  # the window moved: one step
    assert xs(res)[5] == pytest.approx(START + 0.25)  # the sweep's offset model says up; the step is the radius
    assert all(e.targets_met for e in res.evaluations[5:]) and set(purposes[6:]) == {"hold"}
    assert res.final_weights == res.evaluations[5].weights and res.summary["n_rearms"] == 1


def test_a_step_that_does_worse_returns_to_the_held_weights_and_the_next_goes_the_other_way():
    # a sweep of the wrong shape: its offset model says down where the moved window wants up
    res = run(robust(window_sweep(wrong=True)), lambda n: (1.5, 2.5) if n <= 3 else (2.2, 3.2), budget=12)
    x, ev = xs(res), res.evaluations
    assert [e.purpose for e in ev[:6]] == ["initial", "hold", "hold", "hold", "update", "hold"]
    assert x[4] == pytest.approx(START - 0.25) and max(ev[4].e) > max(ev[3].e)  # the model's way: worse
    assert x[5] == pytest.approx(START)  # back to the weights it held, which did best
    assert ev[6].purpose == "hold"  # one missed held repetition sat out (the back-off)
    up = next(i for i in range(7, len(ev)) if ev[i].purpose == "update")
    assert x[up] == pytest.approx(START + 0.25) and all(e.targets_met for e in ev[up:])  # the other way: met
    assert res.summary["n_backtracks"] == 1


def test_a_held_weight_that_turns_unstable_returns_to_the_weights_that_last_did_best_below_it():
    # the window moves up (the law follows to 2.25), then the servo softens: the stiff side falls to 1.7, where the
    # held 2.25 chatters (a control-rate error of 1.1: past the stability limit)
    def window(n: int) -> tuple[float, float]:
        return (1.5, 2.5) if n <= 3 else (2.2, 3.2) if n <= 9 else (1.2, 1.7)

    res = run(robust(), window, budget=16)
    x, ev = xs(res), res.evaluations
    assert x[8] == pytest.approx(2.25) and ev[8].targets_met
    assert ev[9].e[1] >= 1.0  # unstable at the held weights
    assert x[10] == pytest.approx(START) and ev[10].purpose == "hold"  # back to the weights held before, below it
    assert all(xi < 2.25 - 1e-9 for xi in x[10:])  # never again at or past the edge it measured
    assert ev[-1].targets_met and x[-1] <= 1.7
    s = res.summary
    assert s["n_returns"] == 1 and s["n_edge_moves"] >= 1 and s["stability_edge"] == pytest.approx(2.25)
    # the one part it scraps is the held one the servo softened under; it meets the spec where the fixed weights miss
    assert scrap(res) == 1 and met(res) > met(run(fixed(), window, budget=16))


def test_it_never_steps_into_the_sweeps_unstable_region():
    # the window moves far up: the law climbs by the radius, but stays a radius below the sweep's unstable setting
    res = run(robust(), lambda n: (1.5, 2.5) if n <= 2 else (4.0, 5.0), budget=14)
    edge = 3.0  # the sweep's control-rate error reaches 1 at x = 3.0 (its first window's stiff side + 0.5)
    assert max(xs(res)) <= edge - 0.25 + 1e-9


@pytest.mark.parametrize("k", [0.08, 0.1])
def test_where_the_window_closes_it_scraps_no_more_than_the_fixed_weights(k):
    # the window closes around the held x (half a decade wide, then narrower by k a repetition, then gone): no
    # weights help, and every step does worse
    def closing(n: int) -> tuple[float, float]:
        half = 0.5 - k * max(n - 3, 0)
        return (START - half, START + half)

    budget = 24
    base = run(fixed(), closing, budget)
    law = run(robust(), closing, budget)
    assert scrap(law) <= scrap(base) and met(law) == met(base)
    assert law.summary["n_guarded"] > 0
    # without the guard near the scrap line (rearm_below=1) its steps scrap a part the fixed weights do not
    assert scrap(run(robust(rearm_below=1.0), closing, budget)) > scrap(base)
    # the same for the safe law, with a stale S (one side's slope halved: its steps have a direction)
    stale = S_TRUE * np.array([[1.0], [0.5], [1.0], [1.0]])

    def safe(**kw: Any) -> ILCTuner:
        return ILCTuner(ILCConfig.paper(monitor=True, safe=True, param="ratio", **warm(), **kw), S=stale)

    assert scrap(run(safe(), closing, budget)) <= scrap(base)
    assert scrap(run(safe(rearm_below=1.0), closing, budget)) > scrap(base)


def test_from_a_start_the_sweep_does_not_meet_at_monitoring_changes_nothing_until_the_law_holds():
    sweep = NominalSweep(SWEEP_GRID, *zip(*[(tuple(float(v) for v in e), bool(i["targets_met"]))
                                              for e, i in (FakeWindingEnv()._run(np.full(3, 10 ** (x / 2)),
                                                                                 np.full(6, 10 ** (-x / 2)))
                                                           for x in SWEEP_GRID)], strict=True),
                         (False,) * len(SWEEP_GRID))
    runs = [ILCTuner(ILCConfig(monitor=m), sweep=sweep).run(gym.wrappers.TimeLimit(FakeWindingEnv(terminate=False),
                                                                                   20), budget=6, seed=0)
            for m in (False, True)]
    plain, watched = runs
    n = len(plain.evaluations)  # identity, then the robust law's step to the spec: it stops there
    assert n == 2 and plain.converged_at_evaluation == 2
    assert [e.weights for e in watched.evaluations[:n]] == [e.weights for e in plain.evaluations]
    assert [e.purpose for e in watched.evaluations[n:]] == ["hold"] * (6 - n)  # then held and watched


# ---------------------------------------------------------------------------------------------- the row
def test_the_benchmark_row_starts_at_its_sweeps_nominal_best_and_counts_the_sweep_offline():
    from agents.benchmark.protocol import NEEDS_OFFLINE, make_tuner, robust_start_x

    sweep = window_sweep()
    assert NEEDS_OFFLINE["ilc-robust"] == NEEDS_OFFLINE["ff-robust"] == "ilc-sweep"
    assert robust_start_x(sweep) == 2.5  # the smallest e_rmse among the settings that met (the nominal-best rule)
    offline = {"sweep": sweep.to_dict(), "repetitions": sweep.repetitions}
    tuner = make_tuner("ilc-robust", offline)
    assert isinstance(tuner, ILCTuner) and tuner.config.monitor and tuner.config.law == "robust"
    res = tuner.run(WindowEnv(lambda n: (1.5, 2.5)), budget=4, seed=0, hold=True)
    assert xs(res)[0] == pytest.approx(2.5) and res.summary["n_offline_repetitions"] == len(SWEEP_GRID)
    assert res.summary["n_offline_run_here"] == 0  # given, not run: still its cost
    with pytest.raises(ValueError, match="needs the offline result 'ilc-sweep'"):
        make_tuner("ilc-robust")


def test_the_closing_scenario_is_wear_past_its_range():
    from winding_env.scenarios import PRESETS, Scenario

    path = Path(__file__).resolve().parents[1] / "docs" / "results" / "feedforward" / "wear_past.json"
    past = Scenario.from_dict(json.loads(path.read_text()))
    assert past.name == "wear-past" and past.name not in PRESETS
    for seed in range(5):
        end, wear_end = (sc.schedule(np.random.default_rng(seed), 21)[-1][0] for sc in (past, PRESETS["wear"]))
        assert 90.0 <= min(end.servo_bandwidth) <= max(end.servo_bandwidth) <= 120.0 < 130.0 <= min(
            wear_end.servo_bandwidth)  # the servo past what the preset draws
        assert max(end.viscous_friction) <= 6.0 and max(end.coulomb_friction) <= 8.0  # the preset's worn levels

