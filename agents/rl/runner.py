"""An RL tuning run as ``tune --agent rl`` makes it: train (or load) a policy, evaluate it on held-out seeds,
and assemble one :class:`~agents.base.TuningResult` of every repetition.

The training can checkpoint itself and resume from its last checkpoint (:mod:`agents.rl.checkpoint`);
the held-out evaluation sessions follow the training's evaluations in the result (episode numbers from
10 000 on), with one index sequence over both.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym

from agents.base import Callback, Evaluation, TuningResult
from agents.rl.checkpoint import CheckpointMismatch, peek
from agents.rl.config import RLConfig
from agents.rl.tuner import RLTuner, evaluate_policy

logger = logging.getLogger(__name__)

#: The default training budget, evaluations.
DEFAULT_BUDGET = 300
#: Episode number of the first held-out evaluation session in the result.
EVALUATION_EPISODE = 10_000

#: ``(total, label) -> (callback per evaluation, close)``: a progress display of the training.
Progress = Callable[[int | None, str], tuple[Callback, Callable[[], object]]]


def _resume_message(out: Path) -> str:
    """What a resume of the run in ``out`` will do (refused when nothing there is an RL training run)."""
    info = peek(out)
    if info is None and not (out / "rl_checkpoints" / "evaluations.jsonl").is_file():
        raise ValueError(f"--resume {out}: no RL training run there (no rl_checkpoints/)")
    if info is None:
        return (f"resume: the run in {out} was interrupted before its first checkpoint; training starts "
                "from the beginning")
    if info["finished"]:
        return (f"resume: the training in {out} had finished ({info['n_evaluations']} evaluations); "
                "evaluating its policy again")
    again = max(info["logged"] - info["n_evaluations"], 0)
    return (f"resume: continuing from the checkpoint at step {info['timesteps']} "
            f"({info['n_evaluations']} evaluations); the {again} evaluation(s) the interrupted run "
            "made after it are run again")


def run_rl(
    env: gym.Env[Any, Any],
    config: RLConfig,
    out: Path,
    *,
    seed: int = 0,
    budget: int | None = None,
    scenario: str = "nominal",
    env_kwargs: dict[str, Any] | None = None,
    train_seeds: Sequence[int] = tuple(range(1000, 1100)),
    eval_seeds: Sequence[int] = (0, 1, 2),
    checkpoint_every: int = 50,
    resume: bool = False,
    force: bool = False,
    model: Path | None = None,
    progress: Progress | None = None,
    notify: Callable[[str], object] = logger.info,
    env_id: str = "TetraWinding-v0",
) -> TuningResult:
    """Train an RL tuner (or load ``model``), evaluate its policy, and return every repetition as one result.

    Args:
        env: The nominal env of the run; under another ``scenario`` the run builds its own from ``env_kwargs``.
        config: The tuner's configuration.
        out: The run directory: ``model.zip`` and, with ``checkpoint_every > 0``, ``rl_checkpoints/``.
        seed: Seed of the tuner.
        budget: Training evaluations (None: :data:`DEFAULT_BUDGET`).
        scenario: A preset of :data:`winding_env.scenarios.PRESETS` for training and evaluation.
        env_kwargs: ``layers``, ``edges``, ``joint_noise_std`` of that env.
        train_seeds: Env seeds of the training episodes.
        eval_seeds: Held-out seeds of the policy evaluation (a training seed is refused).
        checkpoint_every: Checkpoint the training every this many env steps (0: never).
        resume: Continue the training from the last checkpoint in ``out``.
        force: Start over in a directory that holds another run's checkpoints (kept aside).
        model: Skip the training: evaluate this saved model.
        progress: Shows the training's progress.
        notify: Receives what a resume does, one message at a time (default: logged).
        env_id: The registered env of the run's own env (another ``scenario``): that of ``env``.

    Raises:
        ValueError: An evaluation seed that is a training seed, ``resume`` where no training ran, or a
            checkpoint of another configuration.
    """
    own_env = None
    if scenario != "nominal":  # the RL run's own env (the caller's is nominal)
        kw = dict(env_kwargs or {})
        noise = {"joint_noise_std": kw["joint_noise_std"]} if kw.get("joint_noise_std") else {}
        env = own_env = gym.make(env_id, layers=kw.get("layers"), edges=kw.get("edges"),
                                 scenario=scenario, **noise)
    extra: dict[str, Any] = {"scenario": scenario}
    try:
        if model is not None:
            tuner = RLTuner.load(model, config)
            train = None
        else:
            tuner = RLTuner(config)
            n = budget or DEFAULT_BUDGET
            seeds = list(train_seeds)
            overlap = sorted(set(eval_seeds) & set(seeds))
            if overlap:
                raise ValueError(f"evaluation seed(s) {overlap} are training seeds: choose held-out --eval-seeds")
            ckpt_dir = out if checkpoint_every > 0 else None
            if resume:
                notify(_resume_message(out))
            callback, close = progress(n, f"RL ({config.algo}) training") if progress else (None, lambda: None)
            try:
                train = tuner.learn(env, budget=n, seed=seed, callback=callback, train_seeds=seeds,
                                    checkpoint_dir=ckpt_dir, checkpoint_every=checkpoint_every or 1,
                                    resume=resume, overwrite=force)
            except CheckpointMismatch as exc:
                raise ValueError(f"{exc} (--resume {out} continues it, --force starts over and keeps it aside)"
                                 ) from exc
            finally:
                close()
            if tuner.resumed is not None and not tuner.resumed["finished"]:
                r = tuner.resumed["rerun"]
                notify(f"resumed at step {tuner.resumed['timesteps']}: {r['compared']} evaluation(s) run again, "
                       f"{r['identical']} identical to the interrupted run's")
            if ckpt_dir is not None:
                extra["checkpoints"] = str(ckpt_dir / "rl_checkpoints")
            if tuner.resumed is not None:
                extra["resumed"] = tuner.resumed
            extra["model_path"] = str(tuner.save(out / "model.zip"))
        ev = evaluate_policy(tuner, env, list(eval_seeds))
    finally:
        if own_env is not None:
            own_env.close()
    return assemble_result(tuner, train, ev, seed, extra)


def assemble_result(tuner: RLTuner, train: TuningResult | None, ev: dict[str, Any], seed: int,
                    extra: dict[str, Any]) -> TuningResult:
    """One result of a training run (``train``, None for a loaded model) and its policy evaluation ``ev``.

    The training's evaluations come first, then the evaluation sessions' (re-indexed, episodes from
    :data:`EVALUATION_EPISODE` on); ``summary`` holds ``extra``, the training seeds and the evaluation
    (without its per-repetition records, which are in ``evaluations``).
    """
    extra = {**extra, "train_seeds": list(tuner.train_seeds)}
    extra["policy_evaluation"] = {k: v for k, v in ev.items() if k != "sessions"}
    extra["policy_evaluation"]["sessions"] = [
        {k: v for k, v in s.items() if k != "evaluations"} for s in ev["sessions"]
    ]
    evs: list[Evaluation] = list(train.evaluations) if train is not None else []
    for s, sess in enumerate(ev["sessions"]):
        for d in sess["evaluations"]:
            e = Evaluation.from_dict(d)
            evs.append(Evaluation(**{**e.__dict__, "index": len(evs) + 1, "episode": EVALUATION_EPISODE + s}))
    best = tuner.best(evs)
    return TuningResult(
        agent="rl", seed=seed, evaluations=tuple(evs),
        converged_at_evaluation=next((e.index for e in evs if e.targets_met), None), best=best,
        final_weights=ev["sessions"][-1]["final_weights"] if ev["sessions"] else (best.weights if best else {}),
        stopped_by=train.stopped_by if train is not None else "done",
        wall_time_s=(train.wall_time_s if train is not None else 0.0),
        config=tuner.config_dict(),
        summary={"n_training_evaluations": 0 if train is None else len(train.evaluations), **extra},
    )
