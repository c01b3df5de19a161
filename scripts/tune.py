"""Tune the NMPC weights of TetraWinding-v0 with one tuner and write the results.

Examples:
    python scripts/tune.py --agent ilc --layers 1
    python scripts/tune.py --agent bo --budget 30 --param tied --layers 1 --edges 2
    python scripts/tune.py --agent rl --budget 200 --layers 1 --edges 2
    python scripts/tune.py --agent rl --scenario random --train-seeds 1000-1099 --eval-seeds 0 1 --out runs/rl
    python scripts/tune.py --agent rl --scenario random --train-seeds 1000-1099 --eval-seeds 0 1 --resume runs/rl

Writes ``<out>/result.json`` (keys ``agent``, ``seed``, ``evaluations``,
``converged_at_evaluation``, ``best``, ``wall_time_s``, ...) and ``<out>/evaluations.csv``,
prints the KPIs per repetition and the final weights. Every evaluation of the ILC and BO tuners
is appended to ``<out>/evaluations.jsonl`` (flushed) as it completes: ``--resume <out>`` continues
a killed run, replaying what is logged instead of simulating it again. RL training checkpoints
itself into ``<out>/rl_checkpoints/`` every ``--checkpoint-every`` env steps; ``--resume <out>``
continues it from the last checkpoint (the evaluations made after it are run again).
"""

from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gymnasium as gym  # noqa: E402
from tqdm import tqdm  # noqa: E402

import winding_env  # noqa: E402,F401  (registers the id)
from agents.base import Evaluation, TuningResult, jsonable  # noqa: E402
from agents.batch import ExecutorEvaluator  # noqa: E402
from agents.report import kpi_table, weights_text, write_evaluations_csv, write_json  # noqa: E402
from agents.runlock import hold_run_dir  # noqa: E402
from agents.runlog import RunLog, open_run_log  # noqa: E402
from agents.cli import args as _cli  # noqa: E402
from winding_env.conditions import LIMITS  # noqa: E402
from winding_env.parallel.cli import (  # noqa: E402
    add_executor_arguments,
    check_executor_arguments,
    executor_from_arguments,
)
from winding_env.scenarios import PRESETS  # noqa: E402


def _seed_list(text: str) -> list[int]:
    """``"7"`` -> [7]; ``"0-99"`` -> [0, ..., 99]."""
    lo, sep, hi = text.partition("-")
    try:
        seeds = list(range(int(lo), int(hi) + 1)) if sep else [int(lo)]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"a seed is an integer or a range 'a-b', got {text!r}") from exc
    if not seeds:
        raise argparse.ArgumentTypeError(f"empty seed range {text!r}")
    return seeds


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--agent", choices=["ilc", "bo", "rl"], required=True, help="tuner")
    p.add_argument("--seed", type=_cli.seed, default=0, help="seed of the env and the tuner (default 0)")
    p.add_argument("--out", type=_cli.output_dir, default=None, help="output directory (default runs/tune_<agent>)")
    p.add_argument("--resume", type=_cli.run_dir, default=None, metavar="DIR",
                   help="continue the killed run whose files are in DIR (same flags as that run)")
    p.add_argument("--force", action="store_true",
                   help="start over in a directory that holds an earlier run's log (the old log is kept beside it)")
    env = p.add_argument_group("env")
    env.add_argument("--layers", type=_cli.layers, default=4, help="winding layers (4: the default task; 1: short)")
    env.add_argument("--edges", type=_cli.edges, default=None, help="keep only the first n edges (quick tests)")
    env.add_argument("--joint-noise-std", type=_cli.float_in(*LIMITS["joint_noise_std"], unit="rad"),
                     default=0.0, help="joint measurement noise, rad")
    ag = p.add_argument_group("agent")
    ag.add_argument("--budget", type=_cli.int_in(1, 100_000), default=None,
                    help="max evaluations (ILC: none beyond l_max; BO: 100; RL: training evaluations, 300)")
    ag.add_argument("--param", choices=["diag", "tied"], default=None,
                    help="weight parameterisation (default: ILC tied, BO diag, RL tied)")
    ilc = p.add_argument_group("ILC")
    ilc.add_argument("--mode", choices=["signed", "hinge"], default="hinge", help="error mode (default hinge)")
    ilc.add_argument("--scale", choices=["log10", "raw"], default="log10", help="update parameterisation")
    ilc.add_argument("--delta", type=_cli.float_in(0.0, 6.0, lo_open=True), default=None,
                     help="sensitivity perturbation (log10: decades)")
    ilc.add_argument("--differences", choices=["forward", "central"], default="forward")
    ilc.add_argument("--alpha", type=_cli.non_negative, nargs=4, default=None,
                     metavar=("A_RMSE", "A_DU", "A_SAT", "A_MAX"))
    ilc.add_argument("--beta", type=_cli.positive, default=None, help="step regularisation (diagonal value)")
    ilc.add_argument("--margin", type=_cli.float_in(0.0, 1.0), default=None, help="hinge margin")
    ilc.add_argument("--refresh", choices=["secant", "perturb", "none"], default="secant")
    ilc.add_argument("--l-max", type=_cli.int_in(1, 1000), default=10, help="max repetitions with the law's weights")
    ilc.add_argument("--refine", action="store_true",
                     help="keep applying the law after the targets are met (stop_on_targets=False)")
    ilc.add_argument("--sensitivity", type=_cli.existing_file((".npy", ".json")), default=None,
                     help="reuse a stored S (.npy/.json)")
    ilc.add_argument("--save-sensitivity", type=_cli.output_file((".npy", ".json")), default=None,
                     help="store the final S (.npy/.json)")
    bo = p.add_argument_group("BO")
    bo.add_argument("--xi", type=_cli.non_negative, default=None, help="EI exploration parameter")
    bo.add_argument("--n-initial-points", type=_cli.int_in(0, 10_000), default=None, help="random seed points")
    bo.add_argument("--batch-size", type=_cli.int_in(1, 64), default=1,
                    help="points per BO round, evaluated together on the executor (constant liar; default 1)")
    rl = p.add_argument_group("RL")
    rl.add_argument("--algo", choices=["sac", "td3", "ppo"], default="sac")
    rl.add_argument("--scenario", choices=sorted(PRESETS), default="nominal",
                    help="RL: scenario of training and evaluation (a preset of winding_env.scenarios; 'random': "
                         "domain randomisation); under a changing one the policy acts at every repetition")
    rl.add_argument("--train-seeds", type=_seed_list, nargs="+", default=[list(range(1000, 1100))], metavar="SEEDS",
                    help="RL: env seeds of the training episodes, e.g. '1000-1099' (the default: disjoint from the "
                         "evaluation seeds and from the benchmark's held-out seeds 0-4) or '3 5 8'")
    rl.add_argument("--eval-seeds", type=_cli.seed, nargs="*", default=[0, 1, 2],
                    help="RL: held-out seeds of the policy evaluation (default 0 1 2; a training seed is refused)")
    rl.add_argument("--checkpoint-every", type=_cli.int_in(0, 10**7), default=50, metavar="N",
                    help="RL: checkpoint the training into <out>/rl_checkpoints every N env steps (0: never; "
                         "default 50)")
    rl.add_argument("--model", type=_cli.existing_file(), default=None,
                    help="skip training: evaluate this saved model")
    p.add_argument("--verbose", "-v", action="store_true", help="log the tuner's INFO messages")
    add_executor_arguments(p, default="serial")
    return p


def _progress(total: int | None, desc: str) -> tuple[Any, Any]:
    bar = tqdm(total=total, desc=desc, unit="rep", dynamic_ncols=True)

    def cb(ev: Evaluation, info: dict[str, Any]) -> bool:
        bar.update(1)
        bar.set_postfix(purpose=ev.purpose, rmse=f"{ev.kpi['rmse_mm']:.3g}", cost=f"{ev.cost:.3g}")
        return True

    return bar, cb


def _env_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    return {"layers": args.layers, "edges": args.edges, "joint_noise_std": args.joint_noise_std}


def _batched(args: argparse.Namespace) -> bool:
    """Independent proposals (ILC probes, BO batches) run on the executor."""
    return args.executor != "serial" or args.batch_size > 1


def _log(args: argparse.Namespace, out: Path, config: Any) -> RunLog:
    """The run's evaluation log (resumed with --resume, refused over an earlier run unless --force)."""
    header = {"script": "tune", "agent": args.agent, "seed": args.seed, "budget": args.budget,
              "env": _env_kwargs(args), "config": jsonable(asdict(config)), "batched": _batched(args)}
    return open_run_log(out, "evaluations.jsonl", header, resume=args.resume is not None, force=args.force)


def _ilc(
    args: argparse.Namespace, env: gym.Env[Any, Any], out: Path, evaluator: Any
) -> tuple[TuningResult, dict[str, Any]]:
    from agents.ilc import ILCConfig, ILCTuner, save_sensitivity

    kw: dict[str, Any] = {"param": args.param or "tied", "mode": args.mode, "scale": args.scale,
                          "differences": args.differences, "refresh": args.refresh, "l_max": args.l_max,
                          "stop_on_targets": not args.refine}
    for name in ("delta", "beta", "margin"):
        if getattr(args, name) is not None:
            kw[name] = getattr(args, name)
    if args.alpha is not None:
        kw["alpha"] = tuple(args.alpha)
    if args.sensitivity is not None:
        kw["sensitivity"] = str(args.sensitivity)
    cfg = ILCConfig(**kw)
    tuner = ILCTuner(cfg)
    log = _log(args, out, cfg)
    bar, cb = _progress(args.budget, "ILC")
    res = tuner.run(env, budget=args.budget, callback=cb, seed=args.seed, log=log, evaluator=evaluator)
    bar.close()
    if args.save_sensitivity is not None and tuner.S is not None:
        save_sensitivity(args.save_sensitivity, tuner.S, {"parameters": tuner.space.names if tuner.space else None})
    return res, {}


def _bo(
    args: argparse.Namespace, env: gym.Env[Any, Any], out: Path, evaluator: Any
) -> tuple[TuningResult, dict[str, Any]]:
    from agents.bo import BOConfig, BOTuner

    kw: dict[str, Any] = {"param": args.param or "diag"}
    if args.xi is not None:
        kw["xi"] = args.xi
    if args.n_initial_points is not None:
        kw["n_initial_points"] = args.n_initial_points
    kw["batch_size"] = args.batch_size
    cfg = BOConfig(**kw)
    budget = args.budget or cfg.budget
    log = _log(args, out, cfg)
    bar, cb = _progress(budget, "BO")
    res = BOTuner(cfg).run(env, budget=budget, callback=cb, seed=args.seed, log=log, evaluator=evaluator)
    bar.close()
    return res, {}


def _rl(args: argparse.Namespace, env: gym.Env[Any, Any], out: Path) -> tuple[TuningResult, dict[str, Any]]:
    from agents.rl import CheckpointMismatch, RLConfig, RLTuner, evaluate_policy
    from agents.rl.checkpoint import peek

    if args.resume is not None and args.model is not None:
        raise ValueError("--resume continues a training run: it excludes --model")
    if args.checkpoint_every < 0 or (args.resume is not None and args.checkpoint_every == 0):
        raise ValueError(f"--checkpoint-every must be >= 0 (0: no checkpoints; >= 1 with --resume), got "
                         f"{args.checkpoint_every}")
    cfg = RLConfig(algo=args.algo, param=args.param or "tied", stop_on_targets=args.scenario == "nominal")
    own_env = None
    if args.scenario != "nominal":  # the RL run's own env (the caller's is nominal)
        noise = {"joint_noise_std": args.joint_noise_std} if args.joint_noise_std else {}
        env = own_env = gym.make("TetraWinding-v0", layers=args.layers, edges=args.edges, scenario=args.scenario,
                                 **noise)
    extra: dict[str, Any] = {"scenario": args.scenario}
    try:
        if args.model is not None:
            tuner = RLTuner.load(args.model, cfg)
            train = None
        else:
            tuner = RLTuner(cfg)
            budget = args.budget or 300
            train_seeds = [s for group in args.train_seeds for s in group]
            overlap = sorted(set(args.eval_seeds) & set(train_seeds))
            if overlap:
                raise ValueError(f"evaluation seed(s) {overlap} are training seeds: choose held-out --eval-seeds")
            ckpt_dir = out if args.checkpoint_every > 0 else None
            if args.resume is not None:
                info = peek(out)
                if info is None and not (out / "rl_checkpoints" / "evaluations.jsonl").is_file():
                    raise ValueError(f"--resume {out}: no RL training run there (no rl_checkpoints/)")
                if info is None:
                    print(f"resume: the run in {out} was interrupted before its first checkpoint; training starts "
                          "from the beginning", flush=True)
                elif info["finished"]:
                    print(f"resume: the training in {out} had finished ({info['n_evaluations']} evaluations); "
                          "evaluating its policy again", flush=True)
                else:
                    again = max(info["logged"] - info["n_evaluations"], 0)
                    print(f"resume: continuing from the checkpoint at step {info['timesteps']} "
                          f"({info['n_evaluations']} evaluations); the {again} evaluation(s) the interrupted run "
                          "made after it are run again", flush=True)
            bar, cb = _progress(budget, f"RL ({args.algo}) training")
            try:
                train = tuner.learn(env, budget=budget, seed=args.seed, callback=cb, train_seeds=train_seeds,
                                    checkpoint_dir=ckpt_dir, checkpoint_every=args.checkpoint_every or 1,
                                    resume=args.resume is not None, overwrite=args.force)
            except CheckpointMismatch as exc:
                raise ValueError(f"{exc} (--resume {out} continues it, --force starts over and keeps it aside)"
                                 ) from exc
            finally:
                bar.close()
            if tuner.resumed is not None and not tuner.resumed["finished"]:
                r = tuner.resumed["rerun"]
                print(f"resumed at step {tuner.resumed['timesteps']}: {r['compared']} evaluation(s) run again, "
                      f"{r['identical']} identical to the interrupted run's", flush=True)
            if ckpt_dir is not None:
                extra["checkpoints"] = str(ckpt_dir / "rl_checkpoints")
            if tuner.resumed is not None:
                extra["resumed"] = tuner.resumed
            extra["model_path"] = str(tuner.save(out / "model.zip"))
        ev = evaluate_policy(tuner, env, list(args.eval_seeds))
    finally:
        if own_env is not None:
            own_env.close()
    extra["train_seeds"] = list(tuner.train_seeds)
    extra["policy_evaluation"] = {k: v for k, v in ev.items() if k != "sessions"}
    extra["policy_evaluation"]["sessions"] = [
        {k: v for k, v in s.items() if k != "evaluations"} for s in ev["sessions"]
    ]
    # one record of every repetition: training first, then the evaluation sessions
    evs: list[Evaluation] = list(train.evaluations) if train is not None else []
    for s, sess in enumerate(ev["sessions"]):
        for d in sess["evaluations"]:
            e = Evaluation.from_dict(d)
            evs.append(Evaluation(**{**e.__dict__, "index": len(evs) + 1, "episode": 10_000 + s}))
    conv = next((e.index for e in evs if e.targets_met), None)
    best = tuner.best(evs)
    res = TuningResult(
        agent="rl", seed=args.seed, evaluations=tuple(evs), converged_at_evaluation=conv, best=best,
        final_weights=ev["sessions"][-1]["final_weights"] if ev["sessions"] else (best.weights if best else {}),
        stopped_by=train.stopped_by if train is not None else "done",
        wall_time_s=(train.wall_time_s if train is not None else 0.0),
        config=tuner.config_dict(),
        summary={"n_training_evaluations": 0 if train is None else len(train.evaluations), **extra},
    )
    return res, extra


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """Run the tuner; returns the result dict that was written to ``result.json``."""
    parser = build_parser()
    args = parser.parse_args(argv)
    check_executor_arguments(parser, args)
    if args.batch_size > 1 and args.agent != "bo":
        parser.error("--batch-size is a BO option")
    _cli.check_env(parser, {"--layers": ("layers", args.layers), "--edges": ("edges", args.edges),
                            "--joint-noise-std": ("joint_noise_std", args.joint_noise_std)})
    if args.alpha is not None and not any(args.alpha):
        parser.error("argument --alpha: at least one of the four KPI weights must be positive")
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )
    if args.resume is not None and args.out is not None and args.out != args.resume:
        parser.error("--resume DIR continues the run in DIR: do not give another --out")
    out: Path = args.resume or args.out or Path("runs") / f"tune_{args.agent}"
    with hold_run_dir(out, "tune", on_busy=parser.error):  # one writer per run directory
        return _run(parser, args, out)


def _run(parser: argparse.ArgumentParser, args: argparse.Namespace, out: Path) -> dict[str, Any]:
    """Tune and write the results (the caller holds ``out``)."""
    print("building TetraWinding-v0 (a new configuration plans its reference and compiles the NMPC once, "
          "about 30 s for the default task; cached on disk afterwards)", flush=True)
    env = gym.make("TetraWinding-v0", **_env_kwargs(args))
    try:
        with executor_from_arguments(args, parser) as executor:
            evaluator = ExecutorEvaluator(executor, _env_kwargs(args), seed=args.seed) if _batched(args) else None
            if args.agent == "ilc":
                res, _ = _ilc(args, env, out, evaluator)
            elif args.agent == "bo":
                res, _ = _bo(args, env, out, evaluator)
            else:
                res, _ = _rl(args, env, out)
    except ValueError as exc:  # an earlier run's log in the way, a log of another configuration, a bad batch
        parser.error(str(exc))
    finally:
        env.close()
    data = res.to_dict()
    data["env"] = _env_kwargs(args)
    write_json(out / "result.json", data)
    write_evaluations_csv(out / "evaluations.csv", res.evaluations, {"agent": res.agent})
    print(kpi_table(res.evaluations))
    print(f"\nagent {res.agent}: {len(res.evaluations)} evaluations, "
          f"targets first met at evaluation {res.converged_at_evaluation}, stopped by {res.stopped_by}, "
          f"{res.wall_time_s:.1f} s")
    if res.agent == "ilc":
        s = res.summary
        print(f"ILC: {s['n_sensitivity_runs']} sensitivity runs + {s['n_update_repetitions']} update repetitions; "
              f"targets met at update {s['converged_at_update']} (stop: {s['stop_reason']})")
    if res.agent == "rl":
        print(f"RL policy from the initial weights: repetitions to meet the targets per seed "
              f"{res.summary['policy_evaluation']['repetitions_to_targets']}")
    if res.best is not None:
        print(f"best: evaluation {res.best.index} (cost {res.best.cost:.4g}, targets met {res.best.targets_met})")
    print("final weights:\n" + weights_text(res.final_weights))
    print(f"results: {out / 'result.json'}, {out / 'evaluations.csv'}")
    return data


if __name__ == "__main__":
    main()
