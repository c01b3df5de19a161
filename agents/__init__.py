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

The package keeps one room per concern; the tuner API sits at its top (:mod:`agents.base`,
:mod:`agents.records`, :mod:`agents.space`) beside the fixed-weights baselines (:mod:`agents.fixed`):

* :mod:`agents.ilc` — the paper's norm-optimal iterative law (eq:ilc:closedform): config, the law's
  pure functions, the safe monitoring law, the tuner;
* :mod:`agents.bo` — Bayesian optimisation: the paper's Controller 1 on scikit-optimize, and the
  adaptive tuners on BoTorch for a changing plant (:mod:`agents.bo.adaptive`, the ``safebo`` extra);
* :mod:`agents.rl` — an RL baseline (stable-baselines3 SAC / TD3 / PPO) on a tuning-session wrapper;
* :mod:`agents.runs` — run plumbing: resumable logs, run locks, executor jobs and batches, result files;
* :mod:`agents.benchmark` — the held-out benchmark of the tuners under changing conditions;
* :mod:`agents.readings` — readings that are not tuners (the paper's tables, the landscape, the solver
  bench, the soak check, ...);
* :mod:`agents.cli` — the command-line front ends.

The heavy dependencies (scikit-optimize, stable-baselines3, torch) are imported only when a BO or
RL tuner is built.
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
