"""Reinforcement-learning baseline: a stable-baselines3 policy that maps (e, current weights) to the next weights.

An RL episode is a tuning session: ``reset`` runs the initial repetition (identity weights),
then each step runs one repetition with the weights the policy outputs, until the env ends the
episode: all targets met (``terminated``, under ``nominal`` only) or ``episode_length``
repetitions (``truncated``; 10 under ``nominal``, 20 under the changing scenarios).

* :mod:`agents.rl.session`: :class:`TuningSessionWrapper`, the MDP the policy sees (observation:
  squashed e and the weights just used, never the hidden plant conditions; action: the next
  weights, ``tied`` or ``diag``; reward ``-log1p(cost)`` or, ``reward="worst"``, the margin of the
  worst error; every session from the env's initial weights or given ones), and :class:`TrainingSeeds`,
  the env seeds of the training episodes.
* :mod:`agents.rl.config`: :class:`RLConfig`;
* :mod:`agents.rl.tuner`: :class:`RLTuner` (``learn`` trains on any scenario,
  e.g. ``scenario="random"`` for domain randomisation, with every episode reset from an explicit
  set of training seeds; ``run`` applies the policy through the shared loop and refuses the
  training seeds, also for a model loaded from disk), :func:`evaluate_policy`.
* :mod:`agents.rl.record`: what a saved policy was trained for (the env id, the task, its spaces, the
  scenario), saved with it, and the check that refuses it on an env it does not fit.
* :mod:`agents.rl.checkpoint`: checkpoints of a training run (model, replay buffer, random-number
  states, SB3's counters and last observation, the env's snapshot, the evaluations so far) that a
  killed run resumes from.

Every repetition during training and evaluation, resets included, is an evaluation of the
tuner (purpose ``"initial"`` for resets, ``"rl"`` for steps); the training budget is a number of
evaluations. SAC is the default algorithm; TD3 and PPO are selectable. Requires
stable-baselines3 and torch (``pip install -e '.[rl]'``), imported lazily.
"""

from agents.rl.checkpoint import CheckpointMismatch, CheckpointStore
from agents.rl.config import ALGORITHMS, RLConfig
from agents.rl.session import (
    TrainingSeeds,
    TuningSessionWrapper,
    expand_action,
    policy_observation,
    reduce_action,
    session_reward,
    squash_errors,
)
from agents.rl.tuner import METADATA_KEY, RLTuner, evaluate_policy, read_model_metadata

__all__ = [
    "ALGORITHMS",
    "METADATA_KEY",
    "CheckpointMismatch",
    "CheckpointStore",
    "RLConfig",
    "RLTuner",
    "TrainingSeeds",
    "TuningSessionWrapper",
    "evaluate_policy",
    "expand_action",
    "policy_observation",
    "read_model_metadata",
    "reduce_action",
    "session_reward",
    "squash_errors",
]
