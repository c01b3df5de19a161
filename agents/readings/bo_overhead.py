"""The adaptive BO tuners' own compute per repetition, timed on synthetic data (no simulation).

:func:`overhead` builds a tuner on a stand-in of an env's spaces (v0's or v1's action, an error vector
of ``n_e``), tells it ``n_points`` synthetic observations (a smooth bowl of the weights with an
in-spec region), then times ``repeats`` rounds of ``ask`` + ``tell`` (the hyper-parameter refits that
fall in those rounds included, as in an episode). The tuners' own compute is held to at most 20 % of a
simulated repetition (:data:`BOUND`).
"""

from __future__ import annotations

import time
from statistics import median
from typing import Any

import gymnasium as gym
import numpy as np

from agents.bo.adaptive.config import ETConfig, GPConfig, SafeConfig, TVConfig
from agents.bo.adaptive.tuners import AdaptiveBOTuner, ETBOTuner, SafeBOTuner, TVBOTuner
from winding_env.envs import weights as wmap

#: The share of a simulated repetition the adaptive tuners' own compute may take.
BOUND = 0.20

VARIANTS: dict[str, tuple[type[AdaptiveBOTuner], type[GPConfig]]] = {
    "bo-tv": (TVBOTuner, TVConfig), "bo-et": (ETBOTuner, ETConfig), "bo-safe": (SafeBOTuner, SafeConfig)}


class _Spaces:
    """The parts of an env a tuner's setup reads: its action map, initial weights, observation space."""

    def __init__(self, pose: bool, n_e: int) -> None:
        self.action_map = wmap.V1_MAP if pose else wmap.V0_MAP
        self.observation_space = gym.spaces.Box(-1.0, 1e4, (n_e,), np.float32)
        self.unwrapped = self
        self.config = self

    def initial_weights(self) -> dict[str, list[float]]:
        out = {"Q": [1.0] * wmap.N_Q, "R": [1.0] * wmap.N_R}
        if self.action_map.pose:
            out["pose"] = [0.1, 1.0]
        return out


def _synthetic(action: Any, n_e: int, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    a = np.asarray(action, dtype=np.float64)
    x = float(np.mean(a[: wmap.N_Q]) - np.mean(a[wmap.N_Q : wmap.N_WEIGHTS]))  # ~ log10(Q/R) / 6
    e = np.full(n_e, 4.0 * (x - 0.4) ** 2 - 0.3) + 0.05 * rng.standard_normal(n_e) + 0.1 * np.sin(3 * a[:n_e])
    return e, -float(np.sum(e**2))


def overhead(variant: str = "bo-tv", structure: str = "tied", n_points: int = 100, repeats: int = 20,
             pose: bool = True, seed: int = 0) -> dict[str, Any]:
    """Time a tuner's ask + tell after ``n_points`` observations (module docstring).

    Args:
        variant: ``"bo-tv"``, ``"bo-et"`` or ``"bo-safe"``.
        structure: ``"tied"``, ``"ratio"`` or ``"diag"`` (9-D on v0, 11-D on v1).
        n_points: Observations told before the timing.
        repeats: Timed ask + tell rounds.
        pose: The v1 action (11 elements, e of 6); False: v0's (9, e of 4).
        seed: Seed of the synthetic data and the tuner.

    Returns:
        ``{"variant", "structure", "dims", "n_points", "median_ms", "mean_ms", "max_ms", "fits",
        "gp_points"}``: per round of ask + tell, in milliseconds, the hyper-parameter fits in the timed
        rounds and the points the GP holds at the end. ``bo-et`` is timed with its reset disabled (the
        worst case: a reset only shrinks the data).

    Raises:
        ValueError: On an unknown variant or a non-positive ``n_points`` or ``repeats``.
    """
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {tuple(VARIANTS)}, got {variant!r}")
    for name, value in (("n_points", n_points), ("repeats", repeats)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    cls, cfg_cls = VARIANTS[variant]
    env = _Spaces(pose, 6 if pose else 4)
    # bo-et with its reset disabled: the worst case (a reset only shrinks the data the GP holds)
    cfg = ETConfig(structure=structure, threshold=1e6) if variant == "bo-et" else cfg_cls(structure=structure)
    tuner = cls(cfg)  # type: ignore[arg-type]
    tuner._bind_env(env)  # type: ignore[arg-type]
    tuner.setup(env, seed)  # type: ignore[arg-type]
    rng = np.random.default_rng(seed)
    n_e = env.observation_space.shape[0]
    for _ in range(n_points):
        a = tuner.full_action(rng.uniform(-1.0, 1.0, wmap.N_WEIGHTS) if structure != "diag"
                              else rng.uniform(-1.0, 1.0, env.action_map.n))
        if structure != "diag":  # a point of the space: its projection's action
            assert tuner.space is not None
            a = tuner.space.to_action(tuner._theta(tuner._u_of_action(a)))
        e, r = _synthetic(a, n_e, rng)
        tuner.tell(a, e, r, {"targets_met": bool(np.all(e <= 0))})
    tuner.ask()  # the first ask after the synthetic history: a fit, untimed, as the warm start's at setup
    assert tuner.gp is not None
    fits0 = tuner.gp.n_fits
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        a = tuner.full_action(tuner.ask())
        e, r = _synthetic(a, n_e, rng)
        tuner.tell(a, e, r, {"targets_met": bool(np.all(e <= 0))})
        times.append(1e3 * (time.perf_counter() - t0))
    assert tuner.space is not None
    return {"variant": variant, "structure": structure, "dims": tuner.space.dim, "n_points": n_points,
            "median_ms": median(times), "mean_ms": float(np.mean(times)), "max_ms": max(times),
            "fits": tuner.gp.n_fits - fits0, "gp_points": tuner.gp.n}


def overhead_table(n_points: int = 100, repeats: int = 40, pose: bool = True, seed: int = 0) -> list[dict[str, Any]]:
    """:func:`overhead` of every variant in the tied space and the full diag one (v1's 11-D, or v0's 9-D)."""
    return [overhead(variant, structure, n_points=n_points, repeats=repeats, pose=pose, seed=seed)
            for variant in VARIANTS for structure in ("tied", "diag")]


def overhead_text(rows: list[dict[str, Any]], repetition_s: float | None = None) -> str:
    """The rows of :func:`overhead_table` as a markdown table; with ``repetition_s`` (a simulated repetition's
    seconds), each median as a share of it beside the bound of :data:`BOUND` (20 %)."""
    head = "| tuner | space | dims | median ms | mean ms | max ms | refits timed |"
    rule = "|---|---|---|---|---|---|---|"
    if repetition_s is not None:
        head, rule = head + f" median / repetition (bound {100 * BOUND:.0f} %) |", rule + "---|"
    lines = [head, rule]
    for r in rows:
        line = (f"| {r['variant']} | {r['structure']} | {r['dims']} | {r['median_ms']:.1f} | {r['mean_ms']:.1f} | "
                f"{r['max_ms']:.0f} | {r['fits']} |")
        if repetition_s is not None:
            line += f" {100 * r['median_ms'] / (1e3 * repetition_s):.1f} % |"
        lines.append(line)
    return "\n".join(lines)
