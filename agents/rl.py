"""Reinforcement-learning baseline: a stable-baselines3 policy that maps (e, current weights) to the next weights.

An RL episode is a tuning session: ``reset`` runs the initial repetition (identity weights),
then each step runs one repetition with the weights the policy outputs, until all targets are
met (``terminated``) or ``l_max`` repetitions (the env's ``episode_length``: ``truncated``). The plain env stays as
it is; :class:`TuningSessionWrapper` adapts it:

* **Observation** (``4 + n_a``): ``sign(e) * log1p(|e|)`` (the errors span ``-1 .. 1e4``; the
  squashing keeps the network inputs O(1) and preserves the sign, i.e. whether a target is met)
  concatenated with the normalised action of the weights just used.
* **Action**: the next weights as a normalised action. ``param="tied"`` (default): 2 numbers,
  one shared by all of ``diag Q``, one by all of ``diag R``; ``param="diag"``: the 9 actions.
* **Reward**: ``-log1p(cost)`` with ``cost = -reward`` of the env (a monotone squashing of the
  same objective; the raw cost spans four decades). Every repetition costs at least
  ``log(2)`` (the saturation error is -1 when nothing saturates), so a policy that meets the
  targets in fewer repetitions earns more.

Every repetition during training and evaluation, resets included, is an evaluation of the
tuner (purpose ``"initial"`` for resets, ``"rl"`` for steps); the training budget is a number of
evaluations. SAC is the default algorithm; TD3 and PPO are selectable. Requires
stable-baselines3 and torch (``pip install -e '.[rl]'``), imported lazily.
"""

from __future__ import annotations

import logging
import math
import numbers
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from agents.base import Callback, EvaluationRecorder, Tuner, TuningResult, env_timing, jsonable
from winding_env.envs import weights as wmap

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)

ALGORITHMS = ("sac", "td3", "ppo")


def _require_sb3() -> Any:
    try:
        import stable_baselines3
    except ImportError as exc:  # pragma: no cover - depends on the installation
        raise ImportError(
            "the RL tuner needs stable-baselines3 and torch: pip install -e '.[rl]' "
            "(torch==2.13.0 CPU build, then stable-baselines3)"
        ) from exc
    return stable_baselines3


def squash_errors(e: Any) -> NDArray[np.float32]:
    """``sign(e) * log1p(|e|)`` as float32."""
    e = np.asarray(e, dtype=np.float64)
    return (np.sign(e) * np.log1p(np.abs(e))).astype(np.float32)


def expand_action(a: Any, param: str) -> FloatArray:
    """The env's 9-element action of a policy action (``tied``: 2 elements broadcast)."""
    a = np.clip(np.asarray(a, dtype=np.float64).reshape(-1), -1.0, 1.0)
    if param == "diag":
        return a
    return np.concatenate([np.full(wmap.N_Q, a[0]), np.full(wmap.N_R, a[1])])


def reduce_action(a: Any, param: str) -> FloatArray:
    """Inverse of :func:`expand_action` (``tied``: the mean of each group)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1)
    if param == "diag":
        return a
    return np.array([a[: wmap.N_Q].mean(), a[wmap.N_Q :].mean()])


class TuningSessionWrapper(gym.Wrapper[NDArray[np.float32], NDArray[np.float32], NDArray[np.float32], Any]):
    """The tuning-session MDP seen by the policy (see the module docstring).

    Args:
        env: A ``TetraWinding-v0`` env.
        param: ``"tied"`` or ``"diag"``.
        recorder: Where every repetition is recorded (None: a new one, :attr:`recorder`).
    """

    def __init__(self, env: gym.Env[Any, Any], param: str = "tied", recorder: EvaluationRecorder | None = None) -> None:
        super().__init__(env)
        if param not in ("tied", "diag"):
            raise ValueError(f"param must be 'tied' or 'diag', got {param!r}")
        self.param = param
        n_a = wmap.N_WEIGHTS if param == "diag" else 2
        self.action_space = gym.spaces.Box(-1.0, 1.0, (n_a,), np.float32)
        high = np.full(4 + n_a, np.inf, dtype=np.float32)
        self.observation_space = gym.spaces.Box(-high, high, (4 + n_a,), np.float32)
        self.recorder = recorder if recorder is not None else EvaluationRecorder()
        self.last_info: dict[str, Any] = {}

    def _obs(self, e: Any, info: dict[str, Any]) -> NDArray[np.float32]:
        a = wmap.weights_to_action(info["weights"]["Q"], info["weights"]["R"])
        return np.concatenate([squash_errors(e), reduce_action(a, self.param).astype(np.float32)])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """Run the initial repetition (recorded, purpose ``"initial"``)."""
        e, info = self.env.reset(seed=seed, options=options)
        self.recorder.episode += 1
        self.recorder.record("initial", e, None, info, env_timing(self.env))
        self.last_info = info
        return self._obs(e, info), info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Run one repetition with the policy's weights (recorded, purpose ``"rl"``)."""
        e, r_step, terminated, truncated, info = self.env.step(expand_action(action, self.param))  # type: ignore[arg-type]
        reward = float(r_step)
        self.recorder.record("rl", e, reward, info, env_timing(self.env))
        self.last_info = info
        return self._obs(e, info), -float(np.log1p(max(-reward, 0.0))), terminated, truncated, info


@dataclass(frozen=True)
class RLConfig:
    """Hyper-parameters of :class:`RLTuner`.

    Attributes:
        algo: ``"sac"`` (default), ``"td3"`` or ``"ppo"``.
        param: ``"tied"`` (2 actions) or ``"diag"`` (9).
        learning_rate: Optimiser step size.
        learning_starts: Off-policy algorithms: random-action steps before learning.
        batch_size: Minibatch size.
        gamma: Discount per repetition.
        n_steps: PPO rollout length.
        net_arch: Hidden layers of actor and critic.
        gradient_steps: Off-policy algorithms: gradient steps per env step (repetitions are
            expensive, so more than one update per sample is worthwhile).
        device: torch device.
    """

    algo: str = "sac"
    param: str = "tied"
    learning_rate: float = 1e-3
    learning_starts: int = 30
    batch_size: int = 64
    gamma: float = 0.9
    n_steps: int = 32
    net_arch: tuple[int, ...] = (64, 64)
    gradient_steps: int = 4
    device: str = "cpu"

    def __post_init__(self) -> None:
        """Validate the fields.

        Raises:
            ValueError: Naming the field and its accepted values: ``algo`` in :data:`ALGORITHMS`,
                ``param`` ``"tied"``/``"diag"``, ``learning_rate`` in (0, 1], ``gamma`` in [0, 1],
                integers ``learning_starts`` in [0, 10^7], ``batch_size`` in [1, 10^6], ``n_steps``
                in [2, 10^6] (PPO needs more than one sample per rollout), ``gradient_steps`` -1 (as
                many as env steps) or in [1, 1000], ``net_arch`` a sequence of layer widths in
                [1, 4096], ``device`` ``"auto"``, ``"cpu"``, ``"mps"``, ``"cuda"`` or ``"cuda:N"``.
        """
        for name, allowed in (("algo", ALGORITHMS), ("param", ("tied", "diag"))):
            if not isinstance(getattr(self, name), str) or getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")
        for name, lo, hi, lo_open in (("learning_rate", 0.0, 1.0, True), ("gamma", 0.0, 1.0, False)):
            v = getattr(self, name)
            if not (_is_real(v) and (lo < v if lo_open else lo <= v) and v <= hi):
                raise ValueError(f"{name} must be a number in {'(' if lo_open else '['}{lo:g}, {hi:g}], got {v!r}")
        for name, lo, hi in (("learning_starts", 0, 10**7), ("batch_size", 1, 10**6), ("n_steps", 2, 10**6)):
            if not _is_int_in(getattr(self, name), lo, hi):
                raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {getattr(self, name)!r}")
        if not (_is_int_in(self.gradient_steps, -1, -1) or _is_int_in(self.gradient_steps, 1, 1000)):
            raise ValueError(f"gradient_steps must be -1 or an integer in [1, 1000], got {self.gradient_steps!r}")
        arch = self.net_arch
        if isinstance(arch, str | bytes) or not hasattr(arch, "__iter__") or not all(_is_int_in(w, 1, 4096)
                                                                                      for w in arch):
            raise ValueError(f"net_arch must be a sequence of layer widths (integers in [1, 4096]), got {arch!r}")
        if not isinstance(self.device, str) or not re.fullmatch(r"auto|cpu|mps|cuda(:\d+)?", self.device):
            raise ValueError(f"device must be 'auto', 'cpu', 'mps', 'cuda' or 'cuda:N', got {self.device!r}")


def _is_real(value: object) -> bool:
    """A finite real number (numpy scalars included; bools and strings are not)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


def _is_int_in(value: object, lo: int, hi: int) -> bool:
    """An integer (not a bool) in ``[lo, hi]``."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool) and lo <= int(value) <= hi


class _BudgetCallback:
    """Factory of an SB3 callback that stops training at a number of evaluations."""

    @staticmethod
    def make(
        recorder: EvaluationRecorder, budget: int, callback: Callback | None, wrapper: TuningSessionWrapper
    ) -> Any:
        from stable_baselines3.common.callbacks import BaseCallback

        class _Cb(BaseCallback):  # type: ignore[misc]
            def __init__(self) -> None:
                super().__init__()
                self.seen = 0
                self.stopped_by_user = False

            def _on_step(self) -> bool:
                new = recorder.evaluations[self.seen :]
                self.seen = len(recorder.evaluations)
                if callback is not None:
                    for ev in new:
                        if callback(ev, wrapper.last_info) is False:
                            self.stopped_by_user = True
                            return False
                # go on while the next step fits in the budget; the vec env's auto-reset after a
                # final step is recorded too, so a run can end one evaluation past the budget
                return len(recorder.evaluations) + 1 <= budget

        return _Cb()


class RLTuner(Tuner):
    """An SB3 policy as a tuner: :meth:`learn` trains it, :meth:`run` applies it for one session.

    Args:
        config: Hyper-parameters.
        model: A trained SB3 model to apply (e.g. from :meth:`load`); None until :meth:`learn`.
    """

    name = "rl"

    def __init__(self, config: RLConfig | None = None, model: Any = None) -> None:
        super().__init__()
        self.config = config or RLConfig()
        self.model = model
        self._obs: NDArray[np.float32] | None = None
        self._done = False
        self._n_steps = 0
        self._max_steps = 10

    # ------------------------------------------------------------------ training
    def _algo_class(self) -> Any:
        sb3 = _require_sb3()
        return {"sac": sb3.SAC, "td3": sb3.TD3, "ppo": sb3.PPO}[self.config.algo]

    def learn(self, env: gym.Env[Any, Any], budget: int, seed: int | None = None,
              callback: Callback | None = None) -> TuningResult:
        """Train a fresh policy for ``budget`` evaluations (repetitions, resets included).

        Training stops at the first step after which one more step would exceed the budget; when
        that step ended an episode, the vec env's automatic reset has already run one more
        (recorded) repetition, so the record can hold ``budget + 1`` evaluations.

        Returns:
            The training record (every repetition) as a :class:`TuningResult`.
        """
        import time

        if not _is_int_in(budget, 1, 10**7):
            raise ValueError(f"budget must be an integer in [1, 10000000], got {budget!r}")
        _require_sb3()
        c = self.config
        t0 = time.perf_counter()
        wrapper = TuningSessionWrapper(env, param=c.param)
        cls = self._algo_class()
        kwargs: dict[str, Any] = {
            "learning_rate": c.learning_rate, "gamma": c.gamma, "batch_size": c.batch_size,
            "policy_kwargs": {"net_arch": list(c.net_arch)}, "seed": seed, "device": c.device, "verbose": 0,
        }
        if c.algo == "ppo":
            kwargs["n_steps"] = c.n_steps
            kwargs["batch_size"] = min(c.batch_size, c.n_steps)
        else:
            kwargs["learning_starts"] = c.learning_starts
            kwargs["gradient_steps"] = c.gradient_steps
            kwargs["train_freq"] = 1
        self.model = cls("MlpPolicy", wrapper, **kwargs)
        # SB3 resets the vec env itself at the start of learn() (seeded with ``seed``): that
        # initial repetition and every later auto-reset are recorded by the wrapper.
        cb = _BudgetCallback.make(wrapper.recorder, budget, callback, wrapper)
        self.model.learn(total_timesteps=max(budget, 1), callback=cb)
        evs = tuple(wrapper.recorder.evaluations)
        conv = next((ev.index for ev in evs if ev.targets_met), None)
        best = self.best(evs)
        return TuningResult(
            agent=self.name, seed=seed, evaluations=evs, converged_at_evaluation=conv, best=best,
            final_weights=best.weights if best else evs[-1].weights,
            stopped_by="callback" if cb.stopped_by_user else "budget", wall_time_s=time.perf_counter() - t0,
            config=self.config_dict(), summary={"phase": "training", "algo": c.algo},
        )

    def save(self, path: str | Path) -> Path:
        """Save the SB3 model (``.zip``)."""
        if self.model is None:
            raise RuntimeError("no model to save: call learn() first")
        p = Path(path)
        self.model.save(p)
        return p if p.suffix == ".zip" else p.with_suffix(".zip")

    @classmethod
    def load(cls, path: str | Path, config: RLConfig | None = None) -> RLTuner:
        """A tuner applying a saved model (the algorithm of ``config``, default SAC)."""
        tuner = cls(config)
        tuner.model = tuner._algo_class().load(str(path), device=tuner.config.device)
        return tuner

    # ------------------------------------------------------------------ applying the policy
    def setup(self, env: gym.Env[Any, Any], seed: int | None) -> None:
        """Start a session; needs a trained model."""
        if self.model is None:
            raise RuntimeError("RLTuner.run needs a trained model: call learn() or load() first")
        self._obs, self._done, self._n_steps = None, False, 0
        spec = getattr(env, "spec", None)
        length = getattr(env.unwrapped, "episode_length", None)
        if spec is not None and spec.max_episode_steps:
            self._max_steps = int(spec.max_episode_steps)
        else:
            self._max_steps = int(length) if length else 10

    @property
    def done(self) -> bool:
        """Targets met, or ``l_max`` repetitions in the session."""
        return self._done

    def ask(self) -> FloatArray:
        """The policy's (deterministic) next weights."""
        assert self._obs is not None
        self.purpose = "rl"
        a, _ = self.model.predict(self._obs, deterministic=True)
        return expand_action(a, self.config.param)

    def tell(self, action: FloatArray, obs: FloatArray, reward: float, info: dict[str, Any]) -> None:
        """Build the policy's next observation; stop on targets met or ``l_max``."""
        a = wmap.weights_to_action(info["weights"]["Q"], info["weights"]["R"])
        self._obs = np.concatenate([squash_errors(obs), reduce_action(a, self.config.param).astype(np.float32)])
        if self.purpose != "initial":
            self._n_steps += 1
        self._done = bool(info["targets_met"]) or self._n_steps >= self._max_steps

    def summary(self) -> dict[str, Any]:
        """The number of policy repetitions of the session."""
        return {"policy_repetitions": self._n_steps}


def evaluate_policy(tuner: RLTuner, env: gym.Env[Any, Any], seeds: list[int]) -> dict[str, Any]:
    """Apply the policy from the initial weights once per seed.

    Returns:
        ``{"sessions": [...], "repetitions_to_targets": [...], "evaluations": [...]}`` where
        ``repetitions_to_targets`` is, per seed, the number of policy repetitions after the
        initial one until all targets were met (0: the initial one met them; None: not within
        ``l_max``). With ``joint_noise_std = 0`` the env is deterministic and all seeds agree.
    """
    sessions = []
    for s in seeds:
        res = tuner.run(env, seed=s)
        first = next((ev.index for ev in res.evaluations if ev.targets_met), None)
        sessions.append({
            "seed": s,
            "repetitions_to_targets": None if first is None else first - 1,
            "n_evaluations": len(res.evaluations),
            "final_e": res.evaluations[-1].e,
            "final_weights": res.evaluations[-1].weights,
            "evaluations": [ev.to_dict() for ev in res.evaluations],
        })
    return jsonable({
        "seeds": seeds,
        "repetitions_to_targets": [s["repetitions_to_targets"] for s in sessions],
        "sessions": sessions,
    })
