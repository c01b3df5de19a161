"""Analytic stand-ins for TetraWinding-v0 with its API, for tests of the tuners' logic (fast, exact):
:class:`FakeWindingEnv` (the KPIs of x = log10(Q/R)) and :class:`WindowEnv` (a window of good x that moves with
the repetition)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from winding_env.envs import weights as wmap


class FakeWindingEnv(gym.Env):
    """Analytic stand-in with the env's API: KPIs are smooth functions of x = log10(Q/R) (mean over joints).

    RMSE = 30 * 10^(-1.2 x) mm below the instability at x ~ 4.5; ``fail_at`` makes the n-th
    repetition report solver failures and a saturated, degraded run; after repetition
    ``shift_at`` the plant needs a decade more x for the same RMSE (a change held weights cannot
    absorb). ``terminate``: a repetition that meets the targets ends the episode (as ``nominal``).
    """

    def __init__(self, fail_at: int | None = None, shift_at: int | None = None, terminate: bool = True) -> None:
        self.action_space = gym.spaces.Box(-1.0, 1.0, (9,), np.float32)
        self.observation_space = gym.spaces.Box(-1.0, 1e4, (4,), np.float32)
        self.fail_at, self.shift_at, self.terminate = fail_at, shift_at, terminate
        self.n = 0

    def _run(self, q: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        self.n += 1
        x = float(np.mean(np.log10(q)) - np.mean(np.log10(r)))
        if self.shift_at is not None and self.n > self.shift_at:
            x -= 1.0
        unstable = max(x - 4.5, 0.0)
        rmse = 30.0 * 10 ** (-1.2 * x) + 0.1 + 20 * unstable
        kpi = {"rmse_mm": rmse, "max_error_mm": 2.2 * rmse, "mean_error_mm": 0.8 * rmse,
               "rms_du": 0.005 + 0.2 * unstable, "sat_ratio": min(1.0, unstable), "control_effort": 70.0,
               "solve_time_ms_mean": 1.0, "solve_time_ms_p99": 2.0, "solve_time_ms_max": 3.0,
               "solver_failures": 0, "n_steps": 100}
        if self.fail_at is not None and self.n == self.fail_at:
            kpi.update(solver_failures=37, sat_ratio=0.4, rmse_mm=8.0, max_error_mm=20.0, rms_du=0.3)
        tgt = np.array([1.0, 0.025, 0.01, 2.0])
        e = (np.array([kpi["rmse_mm"], kpi["rms_du"], kpi["sat_ratio"], kpi["max_error_mm"]]) - tgt) / tgt
        info = {"kpi": kpi, "weights": {"Q": q.tolist(), "R": r.tolist()}, "targets_met": bool(np.all(e <= 0)),
                "reward_terms": {k: -float(v**2) for k, v in zip(("e_rmse", "e_du", "e_sat", "e_max"), e, strict=True)},
                "trajectory": {}}
        return e.astype(np.float32), info

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        q, r = np.ones(3), np.ones(6)
        if options:
            q, r = np.asarray(options.get("Q", q), float), np.asarray(options.get("R", r), float)
        return self._run(q, r)

    def step(self, action):
        q, r = wmap.action_to_weights(np.clip(np.asarray(action, np.float64), -1, 1))
        e, info = self._run(q, r)
        return e, float(sum(info["reward_terms"].values())), self.terminate and info["targets_met"], False, info


#: Decades of x per unit of error of :class:`WindowEnv`: a part is scrap (an error past 1) half a decade outside
#: the window.
SLOPE = 0.5


class WindowEnv(FakeWindingEnv):
    """The window ``[lo, hi]`` of x at repetition ``n`` (from 1) is ``window(n)``; v0's action and error layout
    (the stand-in's reset and step, another plant)."""

    def __init__(self, window: Callable[[int], tuple[float, float]]) -> None:
        super().__init__(terminate=False)
        self.observation_space = gym.spaces.Box(-10.0, 1e4, (4,), np.float32)
        self.window = window

    def _run(self, q: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        self.n += 1
        x = float(np.mean(np.log10(q)) - np.mean(np.log10(r)))
        lo, hi = self.window(self.n)
        e = np.array([(lo - x) / SLOPE, (x - hi) / SLOPE, -1.0, -1.0])
        met = bool(np.all(e <= 0))
        info = {"kpi": {"rmse_mm": 1.0 + e[0], "max_error_mm": 2.0, "rms_du": 0.025 * (1 + e[1]), "sat_ratio": 0.0},
                "weights": {"Q": q.tolist(), "R": r.tolist()}, "targets_met": met, "x": x,
                "reward_terms": {f"e{i}": -float(v**2) for i, v in enumerate(e)}, "trajectory": {}}
        return e.astype(np.float64), info
