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
from pathlib import Path
from typing import Any

from agents.cli import args as _cli


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--layers", type=_cli.layers, default=4, help="winding layers (default 4, the paper's task)")
    p.add_argument("--edges", type=_cli.edges, default=None, help="keep only the first n edges (quick runs)")
    p.add_argument("--seed", type=_cli.seed, default=0, help="seed of the env (default 0)")
    p.add_argument("--out", type=_cli.output_dir, default=Path("runs") / "demo",
                   help="output directory (default runs/demo)")
    return p


def _progress(total: int | None, desc: str) -> tuple[Any, Any]:
    from tqdm import tqdm

    bar = tqdm(total=total, desc=desc, unit="rep", dynamic_ncols=True)

    def cb(ev: Any, info: dict[str, Any]) -> bool:
        bar.update(1)
        bar.set_postfix(purpose=ev.purpose, rmse=f"{ev.kpi['rmse_mm']:.3g}", max=f"{ev.kpi['max_error_mm']:.3g}")
        return True

    return cb, bar.close


def main(argv: list[str] | None = None) -> int:
    """Run the demo; returns the exit status (0)."""
    from agents.tuning import BUILDING, demo_report, run_demo

    parser = build_parser()
    args = parser.parse_args(argv)
    _cli.check_env(parser, {"--layers": ("layers", args.layers), "--edges": ("edges", args.edges)})
    print(BUILDING, flush=True)
    res = run_demo(args.out, layers=args.layers, edges=args.edges, seed=args.seed, progress=_progress)
    print(demo_report(res, args.out, layers=args.layers, edges=args.edges))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
