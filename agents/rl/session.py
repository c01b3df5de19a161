"""The tuning-session MDP the policy sees, and the seeds of its training episodes.

:class:`TuningSessionWrapper` adapts a ``TetraWinding-v0`` or ``-v1`` env (which stays as it is):

* **Observation** (``n_e + n_a``; ``n_e`` = 4 on v0, 6 on v1): ``sign(e) * log1p(|e|)`` (the
  errors span ``-1 .. 1e4``; the squashing keeps the network inputs O(1) and preserves the sign,
  i.e. whether a target is met) concatenated with the normalised action of the weights just used
  (reduced as the action is). Nothing else: the hidden plant conditions in ``info["conditions"]``
  never reach the policy.
* **Action**: the next weights as a normalised action. ``param="tied"`` (default): 2 numbers,
  one shared by all of ``diag Q``, one by all of ``diag R`` (on v1 the pose weights are held at
  the env's initial pose); ``param="diag"``: every element of the env's action (9 on v0, 11 on v1).
* **Reward** (:func:`session_reward`): ``"cost"``, ``-log1p(cost)`` with ``cost = -reward`` of the
  env (a monotone squashing of the same objective; the raw cost spans four decades), or ``"worst"``,
  ``-g(max_i e_i)`` with ``g(v) = sign(v) log1p(|v|)``: positive exactly when the repetition meets
  every target, higher with more margin on the worst one (a repetition that misses the spec with
  every ``e_i <= 0``, a collision on v1, counts as ``max_i e_i = 1``).
* **First repetition**: every ``reset`` runs the env's initial weights, or ``reset_options``
  (e.g. the nominal-best weights: :attr:`RLConfig.initial_weights`).
* **Seeds**: with a :class:`TrainingSeeds`, every ``reset`` (whatever seed its caller passes)
  seeds the env with the next training seed, so that every training episode is reproducible and
  no evaluation seed is ever seen in training.

Every repetition it runs (``reset`` included) is recorded in its :class:`EvaluationRecorder`.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from agents.base import EvaluationRecorder, action_of, env_timing
from agents.space import action_map_of, initial_weights_of
from winding_env.envs import weights as wmap

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)

#: Largest seed accepted (numpy's legacy global generator, which SB3 seeds, takes 32-bit seeds).
MAX_SEED = 2**32 - 1


def squash_errors(e: Any) -> NDArray[np.float32]:
    """``sign(e) * log1p(|e|)`` as float32."""
    e = np.asarray(e, dtype=np.float64)
    return (np.sign(e) * np.log1p(np.abs(e))).astype(np.float32)


def session_reward(e: Any, env_reward: float, met: bool, kind: str = "cost") -> float:
    """The policy's reward of a repetition (module docstring): ``kind`` ``"cost"`` or ``"worst"``."""
    if kind == "cost":
        return -float(np.log1p(max(-float(env_reward), 0.0)))
    if kind != "worst":
        raise ValueError(f"reward must be 'cost' or 'worst', got {kind!r}")
    worst = float(np.max(np.asarray(e, dtype=np.float64)))
    if not met and worst <= 0.0:  # out of spec with no error past its target: a collision
        worst = 1.0
    return -float(np.sign(worst) * np.log1p(abs(worst)))


def expand_action(a: Any, param: str, pose: Any = None) -> FloatArray:
    """The env's action of a policy action (``tied``: 2 elements broadcast to 9, followed by ``pose``,
    the held pose weights' 2 action elements, if given: v1's 11)."""
    a = np.clip(np.asarray(a, dtype=np.float64).reshape(-1), -1.0, 1.0)
    if param == "diag":
        return a
    qr = np.concatenate([np.full(wmap.N_Q, a[0]), np.full(wmap.N_R, a[1])])
    return qr if pose is None else np.concatenate([qr, np.asarray(pose, dtype=np.float64).reshape(-1)])


def reduce_action(a: Any, param: str) -> FloatArray:
    """Inverse of :func:`expand_action` (``tied``: the mean of each group; the pose part is dropped)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1)
    if param == "diag":
        return a
    return np.array([a[: wmap.N_Q].mean(), a[wmap.N_Q : wmap.N_WEIGHTS].mean()])


def policy_observation(e: Any, weights: dict[str, Any], param: str) -> NDArray[np.float32]:
    """The policy's observation: squashed errors and the normalised (reduced) action of ``weights``."""
    a = action_of(weights)
    return np.concatenate([squash_errors(e), reduce_action(a, param).astype(np.float32)])


def held_pose_action(env: gym.Env[Any, Any], pose: Any = None) -> FloatArray | None:
    """The 2 action elements of ``pose`` (None: the env's initial pose weights) on v1, None on an env without
    pose weights (v0)."""
    amap = action_map_of(env)
    initial = initial_weights_of(env)
    if not amap.pose or initial is None or "pose" not in initial:
        return None
    weights = dict(initial) if pose is None else {**initial, "pose": list(pose)}
    return amap.to_action(weights)[wmap.N_WEIGHTS:]


def check_seed(seed: Any, name: str) -> int:
    """``seed`` as an int in ``[0, 2**32 - 1]``, else a ``ValueError`` naming ``name``."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or not 0 <= int(seed) <= MAX_SEED:
        raise ValueError(f"{name} must be an integer in [0, {MAX_SEED}], got {seed!r}")
    return int(seed)


@dataclass(frozen=True)
class TrainingSeeds:
    """The env seeds of the training episodes: a shuffled pass over ``seeds``, then another, ...

    Episode ``k`` (0-based) is reset with ``seeds[order_p[k % n]]``, ``p = k // n`` and
    ``order_p`` a permutation drawn from ``numpy.random.default_rng([shuffle_seed, p])``: every
    seed is used once per pass, in an order that depends only on ``shuffle_seed`` (so a resumed
    run reproduces it from the episode index alone).

    Attributes:
        seeds: The training seeds (distinct, each in ``[0, 2**32 - 1]``).
        shuffle_seed: Seed of the order (the training run's seed).
    """

    seeds: tuple[int, ...]
    shuffle_seed: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.seeds, tuple) or not self.seeds:
            raise ValueError(f"seeds must be a non-empty tuple of integers, got {self.seeds!r}")
        for s in self.seeds:
            check_seed(s, "every training seed")
        if len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"training seeds must be distinct, got {list(self.seeds)}")
        check_seed(self.shuffle_seed, "shuffle_seed")

    @classmethod
    def of(cls, seeds: Iterable[int], shuffle_seed: int = 0) -> TrainingSeeds:
        """From any iterable of seeds (a list, a ``range``)."""
        try:
            values = tuple(int(check_seed(s, "every training seed")) for s in seeds)
        except TypeError as exc:
            raise ValueError(f"train_seeds must be an iterable of integers, got {seeds!r}") from exc
        return cls(values, shuffle_seed)

    def __call__(self, episode: int) -> int:
        """The seed of training episode ``episode`` (0-based)."""
        n = len(self.seeds)
        p, k = divmod(int(episode), n)
        order = np.random.default_rng([self.shuffle_seed, p]).permutation(n)
        return self.seeds[int(order[k])]


class TuningSessionWrapper(gym.Wrapper[NDArray[np.float32], NDArray[np.float32], NDArray[np.float32], Any]):
    """The tuning-session MDP seen by the policy (see the module docstring).

    Args:
        env: A ``TetraWinding-v0`` or ``-v1`` env.
        param: ``"tied"`` or ``"diag"``.
        recorder: Where every repetition is recorded (None: a new one, :attr:`recorder`).
        seeds: If given, the seed of every reset (episode ``recorder.episode + 1``), overriding
            the seed the caller passes; None: the caller's seed is used.
        reward: ``"cost"`` or ``"worst"`` (:func:`session_reward`).
        reset_options: The weights of every reset's repetition (merged under the caller's options);
            None: the env's initial weights.
    """

    def __init__(self, env: gym.Env[Any, Any], param: str = "tied", recorder: EvaluationRecorder | None = None,
                 seeds: TrainingSeeds | None = None, reward: str = "cost",
                 reset_options: dict[str, Any] | None = None) -> None:
        super().__init__(env)
        if param not in ("tied", "diag"):
            raise ValueError(f"param must be 'tied' or 'diag', got {param!r}")
        session_reward(np.zeros(1), 0.0, True, reward)  # validates
        self.param = param
        self.reward_kind = reward
        n_a = action_map_of(env).n if param == "diag" else 2
        shape = getattr(env.observation_space, "shape", None)
        n_e = int(shape[0]) if shape else 4
        self.reset_options = {k: list(v) for k, v in (reset_options or {}).items()}
        self.pose_action = None if param == "diag" else held_pose_action(env, self.reset_options.get("pose"))
        self.action_space = gym.spaces.Box(-1.0, 1.0, (n_a,), np.float32)
        high = np.full(n_e + n_a, np.inf, dtype=np.float32)
        self.observation_space = gym.spaces.Box(-high, high, (n_e + n_a,), np.float32)
        self.recorder = recorder if recorder is not None else EvaluationRecorder()
        self.seeds = seeds
        self.last_info: dict[str, Any] = {}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """Run the initial repetition (recorded, purpose ``"initial"``)."""
        if self.seeds is not None:
            seed = self.seeds(self.recorder.episode + 1)
        if self.reset_options and not (options and "snapshot" in options):
            options = {**self.reset_options, **(options or {})}
        e, info = self.env.reset(seed=seed, options=options)
        self.recorder.episode += 1
        self.recorder.record("initial", e, None, info, env_timing(self.env))
        self.last_info = info
        return policy_observation(e, info["weights"], self.param), info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Run one repetition with the policy's weights (recorded, purpose ``"rl"``)."""
        e, r_step, terminated, truncated, info = self.env.step(expand_action(action, self.param, self.pose_action))  # type: ignore[arg-type]
        reward = float(r_step)
        self.recorder.record("rl", e, reward, info, env_timing(self.env))
        self.last_info = info
        return (policy_observation(e, info["weights"], self.param),
                session_reward(e, reward, bool(info["targets_met"]), self.reward_kind), terminated, truncated, info)
