"""Time the NMPC backends on one repetition of the winding task and print one JSON object (``solver_bench``).

The measurements are :mod:`agents.readings.solver_bench`'s: three backends at four weight settings, where
IPOPT's time goes, IPOPT against a 100x tighter IPOPT, a profile of the default backend's
repetition, and the scale-out of benchmark episodes on the process pool and dask.
``--profile`` only profiles one repetition of the default backend and prints its time split
(plant, NMPC solve, NMPC parameters, loop), after ``--repeats`` repetitions without the timing hook
whose median real-time factor it prints.

``--against DIR`` only times the default backend's repetition (good setting) in this checkout and in the
checkout ``DIR`` (e.g. ``git worktree add /tmp/base <commit>``), each in a process of its own with its own
``PYTHONPATH``, alternating, ``--repeats`` rounds; it prints both real-time factors, their ratio and
PyBullet's calls alone (the floor of ``--profile``).

``--env TetraWinding-v1`` runs every backend on v1 and times the default backend's repetition on
v0 beside it (``--compare-env``; ``none`` to skip): the per-repetition cost of v1 against v0 in one run.

Usage::

    python scripts/solver_bench.py [--layers 4] [--json] [--rounds 3] [--skip-scale-out]
    python scripts/solver_bench.py --profile [--layers 4] [--repeats 5] [--json]
    python scripts/solver_bench.py --env TetraWinding-v1 --skip-scale-out     # v1, and v1 against v0
    python scripts/solver_bench.py --against /tmp/base [--env ID] [--repeats 5] [--json]

The first run compiles IPOPT's NLP functions (tens of seconds, cached on disk), before the timed
repetitions.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from agents.cli import args as _cli


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    from winding_env import ENV_VERSIONS

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    _cli.add_env_argument(p)
    p.add_argument("--compare-env", choices=[*sorted(ENV_VERSIONS), "none"], default=None, metavar="ID",
                   help="also time the default backend's repetition on this env, interleaved (default: "
                        f"{_cli.DEFAULT_ENV} when --env is another id, else none; 'none': skip)")
    p.add_argument("--layers", type=_cli.layers, default=4, help="winding layers of the task (default 4)")
    p.add_argument("--scale-layers", type=_cli.layers, default=1,
                   help="layers of the task of the scale-out measurement's benchmark episodes (default 1)")
    p.add_argument("--scale-episode-length", type=_cli.int_in(1, 10_000), default=20,
                   help="steps of each of those episodes (default 20, the benchmark's)")
    p.add_argument("--rounds", type=_cli.int_in(1, 1000), default=3,
                   help="alternating rounds of the scale-out measurement")
    p.add_argument("--skip-scale-out", action="store_true", help="measure the backends only")
    p.add_argument("--profile", action="store_true",
                   help="only profile one repetition of the default backend (good setting) and print its time split")
    p.add_argument("--against", metavar="DIR", default=None,
                   help="only time the default backend's repetition (good setting) here and in the checkout DIR, "
                        "side by side, alternating; print both real-time factors and their ratio")
    p.add_argument("--repeats", type=_cli.int_in(1, 1000), default=5,
                   help="with --profile: repetitions without the timing hook for the real-time factor; with "
                        "--against: alternating rounds (default 5)")
    p.add_argument("--json", action="store_true", help="print only the JSON object")
    return p


def compare_env_of(env_id: str, flag: str | None) -> str | None:
    """The env the bench compares ``env_id`` with: ``--compare-env`` as given (``none``: None), or by default
    ``TetraWinding-v0`` when the bench runs on another id (None on v0)."""
    if flag is None:
        return _cli.DEFAULT_ENV if env_id != _cli.DEFAULT_ENV else None
    return None if flag == "none" else flag


def main(argv: list[str] | None = None) -> int:
    """Run the bench (or the profile) and print it; returns the exit status (0)."""
    from tqdm import tqdm

    from agents.readings import solver_bench as bench

    parser = build_parser()
    args = parser.parse_args(argv)
    compare = compare_env_of(args.env_id, args.compare_env)
    if compare == args.env_id:
        parser.error(f"argument --compare-env: {compare} is the --env of the bench; give another id or none")
    if args.against is not None:
        if args.profile:
            parser.error("argument --against: not with --profile (it prints the floor of --profile itself)")
        if not os.path.isdir(os.path.join(args.against, "winding_env")):
            parser.error(f"argument --against: {args.against} is not a checkout (no winding_env/ in it)")
        with tqdm(total=args.repeats + 2, disable=args.json, desc="side by side", file=sys.stderr) as bar:
            result = bench.run_against(args.against, layers=args.layers, repeats=args.repeats, env_id=args.env_id,
                                       progress=lambda: bar.update(1))
        print(json.dumps(result, indent=2) if args.json else bench.against_text(result))
        return 0
    if args.profile:
        profile = bench.run_profile(layers=args.layers, repeats=args.repeats, env_id=args.env_id)
        print(json.dumps(profile, indent=2) if args.json else bench.profile_text(profile))
        return 0
    scale_out = not args.skip_scale_out
    progress = tqdm(total=bench.progress_steps(args.rounds, scale_out, compare is not None), disable=args.json,
                    desc="bench", file=sys.stderr)
    try:
        result = bench.run_solver_bench(layers=args.layers, scale_layers=args.scale_layers,
                                        scale_episode_length=args.scale_episode_length, rounds=args.rounds,
                                        scale_out=scale_out, progress=lambda: progress.update(1),
                                        env_id=args.env_id, compare_env=compare)
    finally:
        progress.close()
    print(json.dumps(result, indent=None if args.json else 2))
    if not args.json:
        print("\n" + bench.markdown_table(result))
        print("\n" + bench.summary_text(result))
        if result["scale_out"] is not None:
            print("\n" + bench.scale_out_text(result["scale_out"], args.scale_layers))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
