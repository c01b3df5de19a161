"""What a benchmark episode scores: pure functions of its evaluation records.

Every repetition of an episode counts, whatever the tuner ran it for (a sensitivity probe winds a
part too). Per episode (see :func:`episode_metrics`):

* ``yield``: fraction of the episode's repetitions that met every target;
* ``first_met``: 1-based repetition at which the targets were first met (None: never);
* ``recoveries``: for each abrupt change of the scenario (a step, a jump or a product switch,
  ``info["abrupt_change"]``), the repetitions from the change until the targets were met again
  (0: met at the change itself; None: not within the episode); ``mean_recovery`` over the
  recovered ones and ``unrecovered``, the count of the others;
* ``mean_rmse_mm`` and ``max_rmse_mm``: over the repetitions, from the error vector the tuner
  saw (an aborted repetition counts at its abort bound);
* ``mean_max_error_mm``, ``mean_effort``: mean of the max error and of the control effort;
* ``worst_max_error_mm``: the largest max error of the episode;
* ``scrap``: fraction of the repetitions that are scrap (:func:`is_scrap`: a KPI past twice its
  target, an abort, or a collision), whatever the tuner ran them for;
* ``aborted``: repetitions aborted; ``evaluations``: repetitions run (the budget).

The tuner's own compute per repetition is wall-clock, not a function of the records: the episode
runner keeps it beside the metrics (``tuner_ms_per_rep``), so that the metrics stay deterministic.

Aggregates over seeds (:func:`aggregate`) give the mean, the standard deviation and the largest value of
each.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

#: Metrics aggregated over seeds (the table's columns).
METRICS: tuple[str, ...] = ("yield", "scrap", "first_met", "mean_recovery", "unrecovered", "mean_rmse_mm",
                            "max_rmse_mm", "mean_max_error_mm", "worst_max_error_mm", "mean_effort", "aborted",
                            "evaluations")

#: A repetition is scrap when an element of its error vector exceeds this: e = (KPI - target) / target, so 1
#: is a KPI at twice its target (on ``TetraWinding-v1``: a tilt past twice its target, or the nozzle 1 mm into
#: the core, too).
SCRAP_ERROR = 1.0


def is_scrap(ev: dict[str, Any]) -> bool:
    """True if the repetition of an evaluation dict is scrap: any error past :data:`SCRAP_ERROR`, an
    aborted repetition, or a collision (``info["collision"]``, kept in ``TetraWinding-v1``'s records)."""
    info = ev.get("info", {})
    return bool(max(float(x) for x in ev["e"]) > SCRAP_ERROR or info.get("aborted") or info.get("collision"))


def _rmse_mm(ev: dict[str, Any], rmse_target_mm: float) -> float:
    return (float(ev["e"][0]) + 1.0) * rmse_target_mm


def _max_error_mm(ev: dict[str, Any], max_target_mm: float) -> float:
    return (float(ev["e"][3]) + 1.0) * max_target_mm


def episode_metrics(
    evaluations: Sequence[dict[str, Any]], rmse_target_mm: float = 1.0, max_error_target_mm: float = 2.0
) -> dict[str, Any]:
    """The metrics of one episode (module docstring) from its evaluation dicts (``Evaluation.to_dict``).

    Raises:
        ValueError: If there are no evaluations.
    """
    if not evaluations:
        raise ValueError("an episode needs at least one evaluation")
    met = [bool(ev["targets_met"]) for ev in evaluations]
    changes = [i for i, ev in enumerate(evaluations) if ev.get("info", {}).get("abrupt_change")]
    recoveries: list[int | None] = []
    for c in changes:
        later = next((j for j in range(c, len(met)) if met[j]), None)
        recoveries.append(None if later is None else later - c)
    recovered = [r for r in recoveries if r is not None]
    rmse = [_rmse_mm(ev, rmse_target_mm) for ev in evaluations]
    max_errors = [_max_error_mm(ev, max_error_target_mm) for ev in evaluations]
    return {
        "yield": sum(met) / len(met),
        "first_met": next((i + 1 for i, m in enumerate(met) if m), None),
        "changes": [c + 1 for c in changes],
        "recoveries": recoveries,
        "mean_recovery": float(np.mean(recovered)) if recovered else None,
        "unrecovered": sum(r is None for r in recoveries),
        "mean_rmse_mm": float(np.mean(rmse)),
        "max_rmse_mm": float(np.max(rmse)),
        "mean_max_error_mm": float(np.mean(max_errors)),
        "worst_max_error_mm": float(np.max(max_errors)),
        "scrap": sum(is_scrap(ev) for ev in evaluations) / len(evaluations),
        "mean_effort": float(np.mean([float(ev["kpi"].get("control_effort", math.nan)) for ev in evaluations])),
        "aborted": sum(bool(ev.get("info", {}).get("aborted")) for ev in evaluations),
        "evaluations": len(evaluations),
        "purposes": {p: sum(ev["purpose"] == p for ev in evaluations)
                     for p in sorted({ev["purpose"] for ev in evaluations})},
    }


def aggregate(per_seed: Sequence[dict[str, Any]]) -> dict[str, dict[str, float | int | None]]:
    """Mean, standard deviation, largest value and count over seeds of each of :data:`METRICS` (Nones and
    metrics an episode lacks left out)."""
    out: dict[str, dict[str, float | int | None]] = {}
    for name in METRICS:
        values = [m[name] for m in per_seed if m.get(name) is not None]
        out[name] = {
            "mean": float(np.mean(values)) if values else None,
            "std": float(np.std(values)) if values else None,
            "max": float(np.max(values)) if values else None,
            "n": len(values),
            "of": len(per_seed),
        }
    return out
