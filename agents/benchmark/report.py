"""The benchmark's outputs: the per-tuner-and-scenario table, CSV files and one picture per scenario."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.benchmark.metrics import aggregate

#: Columns of the Markdown table: (metric, header, format).
TABLE: tuple[tuple[str, str, str], ...] = (
    ("yield", "yield", "{:.2f}"),
    ("first_met", "first met (rep)", "{:.1f}"),
    ("mean_recovery", "recovery (reps)", "{:.1f}"),
    ("unrecovered", "unrecovered", "{:.1f}"),
    ("mean_rmse_mm", "mean RMSE mm", "{:.3g}"),
    ("max_rmse_mm", "max RMSE mm", "{:.3g}"),
    ("mean_effort", "effort rad/s", "{:.0f}"),
)


def _cell(stats: dict[str, Any], fmt: str) -> str:
    if stats["mean"] is None:
        return "-"
    text = fmt.format(stats["mean"])
    if stats["n"] > 1:
        text += " ± " + fmt.format(stats["std"])
    if stats["n"] < stats["of"]:
        text += f" ({stats['n']}/{stats['of']})"
    return text


def summarise(episodes: Sequence[dict[str, Any]], offline_cost: dict[str, int]) -> list[dict[str, Any]]:
    """One row per (scenario, tuner), in the order they first appear: the aggregates over seeds."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for ep in episodes:
        groups.setdefault((ep["scenario"], ep["tuner"]), []).append(ep)
    rows = []
    for (scenario, tuner), eps in groups.items():
        rows.append({"scenario": scenario, "tuner": tuner, "seeds": [ep["seed"] for ep in eps],
                     "offline_repetitions": offline_cost.get(tuner, 0),
                     "stats": aggregate([ep["metrics"] for ep in eps])})
    return rows


def markdown_table(rows: Sequence[dict[str, Any]]) -> str:
    """The benchmark table (docs/benchmark.md): mean ± std over the seeds (a count when some seeds have no value)."""
    head = ["scenario", "tuner", *(h for _, h, _ in TABLE), "offline reps"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        cells = [row["scenario"], row["tuner"], *(_cell(row["stats"][m], f) for m, _, f in TABLE),
                 str(row["offline_repetitions"])]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def yield_matrix(rows: Sequence[dict[str, Any]]) -> str:
    """The yields at a glance: one row per tuner, one column per scenario (mean over the seeds), the mean
    over the scenarios, and the repetitions the tuner's offline work cost."""
    scenarios = list(dict.fromkeys(row["scenario"] for row in rows))
    tuners = list(dict.fromkeys(row["tuner"] for row in rows))
    cell = {(row["tuner"], row["scenario"]): row for row in rows}
    head = ["tuner", *scenarios, "mean", "offline reps"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for tuner in tuners:
        yields = [cell[(tuner, s)]["stats"]["yield"]["mean"] if (tuner, s) in cell else None for s in scenarios]
        known = [y for y in yields if y is not None]
        offline = next(cell[(tuner, s)]["offline_repetitions"] for s in scenarios if (tuner, s) in cell)
        lines.append("| " + " | ".join([tuner, *("-" if y is None else f"{y:.2f}" for y in yields),
                                        f"{np.mean(known):.2f}" if known else "-", str(offline)]) + " |")
    return "\n".join(lines) + "\n"


#: Tilt beyond which a repetition is not a part a winding engineer accepts (``TetraWinding-v1``'s target, deg).
PART_TILT_DEG = 5.0


def met_but_not_a_part(episodes: Sequence[dict[str, Any]], tilt_deg: float = PART_TILT_DEG) -> dict[str, Any]:
    """Of the repetitions that met every target, how many collide or tilt the nozzle past ``tilt_deg``.

    A collision is a negative core or self clearance (``core_clearance_min_mm``, ``self_clearance_min_mm``:
    a penetration depth). On ``TetraWinding-v0`` this counts the "met" repetitions that are no good part; on
    ``TetraWinding-v1``, whose targets hold the tilt and a collision never meets them, both counts are 0.

    Returns:
        ``{"met", "collide", "tilt_past", "either", "tilt_deg"}`` over every episode, and the same per tuner
        under ``"per_tuner"``. Repetitions without the clearance KPIs (logs of before) are not counted.
    """
    def count(evs: list[dict[str, Any]]) -> dict[str, int]:
        met = [ev["kpi"] for ev in evs if ev["targets_met"] and "core_clearance_min_mm" in ev["kpi"]]
        collide = [min(k["core_clearance_min_mm"], k["self_clearance_min_mm"]) < 0.0 for k in met]
        tilt = [k["tilt_max_deg"] > tilt_deg for k in met]
        return {"met": len(met), "collide": sum(collide), "tilt_past": sum(tilt),
                "either": sum(c or t for c, t in zip(collide, tilt, strict=True))}

    tuners = list(dict.fromkeys(ep["tuner"] for ep in episodes))
    per = {t: count([ev for ep in episodes if ep["tuner"] == t for ev in ep["evaluations"]]) for t in tuners}
    return {**count([ev for ep in episodes for ev in ep["evaluations"]]), "tilt_deg": tilt_deg, "per_tuner": per}


def part_check_text(check: dict[str, Any]) -> str:
    """:func:`met_but_not_a_part` in one line."""
    return (f"of {check['met']} repetitions meeting every target, {check['collide']} collide (negative core or "
            f"self clearance) and {check['tilt_past']} tilt the nozzle past {check['tilt_deg']:g} deg "
            f"({check['either']} either)")


def write_csvs(out: Path, episodes: Sequence[dict[str, Any]]) -> tuple[Path, Path]:
    """``episodes.csv`` (one row per episode, its metrics) and ``repetitions.csv`` (one row per repetition)."""
    keys = ("yield", "first_met", "mean_recovery", "unrecovered", "mean_rmse_mm", "max_rmse_mm", "mean_max_error_mm",
            "mean_effort", "aborted", "evaluations")
    ep_path, rep_path = out / "episodes.csv", out / "repetitions.csv"
    with ep_path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["tuner", "scenario", "seed", *keys, "changes", "recoveries"])
        for ep in episodes:
            m = ep["metrics"]
            w.writerow([ep["tuner"], ep["scenario"], ep["seed"], *(m[k] for k in keys),
                        " ".join(map(str, m["changes"])), " ".join(map(str, m["recoveries"]))])
    with rep_path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["tuner", "scenario", "seed", "index", "purpose", "targets_met", "rmse_mm", "max_error_mm",
                    "rms_du", "sat_ratio", "control_effort", "Q_mean", "R_mean", "product", "abrupt_change",
                    "aborted", "payload_mass", "thread_tension", "servo_bandwidth_mean", "viscous_mean",
                    "coulomb_mean"])
        for ep in episodes:
            for ev in ep["evaluations"]:
                k, info = ev["kpi"], ev.get("info", {})
                c = info.get("conditions", {})
                w.writerow([ep["tuner"], ep["scenario"], ep["seed"], ev["index"], ev["purpose"], int(ev["targets_met"]),
                            k.get("rmse_mm"), k.get("max_error_mm"), k.get("rms_du"), k.get("sat_ratio"),
                            k.get("control_effort"), float(np.mean(ev["weights"]["Q"])),
                            float(np.mean(ev["weights"]["R"])), info.get("product"),
                            int(bool(info.get("abrupt_change"))),
                            int(bool(info.get("aborted"))), c.get("payload_mass"), c.get("thread_tension"),
                            float(np.mean(c["servo_bandwidth"])) if "servo_bandwidth" in c else None,
                            float(np.mean(c["viscous_friction"])) if "viscous_friction" in c else None,
                            float(np.mean(c["coulomb_friction"])) if "coulomb_friction" in c else None])
    return ep_path, rep_path


def _condition_series(evaluations: Sequence[dict[str, Any]]) -> dict[str, np.ndarray]:
    """The conditions that change over an episode, each as a series (per-joint fields: their mean)."""
    series: dict[str, list[float]] = {}
    for ev in evaluations:
        for key, value in ev.get("info", {}).get("conditions", {}).items():
            series.setdefault(key, []).append(float(np.mean(value)))
    return {k: np.array(v) for k, v in series.items() if np.ptp(v) > 0}


def plot_scenario(path: Path, scenario: str, episodes: Sequence[dict[str, Any]], rmse_target_mm: float = 1.0,
                  max_error_target_mm: float = 2.0) -> Path:
    """RMSE and max error per repetition for each tuner (median over seeds, min-max band), the targets as
    lines, and the changing conditions of the first seed on a second axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_tuner: dict[str, list[dict[str, Any]]] = {}
    for ep in episodes:
        by_tuner.setdefault(ep["tuner"], []).append(ep)
    fig, axes = plt.subplots(2, 1, figsize=(10, 7.5), sharex=True)
    for k, (tuner, eps) in enumerate(by_tuner.items()):
        for ax, col, tgt in ((axes[0], 0, rmse_target_mm), (axes[1], 3, max_error_target_mm)):
            values = np.array([[(ev["e"][col] + 1.0) * tgt for ev in ep["evaluations"]] for ep in eps])
            reps = np.arange(1, values.shape[1] + 1)
            style = "-o" if k < 10 else "--s"  # ten colours in the cycle: the next tuners get another line style
            ax.plot(reps, np.median(values, axis=0), style, ms=3, color=f"C{k % 10}", label=tuner, lw=1.2)
            if len(eps) > 1:
                ax.fill_between(reps, values.min(axis=0), values.max(axis=0), color=f"C{k % 10}", alpha=0.12)
    for ax, tgt, label in ((axes[0], rmse_target_mm, "RMSE [mm]"), (axes[1], max_error_target_mm, "max error [mm]")):
        ax.axhline(tgt, color="k", ls="--", lw=1, label="target")
        ax.set_yscale("log")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, which="both")
    first = sorted(episodes, key=lambda ep: ep["seed"])[0]
    twin = axes[0].twinx()
    series = _condition_series(first["evaluations"])
    for j, (key, values) in enumerate(series.items()):
        twin.plot(np.arange(1, len(values) + 1), values / max(abs(values[0]), 1e-12) if values[0] else values,
                  color="0.4", ls=(0, (1, 1 + j)), lw=1.5, label=f"{key} (seed {first['seed']})")
    products = [ev.get("info", {}).get("product") for ev in first["evaluations"]]
    for i in range(1, len(products)):
        if products[i] != products[i - 1]:
            for ax in axes:
                ax.axvline(i + 1, color="0.3", lw=1, ls=":")
            twin.annotate(f"product: {products[i]}", (i + 1, 0.98), xycoords=("data", "axes fraction"), fontsize=8,
                          va="top")
    if series:
        twin.set_ylabel("condition / its value at repetition 1")
        twin.legend(loc="upper right", fontsize=7)
    axes[0].legend(loc="upper left", fontsize=7, ncol=2)
    axes[1].set_xlabel("repetition of the episode (every repetition counts)")
    fig.suptitle(f"scenario {scenario}: median over seeds {sorted({ep['seed'] for ep in episodes})}, band min-max")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
