"""The RL tuner: an SB3 policy trained on tuning sessions (:meth:`RLTuner.learn`) and applied by the shared loop."""

from __future__ import annotations

import json
import logging
import time
import zipfile
from collections.abc import Iterable
from dataclasses import replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from agents.base import Callback, EvaluationRecorder, Tuner, TuningResult, jsonable
from agents.optional import require
from agents.rl.checkpoint import CheckpointStore, capture_rng, restore_model
from agents.rl.config import RLConfig, is_int_in
from agents.rl.record import check_fits, env_record
from agents.rl.session import (
    TrainingSeeds,
    TuningSessionWrapper,
    check_seed,
    expand_action,
    held_pose_action,
    policy_observation,
)

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)

#: Attribute of the SB3 model (saved in the ``data`` entry of its zip) with the tuner's record:
#: its configuration, the training seed and the training seeds, the number of training repetitions,
#: the training's wall time and (format 2 on) the record of its training env
#: (:func:`agents.rl.record.env_record`: the env id, the task, the policy's spaces, the scenario).
METADATA_KEY = "tetrawinding"
#: Version of that record (1: without ``env``, ``training_time_s`` and ``offline_repetitions``).
METADATA_FORMAT = 2


def _require_sb3() -> Any:
    return require("stable_baselines3", "the RL tuner needs stable-baselines3 and torch: pip install -e '.[rl]' "
                                        "(torch==2.13.0 CPU build, then stable-baselines3)")


def _silent_logger() -> Any:
    """An SB3 logger that writes nothing anywhere.

    Without a logger of its own, every ``model.learn`` configures SB3's default one, which creates a folder
    ``SB3-<date and time>`` under the system's temporary directory even at ``verbose=0`` (and leaves it there).
    The tuner reports training through its own record, so SB3's logger gets no output format and no folder.
    """
    from stable_baselines3.common.logger import Logger

    return Logger(folder=None, output_formats=[])


def read_model_metadata(path: str | Path) -> dict[str, Any] | None:
    """The tuner's record saved with an SB3 model (:data:`METADATA_KEY`), None for a model saved without one."""
    p = Path(path)
    if not p.is_file() and p.with_suffix(".zip").is_file():
        p = p.with_suffix(".zip")
    with zipfile.ZipFile(p) as archive:
        data = json.loads(archive.read("data").decode())
    meta = data.get(METADATA_KEY)
    return meta if isinstance(meta, dict) else None


def _seeds_text(seeds: tuple[int, ...]) -> str:
    s = sorted(seeds)
    if len(s) > 1 and s == list(range(s[0], s[-1] + 1)):
        return f"{s[0]}..{s[-1]}"
    return ", ".join(map(str, s[:8])) + (f", ... ({len(s)} seeds)" if len(s) > 8 else "")


class _TrainingCallback:
    """Factory of the SB3 callback that reports new evaluations and stops training at the budget."""

    @staticmethod
    def make(recorder: EvaluationRecorder, budget: int, callback: Callback | None, wrapper: TuningSessionWrapper,
             log: Any, seen: int) -> Any:
        from stable_baselines3.common.callbacks import BaseCallback

        class _Cb(BaseCallback):  # type: ignore[misc]
            def __init__(self) -> None:
                super().__init__()
                self.seen = seen
                self.stopped_by_user = False
                self.stop = False

            def _on_step(self) -> bool:
                new = recorder.evaluations[self.seen :]
                self.seen = len(recorder.evaluations)
                for ev in new:
                    if log is not None:
                        log(ev)
                    if callback is not None and callback(ev, wrapper.last_info) is False:
                        self.stopped_by_user = True
                if self.stopped_by_user:
                    self.stop = True
                    return False
                # go on while the next step fits in the budget; the vec env's auto-reset after a
                # final step is recorded too, so a run can end one evaluation past the budget
                self.stop = len(recorder.evaluations) + 1 > budget
                return not self.stop

        return _Cb()


class RLTuner(Tuner):
    """An SB3 policy as a tuner: :meth:`learn` trains it, :meth:`run` applies it for one session.

    Args:
        config: Hyper-parameters.
        model: A trained SB3 model to apply (e.g. from :meth:`load`); None until :meth:`learn`.
        train_seeds: The env seeds the model was trained on (refused by :meth:`run`); set by
            :meth:`learn` and :meth:`load`.
    """

    name = "rl"

    def __init__(self, config: RLConfig | None = None, model: Any = None, train_seeds: Iterable[int] = ()) -> None:
        super().__init__()
        self.config = config or RLConfig()
        self.model = model
        self.train_seeds: tuple[int, ...] = tuple(int(s) for s in train_seeds)
        self.train_seed: int | None = None
        #: After a resumed :meth:`learn`: where it resumed and how the evaluations run again compared.
        self.resumed: dict[str, Any] | None = None
        #: The record saved with the model (:meth:`load`; after :meth:`learn`, what :meth:`save` writes), or None.
        self.metadata: dict[str, Any] | None = None
        #: Repetitions of offline work besides the training that the policy needs (e.g. the sweep its
        #: :attr:`RLConfig.initial_weights` came from): saved with the model, counted in ``offline_repetitions``.
        self.extra_offline_repetitions = 0
        self._trained_on: dict[str, Any] | None = None
        self._training_time_s: float | None = None
        self._pose_action: FloatArray | None = None
        self._obs: NDArray[np.float32] | None = None
        self._done = False
        self._n_steps = 0
        self._max_steps = 10

    # ------------------------------------------------------------------ training
    def _algo_class(self) -> Any:
        sb3 = _require_sb3()
        if self.config.torch_threads:
            import torch

            torch.set_num_threads(self.config.torch_threads)
        return {"sac": sb3.SAC, "td3": sb3.TD3, "ppo": sb3.PPO}[self.config.algo]

    def _sb3_kwargs(self, seed: int) -> dict[str, Any]:
        c = self.config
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
            kwargs["buffer_size"] = c.buffer_size
        return kwargs

    def _chunk(self, checkpoint_every: int) -> int:
        """SB3 steps between checkpoints (PPO: whole rollouts, the only points it can resume from)."""
        if isinstance(checkpoint_every, bool) or not isinstance(checkpoint_every, int) or checkpoint_every < 1:
            raise ValueError(f"checkpoint_every must be a positive integer (env steps), got {checkpoint_every!r}")
        if self.config.algo != "ppo":
            return checkpoint_every
        n = self.config.n_steps
        if checkpoint_every < n:
            raise ValueError(f"checkpoint_every must be >= n_steps ({n}) for PPO, which can resume only between "
                             f"rollouts; got {checkpoint_every}")
        return checkpoint_every // n * n

    def _fingerprint(self, env: gym.Env[Any, Any], budget: int, seed: int, train_seeds: TrainingSeeds | None
                     ) -> dict[str, Any]:
        spec = getattr(env, "spec", None)
        cfg = {k: v for k, v in self.config_dict().items() if k != "stop_on_targets"}  # applying, not training
        return jsonable({
            "agent": self.name, "config": cfg, "seed": seed, "budget": budget,
            "train_seeds": None if train_seeds is None else list(train_seeds.seeds),
            "env": {"id": getattr(spec, "id", type(env.unwrapped).__name__),
                    "kwargs": None if spec is None else {k: repr(v) if not isinstance(v, int | float | str | bool
                                                                                          | None) else v
                                                         for k, v in sorted(spec.kwargs.items())}},
        })

    def _metadata(self, n_evaluations: int) -> dict[str, Any]:
        return jsonable({"format": METADATA_FORMAT, "config": self.config_dict(), "seed": self.train_seed,
                         "train_seeds": list(self.train_seeds), "n_training_evaluations": n_evaluations,
                         "offline_repetitions": n_evaluations + self.extra_offline_repetitions,
                         "training_time_s": self._training_time_s, "env": self._trained_on})

    def _checkpoint_state(self, wrapper: TuningSessionWrapper, elapsed_s: float) -> dict[str, Any]:
        import stable_baselines3
        import torch

        snapshot = wrapper.env.unwrapped.snapshot  # type: ignore[attr-defined]
        return jsonable({
            "timesteps": int(self.model.num_timesteps), "n_evaluations": len(wrapper.recorder.evaluations),
            "episode": wrapper.recorder.episode, "rng": capture_rng(self.model), "env_snapshot": snapshot(),
            "elapsed_s": elapsed_s,
            "versions": {"stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__},
        })

    def learn(self, env: gym.Env[Any, Any], budget: int, seed: int | None = None,
              callback: Callback | None = None, *, train_seeds: Iterable[int] | None = None,
              checkpoint_dir: str | Path | None = None, checkpoint_every: int = 50,
              resume: bool = False, overwrite: bool = False) -> TuningResult:
        """Train a policy for ``budget`` evaluations (repetitions, resets included).

        Training stops at the first step after which one more step would exceed the budget; when
        that step ended an episode, the vec env's automatic reset has already run one more
        (recorded) repetition, so the record can hold ``budget + 1`` evaluations.

        Args:
            env: A ``TetraWinding-v0`` or ``-v1`` env, under any scenario (``scenario="random"``: domain
                randomisation). The policy sees e and the weights only (:class:`TuningSessionWrapper`); every
                session starts from :attr:`RLConfig.initial_weights` (None: the env's initial weights), and the
                policy is rewarded by :attr:`RLConfig.reward`. The saved model records the env
                (:func:`agents.rl.record.env_record`).
            budget: Training evaluations.
            seed: Seed of SB3 (python, numpy, torch, the action space) and of the order of the
                training seeds; None draws one (recorded in :attr:`train_seed`).
            callback: Called after every evaluation (returning False stops training); on resume,
                first for every evaluation restored from the checkpoint (``info["replayed"]`` True).
            train_seeds: The env seeds of the training episodes: every episode (the first and
                every automatic reset) is reset with the next one of a shuffled pass over them
                (:class:`TrainingSeeds`). None: the first reset is seeded with ``seed`` and later
                ones continue the env's generator (the training seeds are then ``(seed,)``). Either
                way the training seeds are recorded (:attr:`train_seeds`, the saved model) and
                :meth:`run` refuses them.
            checkpoint_dir: Run directory to checkpoint into (:mod:`agents.rl.checkpoint`); None: none.
            checkpoint_every: SB3 steps (env steps) between checkpoints (PPO: rounded down to whole
                rollouts of ``n_steps``).
            resume: Continue from the last checkpoint in ``checkpoint_dir`` (a fresh start if it
                holds none; a finished run's training record and final model are returned without
                training). The evaluations the killed run made after that checkpoint are run again.
            overwrite: Not resuming, move an earlier run's checkpoints in ``checkpoint_dir`` aside
                (``rl_checkpoints.<UTC time>``) instead of refusing to start.

        Returns:
            The training record (every repetition) as a :class:`TuningResult`.

        Raises:
            ValueError: On an invalid argument; :class:`~agents.rl.checkpoint.CheckpointMismatch`
                when ``checkpoint_dir`` holds another configuration's checkpoint (``resume``), or
                an earlier run's checkpoints and neither ``resume`` nor ``overwrite`` is set.
        """
        from stable_baselines3.common.vec_env import DummyVecEnv

        if not is_int_in(budget, 1, 10**7):
            raise ValueError(f"budget must be an integer in [1, 10000000], got {budget!r}")

        _require_sb3()
        if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
            raise ValueError(f"budget must be a positive integer (training evaluations), got {budget!r}")
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1)[0])
            logger.info("RL training seed drawn: %d", seed)
        seed = check_seed(seed, "seed")
        seeds = None if train_seeds is None else TrainingSeeds.of(train_seeds, seed)
        c = self.config
        chunk = budget if checkpoint_dir is None else self._chunk(checkpoint_every)
        t0 = time.perf_counter()
        self.train_seed = seed
        self.train_seeds = seeds.seeds if seeds is not None else (seed,)
        self.resumed = None
        initial = dict(c.initial_weights) if c.initial_weights is not None else None
        wrapper = TuningSessionWrapper(env, param=c.param, seeds=seeds, reward=c.reward, reset_options=initial)
        self._trained_on = env_record(env, c.param, initial)
        self._training_time_s = None
        vec = DummyVecEnv([lambda: wrapper])
        cls = self._algo_class()
        store, ckpt, elapsed = None, None, 0.0
        if checkpoint_dir is not None:
            if not callable(getattr(env.unwrapped, "snapshot", None)):
                raise ValueError("checkpoint_dir needs an env with snapshot() (TetraWinding-v0 has one)")
            store = CheckpointStore(checkpoint_dir, self._fingerprint(env, budget, seed, seeds))
            ckpt = store.open(resume, overwrite)
        if ckpt is not None and ckpt.finished:
            self.model = cls.load(str(ckpt.path / "model.zip"), device=c.device)
            self.resumed = {"finished": True, "checkpoint": str(ckpt.path)}
            done = TuningResult.from_dict(ckpt.state["result"])
            self._training_time_s = done.wall_time_s
            setattr(self.model, METADATA_KEY, self._metadata(len(done.evaluations)))
            return done
        if ckpt is not None:
            assert store is not None
            self.model = restore_model(ckpt, cls, vec, c.device)
            wrapper.recorder.evaluations = list(ckpt.evaluations)
            wrapper.recorder.episode = int(ckpt.state["episode"])
            wrapper.env.reset(options={"snapshot": ckpt.state["env_snapshot"]})
            elapsed = float(ckpt.state["elapsed_s"])
            self.resumed = {"finished": False, "checkpoint": str(ckpt.path), "timesteps": ckpt.state["timesteps"],
                            "evaluations": len(ckpt.evaluations), "rerun": store.rerun}
            logger.info("resumed from %s: step %d, %d evaluations; %d evaluations of the killed run are run again",
                        ckpt.path, ckpt.state["timesteps"], len(ckpt.evaluations), store.rerun["logged"])
        else:
            self.model = cls("MlpPolicy", vec, **self._sb3_kwargs(seed))
        restored = list(ckpt.evaluations) if ckpt is not None else []
        cb = _TrainingCallback.make(wrapper.recorder, budget, callback, wrapper,
                                    store.append if store is not None else None, len(restored))
        for ev in restored if callback is not None else []:
            assert callback is not None
            if callback(ev, {**ev.info, "replayed": True}) is False:
                cb.stopped_by_user = cb.stop = True
                break
        fresh = ckpt is None
        self.model.set_logger(_silent_logger())  # (not saved with the model: set on a restored one too)
        while not cb.stop:
            self.model.learn(total_timesteps=chunk, reset_num_timesteps=fresh, callback=cb)
            fresh = False
            if store is not None and not cb.stop:
                self._training_time_s = elapsed + time.perf_counter() - t0
                setattr(self.model, METADATA_KEY, self._metadata(len(wrapper.recorder.evaluations)))
                store.write(self.model, wrapper.recorder.evaluations,
                            self._checkpoint_state(wrapper, elapsed + time.perf_counter() - t0))
        evs = tuple(wrapper.recorder.evaluations)
        self._training_time_s = elapsed + time.perf_counter() - t0
        setattr(self.model, METADATA_KEY, self._metadata(len(evs)))
        conv = next((ev.index for ev in evs if ev.targets_met), None)
        best = self.best(evs)
        summary: dict[str, Any] = {"phase": "training", "algo": c.algo, "train_seeds": list(self.train_seeds),
                                   "timesteps": int(self.model.num_timesteps)}
        if self.resumed is not None:
            summary["resumed"] = dict(self.resumed)
        result = TuningResult(
            agent=self.name, seed=seed, evaluations=evs, converged_at_evaluation=conv, best=best,
            final_weights=best.weights if best else evs[-1].weights,
            stopped_by="callback" if cb.stopped_by_user else "budget",
            wall_time_s=self._training_time_s, config=self.config_dict(), summary=jsonable(summary),
        )
        if store is not None:
            store.write(self.model, list(evs), {"timesteps": int(self.model.num_timesteps),
                                                "n_evaluations": len(evs), "result": result.to_dict()},
                        finished=True)
        return result

    def save(self, path: str | Path) -> Path:
        """Save the SB3 model (``.zip``) with the tuner's record (config, training seeds, training env)."""
        if self.model is None:
            raise RuntimeError("no model to save: call learn() first")
        meta = getattr(self.model, METADATA_KEY, None)
        if not isinstance(meta, dict):
            setattr(self.model, METADATA_KEY, self._metadata(0))
        elif meta.get("format") == METADATA_FORMAT:  # this tuner's training: its extra offline work as set now
            n = int(meta["n_training_evaluations"])
            setattr(self.model, METADATA_KEY, {**meta, "offline_repetitions": n + self.extra_offline_repetitions})
        self.metadata = dict(getattr(self.model, METADATA_KEY))
        p = Path(path)
        self.model.save(p)
        return p if p.suffix == ".zip" else p.with_suffix(".zip")

    @classmethod
    def load(cls, path: str | Path, config: RLConfig | None = None) -> RLTuner:
        """A tuner applying a saved model; it refuses the model's training seeds.

        Args:
            path: The model's ``.zip``.
            config: None: the configuration saved with the model (SAC defaults for a model saved
                without one). Its ``algo`` and ``param`` must be the model's; without
                ``initial_weights`` it takes the model's (the sessions start where training started them).
        """
        meta = read_model_metadata(path)
        saved = RLConfig.from_dict(meta["config"]) if meta is not None else None
        if config is None:
            config = saved or RLConfig()
        elif saved is not None and (saved.algo, saved.param) != (config.algo, config.param):
            raise ValueError(f"the model at {path} is {saved.algo}/{saved.param}, the config asks for "
                             f"{config.algo}/{config.param}")
        elif saved is not None and config.initial_weights is None and saved.initial_weights is not None:
            config = replace(config, initial_weights=saved.initial_weights)  # its sessions start where it learned
        tuner = cls(config, train_seeds=meta["train_seeds"] if meta is not None else ())
        tuner.train_seed = None if meta is None else meta.get("seed")
        tuner.metadata = meta
        if meta is None:
            logger.warning("%s has no record of its training seeds: evaluation seeds cannot be checked", path)
        tuner.model = tuner._algo_class().load(str(path), device=tuner.config.device)
        return tuner

    # ------------------------------------------------------------------ applying the policy
    def check_held_out(self, seeds: Iterable[int | None]) -> None:
        """Raise ``ValueError`` if any of ``seeds`` was a training seed of the model."""
        used = sorted({s for s in seeds if s is not None and int(s) in set(self.train_seeds)})
        if used:
            raise ValueError(f"evaluation seed(s) {used} were used in training (training seeds "
                             f"{_seeds_text(self.train_seeds)}): evaluate the policy on held-out seeds")

    def setup(self, env: gym.Env[Any, Any], seed: int | None) -> None:
        """Start a session; needs a trained model, a seed it was not trained on, and an env it fits: the env id,
        task and spaces of its record (:mod:`agents.rl.record`; a model saved without one: its spaces only)."""
        if self.model is None:
            raise RuntimeError("RLTuner.run needs a trained model: call learn() or load() first")
        self.check_held_out([seed])
        self._check_spaces(env)
        initial = self.config.initial_weights
        record = (self.metadata or {}).get("env")
        if record is not None:
            check_fits(record, env_record(env, self.config.param, initial), "of this tuner")
        pose = None if initial is None else initial.get("pose")
        self._pose_action = None if self.config.param == "diag" else held_pose_action(env, pose)
        self._obs, self._done, self._n_steps = None, False, 0
        spec = getattr(env, "spec", None)
        length = getattr(env.unwrapped, "episode_length", None)
        if spec is not None and spec.max_episode_steps:
            self._max_steps = int(spec.max_episode_steps)
        else:
            self._max_steps = int(length) if length else 10

    def _check_spaces(self, env: gym.Env[Any, Any]) -> None:
        """Refuse a model whose observation or action does not fit ``env`` (e.g. trained on the other version)."""
        n_a = self.action_map.n if self.config.param == "diag" else 2
        shape = getattr(env.observation_space, "shape", None)
        n_obs = (int(shape[0]) if shape else 4) + n_a
        for what, space, n in (("observation", "observation_space", n_obs), ("action", "action_space", n_a)):
            got = getattr(getattr(self.model, space, None), "shape", None)
            if got is not None and tuple(got) != (n,):
                raise ValueError(f"the model's {what} has shape {tuple(got)}, this env's {self.config.param} session "
                                 f"needs ({n},): was the model trained on another env version (--env)?")

    def initial_weights(self) -> dict[str, list[float]] | None:
        """:attr:`RLConfig.initial_weights` (None: the env's initial weights)."""
        w = self.config.initial_weights
        return None if w is None else {k: list(v) for k, v in w.items()}

    @property
    def done(self) -> bool:
        """``l_max`` policy repetitions in the session, or (``stop_on_targets``) the targets met."""
        return self._done

    def ask(self) -> FloatArray:
        """The policy's (deterministic) next weights (``tied`` on v1: the pose held, as in training)."""
        assert self._obs is not None
        self.purpose = "rl"
        a, _ = self.model.predict(self._obs, deterministic=True)
        return expand_action(a, self.config.param, self._pose_action)

    def tell(self, action: FloatArray, obs: FloatArray, reward: float, info: dict[str, Any]) -> None:
        """Build the policy's next observation (e and the weights used); check the stopping rule."""
        self._obs = policy_observation(obs, info["weights"], self.config.param)
        if self.purpose != "initial":
            self._n_steps += 1
        met = self.config.stop_on_targets and bool(info["targets_met"])
        self._done = met or self._n_steps >= self._max_steps

    def summary(self) -> dict[str, Any]:
        """The number of policy repetitions of the session and the training seeds."""
        return {"policy_repetitions": self._n_steps, "n_train_seeds": len(self.train_seeds)}


def evaluate_policy(tuner: RLTuner, env: gym.Env[Any, Any], seeds: list[int]) -> dict[str, Any]:
    """Apply the policy from the initial weights once per seed (held-out seeds only).

    Returns:
        ``{"seeds": [...], "repetitions_to_targets": [...], "sessions": [...]}`` where
        ``repetitions_to_targets`` is, per seed, the number of policy repetitions after the
        initial one until all targets were first met (0: the initial one met them; None: not within
        ``l_max``). Each session runs until the tuner's stopping rule (``stop_on_targets``) or
        ``l_max`` policy repetitions.

    Raises:
        ValueError: If a seed was used in training (checked before any session runs).
    """
    tuner.check_held_out(seeds)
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
