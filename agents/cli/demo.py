"""Demo (``make demo``): tune TetraWinding-v0 (or v1) with the robust iterative law from identity weights.

Runs :class:`agents.ilc.ILCTuner` with its defaults (``ILCConfig()``: the robust law along log10(Q/R), its
sensitivity from a nominal sweep of the task run once and cached, hinge error mode, a trust-region step),
prints the KPIs of every repetition — every one counted, and the sweep's offline repetitions beside them —
and the final (held) weights, and writes ``<out>/result.json`` and ``<out>/evaluations.csv``. The paper's
law is ``python scripts/tune.py --agent ilc --law paper``.
With ``--env TetraWinding-v1`` the law holds the pose weights at the env's initial ones; before building, the
demo says whether the task's reference must be planned first (the references of the registered tasks ship
with the package: only another configuration plans, once, then cached).

Examples:
    python scripts/demo.py                       # the default task (4 layers)
    python scripts/demo.py --layers 1 --edges 2  # a quick look
    python scripts/demo.py --env TetraWinding-v1 --out runs/demo_v1
    python scripts/demo.py --ship-sweep agents/ilc/shipped   # write the shipped nominal sweep of the v0 task

The nominal sweeps of the two default tasks ship with the package (``agents/ilc/shipped/``, validated on load):
the demo loads them and says so; another task runs its sweep once (25 repetitions), then cached.
"""

from __future__ import annotations

import argparse
import threading
import time
from collections.abc import Mapping
from functools import partial
from pathlib import Path
from typing import Any

from agents.cli import args as _cli


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    _cli.add_env_argument(p)
    p.add_argument("--layers", type=_cli.layers, default=4, help="winding layers (default 4, the paper's task)")
    p.add_argument("--edges", type=_cli.edges, default=None, help="keep only the first n edges (quick runs)")
    p.add_argument("--seed", type=_cli.seed, default=0, help="seed of the env (default 0)")
    p.add_argument("--out", type=_cli.output_dir, default=Path("runs") / "demo",
                   help="output directory (default runs/demo)")
    p.add_argument("--ship-sweep", type=_cli.output_dir, default=None, metavar="DIR",
                   help="instead of tuning, run the robust law's nominal sweep of this task afresh and write it into "
                        "DIR (the package's: agents/ilc/shipped)")
    return p


def plan_is_cached(env_id: str, env_kwargs: Mapping[str, Any]) -> bool:
    """Whether ``gym.make(env_id, **env_kwargs)`` finds its planned reference in the disk cache or among the
    references shipped with the package (builds nothing).

    Raises:
        ValueError: On an unknown id or keywords the env refuses.
    """
    from winding_env import version_kwargs
    from winding_env.envs.config import config_from_kwargs
    from winding_env.planner.cache import cache_key, default_cache_dir, entry_dir

    config = config_from_kwargs(**{**version_kwargs(env_id), **dict(env_kwargs)})
    if config.reference != "planned":
        return True
    return entry_dir(default_cache_dir(), cache_key(config.task, config.planner)) is not None


class Heartbeat:
    """Prints ``label`` and the minutes elapsed every ``every`` seconds until stopped (a long build is not silent)."""

    def __init__(self, label: str, every: float = 60.0) -> None:
        self.label, self.every = label, every
        self._stop = threading.Event()
        self._start = time.monotonic()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.wait(self.every):
            print(f"{self.label}: {(time.monotonic() - self._start) / 60:.0f} min so far", flush=True)

    def start(self) -> Heartbeat:
        """Start printing."""
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop printing (idempotent)."""
        self._stop.set()


def _progress(total: int | None, desc: str, heartbeat: Heartbeat | None = None) -> tuple[Any, Any]:
    if heartbeat is not None:  # the env is built: the tuning starts
        heartbeat.stop()
    return _cli.repetition_bar(total, desc, lambda ev: {"purpose": ev.purpose, "rmse": f"{ev.kpi['rmse_mm']:.3g}",
                                                        "max": f"{ev.kpi['max_error_mm']:.3g}"})


def main(argv: list[str] | None = None) -> int:
    """Run the demo; returns the exit status (0)."""
    from agents.runs.tuning import building_message, demo_report, run_demo

    parser = build_parser()
    args = parser.parse_args(argv)
    _cli.check_env(parser, {"--layers": ("layers", args.layers), "--edges": ("edges", args.edges)}, args.env_id)
    env_kwargs = {"layers": args.layers, "edges": args.edges}
    if args.ship_sweep is not None:
        from agents.runs.tuning import ship_demo_sweep

        sweep = ship_demo_sweep(args.ship_sweep, layers=args.layers, edges=args.edges, env_id=args.env_id)
        print(f"{args.env_id}: the nominal sweep of this task ({sweep.repetitions} repetitions, run now) written to "
              f"{args.ship_sweep / ('sweep-' + sweep.key + '.json')}")
        return 0
    heartbeat = None
    if plan_is_cached(args.env_id, env_kwargs):
        print(f"{args.env_id}: the planned reference of this task is shipped or in the disk cache; building the env",
              flush=True)
    else:
        print(f"{args.env_id}: this task's reference is not in the disk cache: planning it first. "
              + building_message(args.env_id), flush=True)
        heartbeat = Heartbeat(f"{args.env_id}: still planning its reference (once; cached afterwards)").start()
    try:
        res = run_demo(args.out, layers=args.layers, edges=args.edges, seed=args.seed,
                       progress=partial(_progress, heartbeat=heartbeat), env_id=args.env_id)
    finally:
        if heartbeat is not None:
            heartbeat.stop()
    print(demo_report(res, args.out, layers=args.layers, edges=args.edges, env_id=args.env_id))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
