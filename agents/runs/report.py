"""Writing tuning results: JSON, a CSV of the evaluations, and plain-text tables (used by the scripts)."""

from __future__ import annotations

import csv
import json
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from agents.base import ERROR_NAMES, Evaluation, TuningResult, jsonable

#: KPI columns of the CSV and the tables, in order.
KPI_COLUMNS: tuple[str, ...] = (
    "rmse_mm", "max_error_mm", "mean_error_mm", "rms_du", "sat_ratio", "control_effort",
    "solve_time_ms_mean", "solve_time_ms_p99", "solver_failures",
)


def write_json(path: str | Path, data: Any) -> Path:
    """``json.dump`` with numpy types converted; creates the parent directory."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(jsonable(data), indent=2))
    return p


def _error_names(evaluations: Sequence[Evaluation]) -> tuple[str, ...]:
    """Names of the e columns: those an evaluation kept (``info["error_names"]``, v1), else v0's."""
    for ev in evaluations:
        names = ev.info.get("error_names")
        if names:
            return tuple(str(n) for n in names)
    n = max((len(ev.e) for ev in evaluations), default=len(ERROR_NAMES))
    return tuple(ERROR_NAMES) + tuple(f"e{i + 1}" for i in range(len(ERROR_NAMES), n))


def write_evaluations_csv(
    path: str | Path, evaluations: Iterable[Evaluation], extra: dict[str, Any] | None = None
) -> Path:
    """One row per evaluation: index, purpose, episode, targets_met, cost, e, KPIs, Q1..Q3, R1..R6
    (and ``w_axis``, ``w_posture`` when the weights carry the pose, ``TetraWinding-v1``)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    evs = list(evaluations)
    pose = any("pose" in ev.weights for ev in evs)
    head = [*(extra or {}).keys(), "index", "purpose", "episode", "targets_met", "cost", *_error_names(evs),
            *KPI_COLUMNS]
    head += [f"Q{i + 1}" for i in range(3)] + [f"R{i + 1}" for i in range(6)]
    head += ["w_axis", "w_posture"] if pose else []
    with p.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(head)
        for ev in evs:
            row = [*(extra or {}).values(), ev.index, ev.purpose, ev.episode, int(ev.targets_met), f"{ev.cost:.6g}"]
            row += [f"{x:.6g}" for x in ev.e]
            row += [ev.kpi.get(k, ev.timing.get(k, "")) for k in KPI_COLUMNS]
            row += [f"{x:.6g}" for x in ev.weights["Q"]] + [f"{x:.6g}" for x in ev.weights["R"]]
            row += [f"{x:.6g}" for x in ev.weights.get("pose", ())] if pose else []
            w.writerow(row)
    return p


def kpi_table(evaluations: Sequence[Evaluation]) -> str:
    """A fixed-width table of the KPIs per repetition (purpose marked, met targets starred).

    When the evaluations carry the pose weights (``TetraWinding-v1``), the table adds what the part
    is judged on beyond tracking: the largest nozzle tilt (degrees) and the smallest core clearance (mm).
    """
    part = any("pose" in ev.weights for ev in evaluations)
    extra = f" {'tilt deg':>8} {'clear mm':>8}" if part else ""
    lines = [
        f"{'#':>3} {'purpose':<11} {'Q (mean)':>10} {'R (mean)':>10} {'RMSE mm':>9} {'max mm':>8} "
        f"{'rms du':>8} {'sat':>6} {'effort':>9} {'fail':>4}{extra} {'cost':>10}  met"
    ]
    for ev in evaluations:
        k = ev.kpi
        q = sum(ev.weights["Q"]) / len(ev.weights["Q"])
        r = sum(ev.weights["R"]) / len(ev.weights["R"])
        cells = f" {k.get('tilt_max_deg', float('nan')):>8.2f} {k.get('core_clearance_min_mm', float('nan')):>8.2f}" \
            if part else ""
        lines.append(
            f"{ev.index:>3} {ev.purpose:<11} {q:>10.4g} {r:>10.4g} {k['rmse_mm']:>9.3f} {k['max_error_mm']:>8.3f} "
            f"{k['rms_du']:>8.4f} {k['sat_ratio']:>6.3f} {k['control_effort']:>9.1f} {int(k['solver_failures']):>4d}"
            f"{cells} {ev.cost:>10.4g}  {'*' if ev.targets_met else ''}"
        )
    return "\n".join(lines)


def weights_text(weights: dict[str, list[float]]) -> str:
    """``diag Q = [...]`` / ``diag R = [...]`` on two lines (a third, ``pose = [w_axis, w_posture]``, on v1)."""
    q = ", ".join(f"{x:.4g}" for x in weights["Q"])
    r = ", ".join(f"{x:.4g}" for x in weights["R"])
    text = f"diag Q = [{q}]\ndiag R = [{r}]"
    if "pose" in weights:
        text += "\npose [w_axis, w_posture] = [" + ", ".join(f"{x:.4g}" for x in weights["pose"]) + "]"
    return text


def save_result(result: TuningResult, out_dir: str | Path, stem: str = "result") -> tuple[Path, Path]:
    """``<out>/<stem>.json`` and ``<out>/<stem>_evaluations.csv``."""
    out = Path(out_dir)
    j = write_json(out / f"{stem}.json", result.to_dict())
    c = write_evaluations_csv(out / f"{stem}_evaluations.csv", result.evaluations, {"agent": result.agent})
    return j, c
