"""The score of one repetition: its error vector, reward, reward terms and whether it meets the spec.

A pure function of the configuration and the repetition's KPIs (the env's :meth:`_run` calls it
after the rollout and the clearance check), so the rules are in one place:

* a completed repetition: ``e`` by :func:`winding_env.kpi.error_vector` (capped at the
  observation bounds), reward ``-sum_i w_i e_i^2``;
* an aborted one: ``e`` at the abort bound (:func:`winding_env.kpi.abort_error_vector`) and a
  reward below that of every completed repetition, whatever the targets and reward weights;
* the spec: every ``e_i <= 0``, no abort, and with ``part_errors`` (``TetraWinding-v1``) no collision.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from winding_env.envs.config import EnvConfig
from winding_env.kpi import KpiTargets, abort_error_vector, error_names, error_vector, targets_met, weighted_cost

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Score:
    """The outcome of one repetition as the env reports it.

    Attributes:
        e: The error vector (the observation, float64).
        reward: ``-sum_i w_i e_i^2`` (or the abort reward).
        terms: Reward terms by component name (plus ``"abort": -1`` for an aborted repetition); they sum to the reward.
        met: Whether the repetition meets the spec (``info["targets_met"]``).
    """

    e: FloatArray
    reward: float
    terms: dict[str, float]
    met: bool

    def named(self, config: EnvConfig) -> dict[str, float]:
        """``e`` by component name (``info["e"]``)."""
        names = error_names(config.winding_errors, config.part_errors)
        return {name: float(v) for name, v in zip(names, self.e, strict=True)}


def score(config: EnvConfig, high: FloatArray, kpi: dict[str, float], aborted: bool, collided: bool,
          targets: KpiTargets | None = None) -> Score:
    """Score one repetition.

    Args:
        config: The env's configuration (targets, reward weights, which components e has).
        high: The upper bounds of the observation space (:func:`winding_env.kpi.error_upper_bounds`).
        kpi: The repetition's KPIs (tracking, winding and clearance).
        aborted: Whether the repetition stopped early.
        collided: Whether a link or the nozzle body penetrated the core or two checked links overlapped.
        targets: The tracking targets of this repetition (None: ``config.targets``; with
            ``config.plan_rate_target`` the env passes its product's, :func:`repetition_targets`).
    """
    targets = config.targets if targets is None else targets
    w = np.array(config.reward_weights)
    if not aborted:
        extended = config.winding_errors or config.part_errors
        e = error_vector(kpi, targets, config.winding_targets if extended else None, config.part_errors)
        e = np.minimum(e, high)
        reward = -weighted_cost(e, w)
        h = e
    else:
        e = abort_error_vector(high, config.abort_error_mm, targets)
        # a completed repetition has every e_i in [-1, e_abort_i]: sum_i w_i max(e_abort_i^2, 1) bounds its cost
        h = np.maximum(np.abs(e), 1.0)
        reward = -(weighted_cost(h, w) + 1.0)
    names = error_names(config.winding_errors, config.part_errors)
    terms = {name: float(-wi * v**2) for name, wi, v in zip(names, w, h, strict=True)}
    if aborted:
        terms["abort"] = -1.0  # the terms sum to the reward, for a reset's repetition too
    met = not aborted and targets_met(e, config.part_errors and collided)
    return Score(e=e, reward=float(reward), terms=terms, met=met)


def repetition_targets(config: EnvConfig, planned_rms_du: float) -> KpiTargets:
    """The tracking targets of a repetition on a product whose planned path has ``planned_rms_du`` (rad/s).

    With ``config.plan_rate_target`` the control-rate target is ``max(targets.rms_du,
    planned_rms_du)``; otherwise the configured targets.
    """
    if not config.plan_rate_target or planned_rms_du <= config.targets.rms_du:
        return config.targets
    return replace(config.targets, rms_du=float(planned_rms_du))
