"""Tuners of the NMPC weights that drive ``TetraWinding-v0`` through the Gymnasium API.

All tuners share one interface (:class:`agents.base.Tuner`): ``ask() -> action`` proposes
weights (an element of the env's action box), ``tell(action, obs, reward, info)`` learns from
the repetition they produced, and the inherited ``run(env, budget, callback)`` loop records
every closed-loop repetition — whatever it was run for — as an :class:`agents.base.Evaluation`
in a :class:`agents.base.TuningResult`. Its ``purpose`` is one of :data:`PURPOSES`:
``initial`` (the reset's repetition), ``sensitivity`` (an ILC perturbation probe), ``update``
(the ILC law's next weights), ``bo`` (a Bayesian-optimisation point), ``rl`` (a policy step),
``hold`` (the tuner's weights, kept after it stopped tuning), ``fixed`` (a baseline that
never tunes) and ``oracle`` (the benchmark's oracle bound, :mod:`agents.benchmark.oracle`: no tuner).

* :mod:`agents.ilc` — the paper's norm-optimal iterative law (eq:ilc:closedform), empirical
  sensitivity by perturbation, secant (Broyden) refresh, signed / hinge error modes; the law's
  pure functions live in :mod:`agents.ilc_law`.
* :mod:`agents.bo` — Bayesian optimisation (scikit-optimize, ARD Matern 5/2 GP, EI with
  bayesopt's overexploitation rule), the paper's Controller 1.
* :mod:`agents.bo_adaptive` — adaptive BO on BoTorch for a changing plant (``bo-safe``, ``bo-et``,
  ``bo-tv``), warm-started from offline data; needs the ``safebo`` extra.
* :mod:`agents.rl` — an RL baseline (stable-baselines3 SAC / TD3 / PPO) on a tuning-session
  wrapper.
* :mod:`agents.fixed` — fixed weights (the baselines).
* :mod:`agents.space` — the parameterisations (``diag`` / ``tied``, ``log10`` / ``raw``).
* :mod:`agents.report` — JSON / CSV / table output used by the scripts.
* :mod:`agents.jobs` — a whole tuning run as an executor job; :mod:`agents.batch` — a tuner's
  batch of repetitions on an executor; :mod:`agents.runlog` — resumable run logs.
* :mod:`agents.benchmark` — the held-out benchmark of the tuners under changing conditions.

The heavy dependencies (scikit-optimize, stable-baselines3, torch) are imported only when a BO or
RL tuner is built. See ``agents/README.md`` for the measurements behind the ILC defaults.
"""

from agents.base import PURPOSES, Evaluation, Tuner, TuningResult
from agents.bo import BOConfig, BOTuner
from agents.fixed import FixedWeightsTuner
from agents.ilc import ILCConfig, ILCTuner, norm_optimal_update, secant_update

__all__ = [
    "PURPOSES",
    "BOConfig",
    "BOTuner",
    "Evaluation",
    "FixedWeightsTuner",
    "ILCConfig",
    "ILCTuner",
    "Tuner",
    "TuningResult",
    "norm_optimal_update",
    "secant_update",
]
