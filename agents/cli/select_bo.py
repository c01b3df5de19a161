"""Set the adaptive BO tuners' hyper-parameters on training seeds: a small selection study (see --help).

Runs every candidate config of ``bo-tv``, ``bo-et`` and ``bo-safe`` on every (scenario, seed) episode as the
benchmark runs it, warm-started from the same offline work (the nominal-best sweep and offline tied BO of
``--offline-budget`` evaluations on the nominal plant), and scores each config by its mean yield, ties by the
lower scrap. The seeds must be training seeds (>= 1000): the benchmark's held-out seeds (< 1000) are refused.
A variant keeps its current default when the best candidate beats it by at most one repetition.

Writes ``selection.json`` and ``selection.md`` (printed too) to ``--out``; every episode logs to
``--out/episodes`` as it completes, and the same command resumes a killed study.

Candidates: ``--candidate VARIANT:FIELD=VALUE[,FIELD=VALUE...]`` (repeatable; ``VARIANT:`` alone is the variant's
defaults); without any, the set that set the defaults (bo-tv eps 0.01/0.03/0.1/0.2/0.3, bo-et threshold 2/4/8 with
patience 2, bo-safe safety_beta 1/4/9/16: 12 configs, about 10 min on 2 workers for the 1-layer v1 task).

Examples:
    python scripts/select_bo.py --env TetraWinding-v1 --layers 1 --seeds 1000 1001 --out runs/select_bo_v1
    python scripts/select_bo.py --env TetraWinding-v1 --layers 1 --edges 2 --seeds 1000 --episode-length 2 \\
        --scenarios wear --offline-budget 4 --candidate bo-tv:eps=0.01 --candidate bo-tv:eps=0.3
"""

from __future__ import annotations

import argparse
from functools import partial
from pathlib import Path
from typing import Any

from tqdm import tqdm

from agents.benchmark.hyper import DEFAULT_CANDIDATES, SelectionConfig, normalise, run_selection
from agents.benchmark.protocol import NEEDS_BOTORCH, OFFLINE_SEED
from agents.cli import args as _cli
from agents.runs.lock import hold_run_dir
from agents.runs.log import RunLogDamaged, RunLogMismatch
from winding_env.parallel.cli import add_executor_arguments, check_executor_arguments, executor_from_arguments
from winding_env.scenarios import PRESETS

#: The scenarios of the study by default (the held-out benchmark's on v1).
DEFAULT_SCENARIOS: tuple[str, ...] = ("nominal", "wear", "random", "shift")


def _value(text: str) -> Any:
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def candidate(text: str) -> tuple[str, dict[str, Any]]:
    """``"bo-tv:eps=0.01,beta=4"`` -> ``("bo-tv", {"eps": 0.01, "beta": 4})``."""
    variant, sep, rest = text.partition(":")
    if not sep or variant not in NEEDS_BOTORCH:
        raise argparse.ArgumentTypeError(f"a candidate is VARIANT:FIELD=VALUE[,...] with VARIANT one of "
                                         f"{', '.join(NEEDS_BOTORCH)}, got {text!r}")
    overrides: dict[str, Any] = {}
    for part in (p for p in rest.split(",") if p.strip()):
        key, eq, value = part.partition("=")
        if not eq or not key.strip():
            raise argparse.ArgumentTypeError(f"a candidate's field is FIELD=VALUE, got {part!r} in {text!r}")
        overrides[key.strip()] = _value(value)
    return variant, overrides


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    _cli.add_env_argument(p)
    p.add_argument("--layers", type=_cli.int_in(1, 20), default=None, help="winding layers (default: the products')")
    p.add_argument("--edges", type=_cli.int_in(1, 160), default=None, help="keep only the first n edges")
    p.add_argument("--scenarios", nargs="+", type=_cli.name_items(PRESETS, "scenario preset"),
                   default=[list(DEFAULT_SCENARIOS)], metavar="NAME",
                   help=f"scenario presets (default {' '.join(DEFAULT_SCENARIOS)})")
    p.add_argument("--seeds", nargs="+", type=_cli.seed_items(), default=[[OFFLINE_SEED, OFFLINE_SEED + 1]],
                   help=f"training seeds of the episodes, each >= {OFFLINE_SEED} (default {OFFLINE_SEED} "
                        f"{OFFLINE_SEED + 1})")
    p.add_argument("--episode-length", type=_cli.int_in(1, 1000), default=20,
                   help="steps after each episode's reset (default 20: 21 repetitions)")
    p.add_argument("--offline-budget", type=_cli.int_in(2, 10_000), default=30,
                   help="evaluations of the warm start's offline tied BO (default 30; the benchmark's is 100)")
    p.add_argument("--candidate", action="append", type=candidate, default=[], metavar="VARIANT:FIELD=VALUE,...",
                   help="a candidate config; repeatable (default: the built-in small set)")
    p.add_argument("--out", type=Path, default=Path("runs") / "select_bo", help="directory (default runs/select_bo)")
    add_executor_arguments(p)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run the study; returns the exit status (0)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    check_executor_arguments(parser, args)
    candidates: dict[str, list[dict[str, Any]]] = {}
    for variant, overrides in args.candidate:
        try:
            candidates.setdefault(variant, []).append(normalise(variant, overrides))
        except ValueError as exc:
            parser.error(f"--candidate: {exc}")
    env_kwargs = {k: v for k, v in (("layers", args.layers), ("edges", args.edges)) if v is not None}
    try:
        study = SelectionConfig(
            env_id=args.env_id, env_kwargs=env_kwargs, scenarios=tuple(_cli.flatten(args.scenarios)),
            seeds=tuple(s for item in args.seeds for s in item), episode_length=args.episode_length,
            offline_budget=args.offline_budget,
            candidates={v: tuple(c) for v, c in candidates.items()} if candidates else dict(DEFAULT_CANDIDATES))
    except ValueError as exc:
        parser.error(str(exc))
    try:
        with executor_from_arguments(args, parser) as executor, hold_run_dir(args.out, "select_bo",
                                                                             on_busy=parser.error):
            run_selection(study, executor, args.out, bar=partial(tqdm, dynamic_ncols=True),
                          echo=partial(print, flush=True))
    except (RunLogMismatch, RunLogDamaged) as exc:
        parser.error(str(exc))
    return 0
