#!/usr/bin/env python
"""Demo (``make demo``): tune TetraWinding-v0 with the paper's iterative law from identity weights.

Runs :class:`agents.ilc.ILCTuner` with its defaults (tied Q/R scales, log10 parameterisation,
hinge error mode, forward-difference sensitivity with secant refresh), prints the KPIs of every
repetition — the sensitivity runs marked as such and counted, beside the update repetitions —
and the final (held) weights, and writes ``<out>/result.json`` and ``<out>/evaluations.csv``.

Examples:
    python scripts/demo.py                       # the default task (4 layers)
    python scripts/demo.py --layers 1 --edges 2  # a quick look
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gymnasium as gym  # noqa: E402
from tqdm import tqdm  # noqa: E402

import winding_env  # noqa: E402,F401  (registers the id)
from agents.base import Evaluation  # noqa: E402
from agents.ilc import ILCConfig, ILCTuner  # noqa: E402
from agents.report import kpi_table, weights_text, write_evaluations_csv, write_json  # noqa: E402
from agents.cli import args as _cli  # noqa: E402


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--layers", type=_cli.layers, default=4, help="winding layers (default 4, the paper's task)")
    p.add_argument("--edges", type=_cli.edges, default=None, help="keep only the first n edges (quick runs)")
    p.add_argument("--seed", type=_cli.seed, default=0, help="seed of the env (default 0)")
    p.add_argument("--out", type=_cli.output_dir, default=Path("runs") / "demo",
                   help="output directory (default runs/demo)")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run the demo; returns the exit status (0)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    _cli.check_env(parser, {"--layers": ("layers", args.layers), "--edges": ("edges", args.edges)})
    print("building TetraWinding-v0 (a new configuration plans its reference and compiles the NMPC once, "
          "about 30 s for the default task; cached on disk afterwards)", flush=True)
    env = gym.make("TetraWinding-v0", layers=args.layers, edges=args.edges)
    tuner = ILCTuner(ILCConfig())
    bar = tqdm(desc="ILC repetitions", unit="rep", dynamic_ncols=True)

    def cb(ev: Evaluation, info: dict[str, Any]) -> bool:
        bar.update(1)
        bar.set_postfix(purpose=ev.purpose, rmse=f"{ev.kpi['rmse_mm']:.3g}", max=f"{ev.kpi['max_error_mm']:.3g}")
        return True

    try:
        res = tuner.run(env, callback=cb, seed=args.seed)
    finally:
        bar.close()
        env.close()
    data = res.to_dict()
    data["env"] = {"layers": args.layers, "edges": args.edges}
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(args.out / "result.json", data)
    write_evaluations_csv(args.out / "evaluations.csv", res.evaluations, {"agent": res.agent})
    s = res.summary
    print(f"TetraWinding-v0 (layers={args.layers}, edges={args.edges}): ILC from identity weights")
    print("purpose: initial = identity weights, sensitivity = perturbation probe (counted), update = the law's step")
    print(kpi_table(res.evaluations))
    met = s["converged_at_update"]
    print(f"\n{s['n_sensitivity_runs']} sensitivity runs + {s['n_update_repetitions']} update repetitions "
          f"= {len(res.evaluations)} repetitions in all; "
          + (f"all targets met after update {met} (evaluation {res.converged_at_evaluation})"
             if met is not None else f"targets NOT met (stop: {s['stop_reason']})"))
    print("final (held) weights:\n" + weights_text(res.final_weights))
    print(f"results: {args.out / 'result.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
