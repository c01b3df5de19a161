"""Tune the NMPC weights of TetraWinding-v0 (or, with --env, TetraWinding-v1) with one tuner and write the results.

Examples:
    python scripts/tune.py --agent ilc --layers 1
    python scripts/tune.py --env TetraWinding-v1 --agent ilc --layers 1 --edges 1
    python scripts/tune.py --agent bo --budget 30 --param tied --layers 1 --edges 2
    python scripts/tune.py --agent rl --budget 200 --layers 1 --edges 2
    python scripts/tune.py --agent rl --scenario random --train-seeds 1000-1099 --eval-seeds 0 1 --out runs/rl
    python scripts/tune.py --agent rl --scenario random --train-seeds 1000-1099 --eval-seeds 0 1 --resume runs/rl

Writes ``<out>/result.json`` (keys ``agent``, ``env_id``, ``seed``, ``evaluations``,
``converged_at_evaluation``, ``best``, ``wall_time_s``, ...) and ``<out>/evaluations.csv``,
prints the KPIs per repetition and the final weights. Every evaluation of the ILC and BO tuners
is appended to ``<out>/evaluations.jsonl`` (flushed) as it completes: ``--resume <out>`` continues
a killed run, replaying what is logged instead of simulating it again. RL training checkpoints
itself into ``<out>/rl_checkpoints/`` every ``--checkpoint-every`` env steps; ``--resume <out>``
continues it from the last checkpoint (the evaluations made after it are run again). A run
directory written with another ``--env`` is not resumed.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any

from agents.cli import args as _cli
from winding_env.conditions import LIMITS
from winding_env.parallel.cli import add_executor_arguments, check_executor_arguments, executor_from_arguments
from winding_env.scenarios import PRESETS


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
    _cli.add_env_argument(env)
    env.add_argument("--layers", type=_cli.layers, default=4, help="winding layers (4: the default task; 1: short)")
    env.add_argument("--edges", type=_cli.edges, default=None, help="keep only the first n edges (quick tests)")
    env.add_argument("--joint-noise-std", type=_cli.float_in(*LIMITS["joint_noise_std"], unit="rad"),
                     default=0.0, help="joint measurement noise, rad")
    ag = p.add_argument_group("agent")
    ag.add_argument("--budget", type=_cli.int_in(1, 100_000), default=None,
                    help="max evaluations (ILC: none beyond l_max; BO: 100; RL: training evaluations, 300)")
    ag.add_argument("--param", choices=["diag", "tied", "ratio"], default=None,
                    help="weight parameterisation (default: ILC ratio with the robust law, tied with --law paper; "
                         "BO diag, RL tied; ratio: ILC only, one parameter log10(Q/R), the pose held on v1)")
    ilc = p.add_argument_group("ILC")
    ilc.add_argument("--law", choices=["robust", "paper"], default="robust",
                     help="robust (default: log10(Q/R), the sensitivity of a cached nominal sweep, no probes) or the "
                          "paper's (probed S, eq:ilc:closedform; tied unless --param)")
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
    rl.add_argument("--train-seeds", type=_cli.seed_items(), nargs="+", default=[list(range(1000, 1100))],
                    metavar="SEEDS",
                    help="RL: env seeds of the training episodes, e.g. '1000-1099' (the default: disjoint from the "
                         "evaluation seeds and from the benchmark's held-out seeds 0-4) or '3 5 8'")
    rl.add_argument("--eval-seeds", type=_cli.seed_items(), nargs="*", default=[[0, 1, 2]], metavar="SEEDS",
                    help="RL: held-out seeds of the policy evaluation (default 0 1 2; a training seed is refused)")
    rl.add_argument("--checkpoint-every", type=_cli.int_in(0, 10**7), default=50, metavar="N",
                    help="RL: checkpoint the training into <out>/rl_checkpoints every N env steps (0: never; "
                         "default 50)")
    rl.add_argument("--model", type=_cli.existing_file(), default=None,
                    help="skip training: evaluate this saved model")
    p.add_argument("--verbose", "-v", action="store_true", help="log the tuner's INFO messages")
    add_executor_arguments(p, default="serial")
    return p


def _config(args: argparse.Namespace) -> Any:
    """The tuner's configuration of the flags (a bad combination raises ValueError)."""
    if args.agent == "ilc":
        from agents.ilc import ILCConfig

        kw: dict[str, Any] = {"law": args.law, "param": args.param, "mode": args.mode, "scale": args.scale,
                              "differences": args.differences, "refresh": args.refresh, "l_max": args.l_max,
                              "stop_on_targets": not args.refine}
        kw.update({k: getattr(args, k) for k in ("delta", "beta", "margin") if getattr(args, k) is not None})
        if args.alpha is not None:
            kw["alpha"] = tuple(args.alpha)
        if args.sensitivity is not None:
            kw["sensitivity"] = str(args.sensitivity)
        return ILCConfig(**kw)
    if args.agent == "bo":
        from agents.bo import BOConfig

        kw = {"param": args.param or "diag", "batch_size": args.batch_size}
        kw.update({k: getattr(args, k) for k in ("xi", "n_initial_points") if getattr(args, k) is not None})
        return BOConfig(**kw)
    from agents.rl import RLConfig

    return RLConfig(algo=args.algo, param=args.param or "tied", stop_on_targets=args.scenario == "nominal")


def _progress(total: int | None, desc: str) -> tuple[Any, Any]:
    return _cli.repetition_bar(total, desc, lambda ev: {"purpose": ev.purpose, "rmse": f"{ev.kpi['rmse_mm']:.3g}",
                                                        "cost": f"{ev.cost:.3g}"})


def main(argv: list[str] | None = None) -> int:
    """Run the tuner and print its results (written to ``<out>/result.json``); returns the exit status (0)."""
    from agents.runs.lock import hold_run_dir
    from agents.runs.tuning import building_message, run_tune, tune_report

    parser = build_parser()
    args = parser.parse_args(argv)
    check_executor_arguments(parser, args)
    if args.batch_size > 1 and args.agent != "bo":
        parser.error("--batch-size is a BO option")
    _cli.check_env(parser, {"--layers": ("layers", args.layers), "--edges": ("edges", args.edges),
                            "--joint-noise-std": ("joint_noise_std", args.joint_noise_std)}, args.env_id)
    if args.alpha is not None and not any(args.alpha):
        parser.error("argument --alpha: at least one of the four KPI weights must be positive")
    if args.agent == "rl" and args.resume is not None and args.model is not None:
        parser.error("--resume continues a training run: it excludes --model")
    if args.agent == "rl" and args.resume is not None and args.checkpoint_every == 0:
        parser.error("--checkpoint-every must be >= 0 (0: no checkpoints; >= 1 with --resume), got 0")
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )
    if args.resume is not None and args.out is not None and args.out != args.resume:
        parser.error("--resume DIR continues the run in DIR: do not give another --out")
    out: Path = args.resume or args.out or Path("runs") / f"tune_{args.agent}"
    env_kwargs = {"layers": args.layers, "edges": args.edges, "joint_noise_std": args.joint_noise_std}
    rl = {"scenario": args.scenario, "train_seeds": _cli.flatten(args.train_seeds),
          "eval_seeds": _cli.flatten(args.eval_seeds), "checkpoint_every": args.checkpoint_every,
          "model": args.model}
    try:
        config = _config(args)
        with hold_run_dir(out, "tune", on_busy=parser.error):  # one writer per run directory, for its whole life
            print(building_message(args.env_id), flush=True)
            with executor_from_arguments(args, parser) as executor:
                batched = args.executor != "serial" or args.batch_size > 1  # independent proposals on the executor
                res = run_tune(config, out, env_kwargs=env_kwargs, seed=args.seed, budget=args.budget,
                               executor=executor if batched else None, resume=args.resume is not None,
                               force=args.force, save_sensitivity=args.save_sensitivity,
                               rl=rl if args.agent == "rl" else None, progress=_progress,
                               notify=lambda text: print(text, flush=True), env_id=args.env_id)
    except ValueError as exc:  # an earlier run's log in the way, a log of another configuration, a bad batch
        parser.error(str(exc))
    print(tune_report(res, out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
