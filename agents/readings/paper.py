"""The paper's comparison (its results section): BO against the iterative law, Tables 1-3, Figures 1-3.

:func:`prepare_comparison` opens a run log per tuning run of a :class:`ComparisonConfig` (``ILC``: the
law with its stop rule; ``ILC refined``: the law for all of its repetitions; ``BO``, and more BO seeds)
and returns the runs as :class:`~agents.runs.jobs.TuningJob`; :func:`run_comparison` runs them on an
executor (and a trained RL policy if one is given), then writes the tables (:func:`table1`,
:func:`tables23`, as Markdown and CSV), the figures (:func:`figures`, :func:`convergence_plot`),
``compare.json`` and ``evaluations.csv``. ``python scripts/compare.py`` (:mod:`agents.cli.compare`)
is the command line; its ``--help`` lists the files.

The paper's tables are ``TetraWinding-v0``'s; :attr:`ComparisonConfig.env_id` runs the same comparison
on ``TetraWinding-v1`` (Tables 2-3 list diag Q and diag R; the pose weights of every run are in
``compare.json``), recorded in ``compare.json`` and in each run log's header.
"""

from __future__ import annotations

import csv
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.base import Evaluation, TuningResult, jsonable
from agents.runs.jobs import TuningJob, load_trajectory, run_tuning_job
from agents.runs.log import open_run_log
from agents.runs.progress import BarFactory, Echo, log_line, no_bar
from agents.runs.report import kpi_table, weights_text, write_evaluations_csv, write_json
from agents.runs.tuning import building_message, check_resumed_env, with_env_id
from winding_env.parallel import run_jobs
from winding_env.parallel.jobs import DEFAULT_ENV_ID, check_env_id

Table = tuple[list[str], list[list[str]]]



def _fmt(x: float) -> str:
    return f"{x:.3f}" if abs(x) >= 1e-2 or x == 0 else f"{x:.3g}"


def markdown(header: list[str], rows: list[list[str]]) -> str:
    """A Markdown table."""
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out) + "\n"


def write_table(out: Path, stem: str, header: list[str], rows: list[list[str]]) -> None:
    """``<stem>.md`` and ``<stem>.csv`` in ``out``."""
    (out / f"{stem}.md").write_text(markdown(header, rows))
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


def held(res: TuningResult) -> Evaluation:
    """The law repetition whose weights the ILC run holds."""
    law = [ev for ev in res.evaluations if ev.purpose != "sensitivity"]
    return next((ev for ev in reversed(law) if ev.weights == res.final_weights), law[-1])


def table1(ilcs: dict[str, TuningResult], bo: TuningResult, rl: TuningResult | None) -> Table:
    """The paper's Table 1: BO's best (Ctrl. 1) against the held weights of each ILC run (Ctrl. 2), and RL."""
    bo_best = bo.best
    assert bo_best is not None
    cols: list[tuple[str, Evaluation]] = [("BO (Ctrl. 1)", bo_best)]
    cols += [(f"{name} (Ctrl. 2)", held(res)) for name, res in ilcs.items()]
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


# ---------------------------------------------------------------------------------------------- the run
@dataclass(frozen=True)
class ComparisonConfig:
    """What the comparison runs (the flags of ``scripts/compare.py``).

    Attributes:
        layers: Winding layers of the task.
        edges: Keep only the first ``edges`` edges (None: all).
        seed: Seed of the ILC runs, the BO run and the RL policy's episode.
        bo_budget: BO evaluations.
        bo_param: BO's search space (``"diag"`` or ``"tied"``).
        ilc_reps: The law's ``l_max``.
        bo_seeds: More BO runs with these seeds (reported beside Table 1).
        rl_model: A saved SB3 policy to add, or None.
        rl_algo: Its algorithm.
        rl_param: Its action space.
        env_id: The registered env of every run (the paper's: ``TetraWinding-v0``).
    """

    layers: int = 4
    edges: int | None = None
    seed: int = 0
    bo_budget: int = 100
    bo_param: str = "diag"
    ilc_reps: int = 10
    bo_seeds: tuple[int, ...] = field(default=())
    rl_model: Path | None = None
    rl_algo: str = "sac"
    rl_param: str = "tied"
    env_id: str = DEFAULT_ENV_ID

    def __post_init__(self) -> None:
        check_env_id(self.env_id)

    @property
    def env_kwargs(self) -> dict[str, Any]:
        """``gym.make`` keywords of the task."""
        return {"layers": self.layers, "edges": self.edges}


def prepare_comparison(config: ComparisonConfig, out: Path, resume: bool = False,
                       force: bool = False) -> list[TuningJob]:
    """Open the run log of every tuning run in ``out/logs`` (``out`` is created) and return the runs.

    Args:
        config: The comparison.
        out: The run directory.
        resume: Continue the logs there (the flags must match those of the run that wrote them).
        force: Start over in a directory holding an earlier run's logs (they are kept beside).

    Raises:
        ValueError: If a log there belongs to another run or env, or is there and neither ``resume`` nor
            ``force``.
    """
    from agents.bo import BOConfig
    from agents.ilc import ILCConfig

    if resume:
        check_resumed_env(out / "logs" / "ILC.jsonl", config.env_id, out)
    out.mkdir(parents=True, exist_ok=True)
    base = with_env_id({"script": "compare", "seed": config.seed, "env": config.env_kwargs}, config.env_id)
    specs = [("ILC", "ilc", asdict(ILCConfig.paper(l_max=config.ilc_reps, stop_on_targets=True)), config.seed, None,
              "candidates"),
             ("ILC refined", "ilc", asdict(ILCConfig.paper(l_max=config.ilc_reps, stop_on_targets=False)), config.seed,
              None, "candidates"),
             ("BO", "bo", asdict(BOConfig(param=config.bo_param)), config.seed, config.bo_budget, "best")]
    specs += [(f"BO seed {s}", "bo", asdict(BOConfig(param=config.bo_param)), s, config.bo_budget, "best")
              for s in config.bo_seeds if s != config.seed]
    tasks = []
    for name, kind, cfg, seed, budget, keep in specs:
        header = {**base, "tuner": name, "seed": seed, "budget": budget, "config": jsonable(cfg)}
        stem = name.replace(" ", "_")
        log = open_run_log(out / "logs", f"{stem}.jsonl", header, resume=resume, force=force)
        tasks.append(TuningJob(name=name, tuner=kind, config=cfg, env_kwargs=config.env_kwargs, seed=seed,
                                budget=budget, log_path=str(log.path), log_header=header, keep=keep,
                                trajectories=str(out / "trajectories" / stem), env_id=config.env_id))
    return tasks


def _rl_run(config: ComparisonConfig) -> tuple[TuningResult, dict[str, Any]]:
    """The RL policy's run on the task and the trajectory of its last repetition."""
    import gymnasium as gym

    import winding_env  # noqa: F401  (registers the id)
    from agents.rl import RLConfig, RLTuner

    assert config.rl_model is not None
    env = gym.make(config.env_id, **config.env_kwargs)
    try:
        tuner = RLTuner.load(config.rl_model, RLConfig(algo=config.rl_algo, param=config.rl_param))
        last: dict[str, Any] = {}

        def keep_last(ev: Evaluation, info: dict[str, Any]) -> bool:
            last["trajectory"] = info.get("trajectory", {})
            return True

        result = tuner.run(env, callback=keep_last, seed=config.seed)
    finally:
        env.close()
    return result, last.get("trajectory", {})


def _write_evaluations(path: Path, results: dict[str, TuningResult]) -> None:
    """One CSV of every evaluation, the tuner in the first column."""
    with path.open("w") as f:
        for n, (name, res) in enumerate(results.items()):
            tmp = path.parent / f".{name}.csv"
            write_evaluations_csv(tmp, res.evaluations, {"agent": name})
            lines = tmp.read_text().splitlines(keepends=True)
            f.writelines(lines if n == 0 else lines[1:])
            tmp.unlink()


def run_comparison(config: ComparisonConfig, tasks: list[TuningJob], executor: Any, out: Path,
                   echo: Echo = log_line, bar: BarFactory = no_bar) -> dict[str, TuningResult]:
    """Run the tuning runs of :func:`prepare_comparison` on ``executor``; write the tables, figures and results.

    Args:
        config: The comparison.
        tasks: From :func:`prepare_comparison` (on the same ``out``).
        executor: Where the runs go (each run is one job).
        out: The run directory.
        echo: Where the KPI tables of every run, Tables 1-3 and the written paths go.
        bar: The progress bar of the runs.

    Returns:
        The result of every run (and ``"RL"`` with a policy), by name.
    """
    echo(building_message(config.env_id))
    with bar(total=len(tasks), desc="tuning runs (" + ", ".join(t.name for t in tasks) + ")", unit="run") as b:
        done = run_jobs(executor, run_tuning_job, tasks, progress=lambda: b.update(1))
    results: dict[str, TuningResult] = {d["name"]: TuningResult.from_dict(d["result"]) for d in done}
    kept = {d["name"]: d["trajectories"] for d in done}
    trajs: dict[str, dict[str, Any]] = {}
    for name in ("ILC", "ILC refined"):
        path = kept[name].get(str(held(results[name]).index)) or kept[name].get(held(results[name]).index)
        trajs[name] = load_trajectory(path) if path else {}
    best_path = next(iter(kept["BO"].values()), None)
    trajs["BO"] = load_trajectory(best_path) if best_path else {}
    rl_res = None
    if config.rl_model is not None:
        rl_res, trajs["RL"] = _rl_run(config)
        results["RL"] = rl_res
    extra_bo = {name: res for name, res in results.items() if name.startswith("BO seed")}
    bo = results["BO"]
    h, rows = table1({"ILC": results["ILC"], "ILC refined": results["ILC refined"]}, bo, rl_res)
    write_table(out, "table1_performance", h, rows)
    (q_tab, r_tab) = tables23(results["ILC refined"], bo)
    write_table(out, "table2_q", *q_tab)
    write_table(out, "table3_r", *r_tab)
    figs = figures(out, {name: trajs[name] for name in ("BO", "ILC", "ILC refined", "RL") if name in trajs})
    conv = convergence_plot(out, {k: v for k, v in results.items() if k not in extra_bo})
    write_json(out / "compare.json", {
        "env_id": config.env_id, "env": config.env_kwargs, "seed": config.seed,
        "results": {name: res.to_dict() for name, res in results.items()},
    })
    evs_csv = out / "evaluations.csv"
    _write_evaluations(evs_csv, results)
    for name, res in results.items():
        echo(f"\n== {name}: {len(res.evaluations)} evaluations, targets first met at {res.converged_at_evaluation}")
        shown = res.evaluations if name != "BO" else [e for e in res.evaluations if e is res.best or e.index <= 3]
        echo(kpi_table(shown))
        echo("final weights:\n" + weights_text(res.final_weights))
    if extra_bo:
        lines = []
        for res in [results["BO"], *extra_bo.values()]:
            best = res.best
            rmse = f"{best.kpi['rmse_mm']:.3f} mm (evaluation {best.index})" if best else "-"
            lines.append(f"seed {res.seed}: first met at {res.converged_at_evaluation}, best RMSE {rmse}")
        echo("\nBO over seeds: " + "; ".join(lines))
    echo("\nTable 1\n" + markdown(h, rows))
    echo("Table 2 (Q)\n" + markdown(*q_tab))
    echo("Table 3 (R)\n" + markdown(*r_tab))
    echo("written: " + ", ".join(str(p) for p in [*figs, conv, out / "compare.json", evs_csv]))
    return results

