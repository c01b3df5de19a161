#!/usr/bin/env python
"""Compare the tuners as in the paper's results section: Tables 1-3, Figures 1-3 and a convergence plot.

Runs the iterative law twice, with the paper's stop rule (``ILC``: hold the first weights that
meet the targets) and refining (``ILC refined``: keep applying the law for all of its 10
repetitions, ``stop_on_targets=False``), sensitivity runs counted on top, and Bayesian
optimisation (100 evaluations by default) on the default task, plus a trained RL policy if
``--rl-model`` is given, and writes to ``--out``:

* ``table1_performance.md/.csv``: convergence, RMSE, max and mean error, control effort, RMS
  control (``rms_du``, the quantity of the paper's 0.025 rad/s target), NMPC computation time
  (mean per control step) and the change ``100 (ILC - BO) / BO`` in % for each ILC run;
* ``table2_q.md/.csv`` and ``table3_r.md/.csv``: diag Q and diag R of BO's fixed weights and of
  every repetition of the refined ILC run with the law's weights (the stop-rule run is its prefix
  up to the repetition marked "met"), with control effort;
* ``fig1_ee_tracking.png`` (TCP x/y/z of each controller against the reference),
  ``fig2_joint_positions.png``, ``fig3_joint_velocities.png``;
* ``convergence.png``: the cost ``-reward`` of every evaluation of every tuner (all purposes,
  sensitivity runs included) and the best-so-far;
* ``compare.json`` (every evaluation of every tuner) and ``evaluations.csv``.

Every evaluation of every tuner is appended to ``logs/<tuner>.jsonl`` (flushed) as it completes,
and the trajectories the figures need to ``trajectories/``: ``--resume <out>`` continues a killed
run, replaying what is logged instead of simulating it again.

Examples:
    python scripts/compare.py                                   # the paper's setting (slow)
    python scripts/compare.py --layers 1 --edges 2 --bo-budget 15 --out runs/compare_small
"""

from __future__ import annotations

import argparse
import csv
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

import winding_env  # noqa: E402,F401  (registers the id)
from agents.base import Evaluation, TuningResult, jsonable  # noqa: E402
from agents.report import kpi_table, weights_text, write_evaluations_csv, write_json  # noqa: E402
from agents.runlock import hold_run_dir  # noqa: E402
from agents.runlog import open_run_log  # noqa: E402
from agents.tasks import TuningTask, load_trajectory, run_tuning_task  # noqa: E402
from agents.cli import args as _cli  # noqa: E402
from winding_env.parallel import run_tasks  # noqa: E402
from winding_env.parallel.cli import (  # noqa: E402
    add_executor_arguments,
    check_executor_arguments,
    executor_from_arguments,
)


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--layers", type=_cli.layers, default=4, help="winding layers (default 4, the paper's task)")
    p.add_argument("--edges", type=_cli.edges, default=None, help="keep only the first n edges (quick runs)")
    p.add_argument("--seed", type=_cli.seed, default=0, help="seed (default 0)")
    p.add_argument("--out", type=_cli.output_dir, default=Path("runs") / "compare",
                   help="output directory (default runs/compare)")
    p.add_argument("--bo-budget", type=_cli.int_in(1, 100_000), default=100, help="BO evaluations (default 100)")
    p.add_argument("--bo-param", choices=["diag", "tied"], default="diag", help="BO search space (default diag)")
    p.add_argument("--ilc-reps", type=_cli.int_in(1, 1000), default=10, help="ILC l_max (default 10)")
    p.add_argument("--rl-model", type=_cli.existing_file(), default=None,
                   help="a saved SB3 model (scripts/tune.py --agent rl)")
    p.add_argument("--resume", type=_cli.run_dir, default=None, metavar="DIR",
                   help="continue the killed run whose files are in DIR (same flags as that run)")
    p.add_argument("--force", action="store_true",
                   help="start over in a directory holding an earlier run's logs (the old logs are kept beside them)")
    p.add_argument("--bo-seeds", type=_cli.seed, nargs="*", default=[],
                   help="more BO runs with these seeds (independent runs, reported beside Table 1)")
    p.add_argument("--rl-algo", choices=["sac", "td3", "ppo"], default="sac", help="algorithm of --rl-model")
    p.add_argument("--rl-param", choices=["diag", "tied"], default="tied", help="action space of --rl-model")
    add_executor_arguments(p)
    return p


def _fmt(x: float) -> str:
    return f"{x:.3f}" if abs(x) >= 1e-2 or x == 0 else f"{x:.3g}"


def _md(header: list[str], rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out) + "\n"


def _write_table(out: Path, stem: str, header: list[str], rows: list[list[str]]) -> None:
    (out / f"{stem}.md").write_text(_md(header, rows))
    with (out / f"{stem}.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)


def _ilc_convergence(res: TuningResult) -> str:
    s = res.summary
    if s["converged_at_update"] is None:
        return f"not met in {s['n_update_repetitions']} updates (+{s['n_sensitivity_runs']} sensitivity runs)"
    return (f"targets met after {s['converged_at_update']} updates (+{s['n_sensitivity_runs']} sensitivity runs; "
            f"evaluation {res.converged_at_evaluation}); {len(res.evaluations)} evaluations in all")


def _held(res: TuningResult) -> Evaluation:
    """The law repetition whose weights the ILC run holds."""
    law = [ev for ev in res.evaluations if ev.purpose != "sensitivity"]
    return next((ev for ev in reversed(law) if ev.weights == res.final_weights), law[-1])


def table1(
    ilcs: dict[str, TuningResult], bo: TuningResult, rl: TuningResult | None
) -> tuple[list[str], list[list[str]]]:
    """The paper's Table 1: BO's best (Ctrl. 1) against the held weights of each ILC run (Ctrl. 2), and RL."""
    bo_best = bo.best
    assert bo_best is not None
    cols: list[tuple[str, Evaluation]] = [("BO (Ctrl. 1)", bo_best)]
    cols += [(f"{name} (Ctrl. 2)", _held(res)) for name, res in ilcs.items()]
    if rl is not None:
        cols.append(("RL", rl.evaluations[-1]))
    n_ilc = len(ilcs)
    header = ["KPI", *[c[0] for c in cols], *[f"Change {name} vs BO [%]" for name in ilcs]]
    conv = [f"offline ({len(bo.evaluations)} evaluations; targets first met at {bo.converged_at_evaluation})"]
    conv += [_ilc_convergence(res) for res in ilcs.values()]
    if rl is not None:
        met = next((ev.index - 1 for ev in rl.evaluations if ev.targets_met), None)
        conv.append(f"{met} policy repetitions" if met is not None else "not met")
    n_bo = len(bo.evaluations)
    changes = []
    for res in ilcs.values():
        n = len(res.evaluations) if res.converged_at_evaluation is None else res.converged_at_evaluation
        changes.append(f"{100 * (n - n_bo) / n_bo:+.2f} (evaluations to meet the targets)")
    rows = [["Convergence (repetitions)", *conv, *changes]]
    for label, key in [
        ("RMSE [mm]", "rmse_mm"), ("Max error [mm]", "max_error_mm"), ("Mean error [mm]", "mean_error_mm"),
        ("Control effort [rad/s]", "control_effort"), ("RMS control (rms du) [rad/s]", "rms_du"),
        ("Saturation ratio", "sat_ratio"), ("Computation time [ms/step]", "solve_time_ms_mean"),
    ]:
        vals = [float(ev.kpi.get(key, ev.timing.get(key, float("nan")))) for _, ev in cols]
        ch = [f"{100 * (v - vals[0]) / vals[0]:+.2f}" if vals[0] else "n/a" for v in vals[1 : 1 + n_ilc]]
        rows.append([label, *[_fmt(v) for v in vals], *ch])
    rows.append(["Targets met", *[str(ev.targets_met) for _, ev in cols], *[""] * n_ilc])
    return header, rows


Table = tuple[list[str], list[list[str]]]


def tables23(ilc: TuningResult, bo: TuningResult) -> tuple[Table, Table]:
    """Tables 2 (Q) and 3 (R): BO's fixed weights and ILC's weights per repetition."""
    assert bo.best is not None
    reps = [ev for ev in ilc.evaluations if ev.purpose != "sensitivity"]
    header = ["Weight", "BO (fixed)"]
    header += [f"ILC rep {i + 1} ({ev.purpose}, eval {ev.index}{', met' if ev.targets_met else ''})"
               for i, ev in enumerate(reps)]
    best = bo.best

    def rows(key: str, n: int) -> list[list[str]]:
        out = [[f"{key}_{i + 1}{i + 1}", f"{best.weights[key][i]:.4g}", *[f"{ev.weights[key][i]:.4g}" for ev in reps]]
               for i in range(n)]
        effort = [f"{ev.kpi['control_effort']:.2f}" for ev in reps]
        out.append(["Control effort", f"{best.kpi['control_effort']:.2f}", *effort])
        return out

    return (header, rows("Q", 3)), (header, rows("R", 6))


def figures(out: Path, trajs: dict[str, dict[str, Any]]) -> list[Path]:
    """Figures 1-3 (TCP x/y/z, joint positions, joint velocities) of every controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    first = next(iter(trajs.values()))
    t = np.asarray(first["t"])
    styles = {"BO": "-", "ILC": "--", "ILC refined": "-.", "RL": ":"}
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for i, ax in enumerate(axes):
        ax.plot(t, 1e3 * np.asarray(first["p_ref"])[:, i], "k-", lw=2.5, alpha=0.35, label="reference")
        for name, tr in trajs.items():
            ax.plot(np.asarray(tr["t"]), 1e3 * np.asarray(tr["p_meas"])[:, i], styles.get(name, "-"), lw=1, label=name)
        ax.set_ylabel(f"p_{'xyz'[i]} [mm]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", ncol=4)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle("Fig. 1: end-effector position tracking")
    fig.tight_layout()
    paths.append(out / "fig1_ee_tracking.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    for key, ref_key, label, fname, title in [
        ("q", "q_ref", "q", "fig2_joint_positions.png", "Fig. 2: joint positions"),
        ("qd", None, "qd", "fig3_joint_velocities.png", "Fig. 3: joint velocities"),
    ]:
        fig, axes = plt.subplots(3, 2, figsize=(10, 7), sharex=True)
        for j, ax in enumerate(axes.T.reshape(-1)):
            if ref_key is not None:
                ax.plot(t, np.asarray(first[ref_key])[:, j], "k-", lw=2.5, alpha=0.35, label="reference")
            for name, tr in trajs.items():
                ax.plot(np.asarray(tr["t"]), np.asarray(tr[key])[:, j], styles.get(name, "-"), lw=1, label=name)
            ax.set_ylabel(f"{label}_{j + 1} [{'rad' if key == 'q' else 'rad/s'}]")
            ax.grid(alpha=0.3)
        axes[0, 0].legend(loc="best", fontsize=8)
        for ax in axes[-1]:
            ax.set_xlabel("t [s]")
        fig.suptitle(title)
        fig.tight_layout()
        paths.append(out / fname)
        fig.savefig(paths[-1], dpi=120)
        plt.close(fig)
    return paths


def convergence_plot(out: Path, results: dict[str, TuningResult]) -> Path:
    """Cost of every evaluation (all purposes) and best-so-far per tuner."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 5))
    markers = {"initial": "s", "sensitivity": "x", "update": "o", "bo": ".", "rl": "^"}
    for k, (name, res) in enumerate(results.items()):
        color = f"C{k}"
        idx = np.array([ev.index for ev in res.evaluations])
        cost = np.array([ev.cost for ev in res.evaluations])
        best = np.minimum.accumulate(cost)
        ax.plot(idx, best, "-", color=color, lw=1.5, label=f"{name}: best so far")
        for purpose, m in markers.items():
            sel = [i for i, ev in enumerate(res.evaluations) if ev.purpose == purpose]
            if sel:
                ax.plot(idx[sel], cost[sel], m, color=color, ms=5, alpha=0.7, ls="none", label=f"{name}: {purpose}")
        met = [i for i, ev in enumerate(res.evaluations) if ev.targets_met]
        if met:
            ax.plot(idx[met], cost[met], "o", mfc="none", mec="k", ms=9, ls="none")
    ax.set_yscale("log")
    ax.set_xlabel("evaluation (closed-loop repetitions, all purposes)")
    ax.set_ylabel("cost = -reward = sum e_i^2")
    ax.set_title("Convergence (black rings: all targets met)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    path = out / "convergence.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    """Run the comparison; returns the exit status (0)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    check_executor_arguments(parser, args)
    _cli.check_env(parser, {"--layers": ("layers", args.layers), "--edges": ("edges", args.edges)})
    if args.resume is not None and args.out != args.resume and args.out != parser.get_default("out"):
        parser.error("--resume DIR continues the run in DIR: do not give another --out")
    out: Path = args.resume or args.out
    with hold_run_dir(out, "compare", on_busy=parser.error):  # one writer per run directory
        return _run(parser, args, out)


def _run(parser: argparse.ArgumentParser, args: argparse.Namespace, out: Path) -> int:
    """Run the tuners and write the tables and figures (the caller holds ``out``)."""
    from agents.bo import BOConfig
    from agents.ilc import ILCConfig

    base = {"script": "compare", "seed": args.seed, "env": {"layers": args.layers, "edges": args.edges}}

    env_kwargs = {"layers": args.layers, "edges": args.edges}
    specs = [("ILC", "ilc", asdict(ILCConfig(l_max=args.ilc_reps, stop_on_targets=True)), args.seed, None,
              "candidates"),
             ("ILC refined", "ilc", asdict(ILCConfig(l_max=args.ilc_reps, stop_on_targets=False)), args.seed, None,
              "candidates"),
             ("BO", "bo", asdict(BOConfig(param=args.bo_param)), args.seed, args.bo_budget, "best")]
    specs += [(f"BO seed {s}", "bo", asdict(BOConfig(param=args.bo_param)), s, args.bo_budget, "best")
              for s in args.bo_seeds if s != args.seed]
    tasks = []
    for name, kind, cfg, seed, budget, keep in specs:
        header = {**base, "tuner": name, "seed": seed, "budget": budget, "config": jsonable(cfg)}
        stem = name.replace(" ", "_")
        try:
            log = open_run_log(out / "logs", f"{stem}.jsonl", header, resume=args.resume is not None, force=args.force)
        except ValueError as exc:
            parser.error(str(exc))
        tasks.append(TuningTask(name=name, tuner=kind, config=cfg, env_kwargs=env_kwargs, seed=seed, budget=budget,
                                log_path=str(log.path), log_header=header, keep=keep,
                                trajectories=str(out / "trajectories" / stem)))
    print("building TetraWinding-v0 (a new configuration plans its reference and compiles the NMPC once, "
          "about 30 s for the default task; cached on disk afterwards)", flush=True)
    bar = tqdm(total=len(tasks), desc="tuning runs (" + ", ".join(t.name for t in tasks) + ")", unit="run",
               dynamic_ncols=True)
    with executor_from_arguments(args, parser) as executor:
        done = run_tasks(executor, run_tuning_task, tasks, progress=lambda: bar.update(1))
    bar.close()
    results: dict[str, TuningResult] = {d["name"]: TuningResult.from_dict(d["result"]) for d in done}
    kept = {d["name"]: d["trajectories"] for d in done}
    trajs: dict[str, dict[str, Any]] = {}
    for name in ("ILC", "ILC refined"):
        path = kept[name].get(str(_held(results[name]).index)) or kept[name].get(_held(results[name]).index)
        trajs[name] = load_trajectory(path) if path else {}
    best_path = next(iter(kept["BO"].values()), None)
    trajs["BO"] = load_trajectory(best_path) if best_path else {}
    rl_res = None
    if args.rl_model is not None:
        from agents.rl import RLConfig, RLTuner

        env = gym.make("TetraWinding-v0", **env_kwargs)
        try:
            tuner = RLTuner.load(args.rl_model, RLConfig(algo=args.rl_algo, param=args.rl_param))
            last: dict[str, Any] = {}

            def keep_last(ev: Evaluation, info: dict[str, Any]) -> bool:
                last["trajectory"] = info.get("trajectory", {})
                return True

            rl_res = tuner.run(env, callback=keep_last, seed=args.seed)
        finally:
            env.close()
        results["RL"] = rl_res
        trajs["RL"] = last.get("trajectory", {})
    extra_bo = {name: res for name, res in results.items() if name.startswith("BO seed")}
    bo = results["BO"]
    h, rows = table1({"ILC": results["ILC"], "ILC refined": results["ILC refined"]}, bo, rl_res)
    _write_table(out, "table1_performance", h, rows)
    (q_tab, r_tab) = tables23(results["ILC refined"], bo)
    _write_table(out, "table2_q", *q_tab)
    _write_table(out, "table3_r", *r_tab)
    figs = figures(out, {name: trajs[name] for name in ("BO", "ILC", "ILC refined", "RL") if name in trajs})
    conv = convergence_plot(out, {k: v for k, v in results.items() if k not in extra_bo})
    write_json(out / "compare.json", {
        "env": {"layers": args.layers, "edges": args.edges}, "seed": args.seed,
        "results": {name: res.to_dict() for name, res in results.items()},
    })
    evs_csv = out / "evaluations.csv"
    # one CSV, the tuner in the first column
    with evs_csv.open("w") as f:
        for n, (name, res) in enumerate(results.items()):
            tmp = out / f".{name}.csv"
            write_evaluations_csv(tmp, res.evaluations, {"agent": name})
            lines = tmp.read_text().splitlines(keepends=True)
            f.writelines(lines if n == 0 else lines[1:])
            tmp.unlink()
    for name, res in results.items():
        print(f"\n== {name}: {len(res.evaluations)} evaluations, targets first met at {res.converged_at_evaluation}")
        shown = res.evaluations if name != "BO" else [e for e in res.evaluations if e is res.best or e.index <= 3]
        print(kpi_table(shown))
        print("final weights:\n" + weights_text(res.final_weights))
    if extra_bo:
        lines = []
        for res in [results["BO"], *extra_bo.values()]:
            best = res.best
            rmse = f"{best.kpi['rmse_mm']:.3f} mm (evaluation {best.index})" if best else "-"
            lines.append(f"seed {res.seed}: first met at {res.converged_at_evaluation}, best RMSE {rmse}")
        print("\nBO over seeds: " + "; ".join(lines))
    print("\nTable 1\n" + _md(h, rows))
    print("Table 2 (Q)\n" + _md(*q_tab))
    print("Table 3 (R)\n" + _md(*r_tab))
    print("written:", ", ".join(str(p) for p in [*figs, conv, out / "compare.json", evs_csv]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
