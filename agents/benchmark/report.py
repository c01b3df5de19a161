"""The benchmark's outputs: the per-tuner-and-scenario table, CSV files and the figures (drawn by :mod:`.figures`:
one per scenario and the yield and scrap with their intervals across scenarios, :func:`write_figures`; again from a
run's ``benchmark.json``: :func:`figures_from`)."""

from __future__ import annotations

import csv
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.benchmark import figures
from agents.benchmark.metrics import aggregate, is_scrap
from agents.benchmark.stats import bootstrap_interval, paired_comparison, ratio_of_means
from winding_env.kpi import KpiTargets

#: The reference of the paired comparisons: the fixed weights a commissioning engineer would set.
BASELINE = "fixed-nominal-best"

#: The upper bound the regret is measured against, when the run has it.
ORACLE = "oracle"

#: Metrics given a bootstrap interval over the seeds.
INTERVAL_METRICS: tuple[str, ...] = ("yield", "scrap")

#: Columns of the Markdown table: (metric, header, format, what the cell shows): ``"ci"`` the mean and
#: its 95 % bootstrap interval over the seeds, ``"mean"`` the mean ± the standard deviation, ``"max"``
#: the largest value over the seeds.
TABLE: tuple[tuple[str, str, str, str], ...] = (
    ("yield", "yield [95 % CI]", "{:.2f}", "ci"),
    ("scrap", "scrap [95 % CI]", "{:.2f}", "ci"),
    ("worst_max_error_mm", "worst max error mm", "{:.3g}", "max"),
    ("first_met", "first met (rep)", "{:.1f}", "mean"),
    ("mean_recovery", "recovery (reps)", "{:.1f}", "mean"),
    ("unrecovered", "unrecovered", "{:.1f}", "mean"),
    ("mean_rmse_mm", "mean RMSE mm", "{:.3g}", "mean"),
)


def _cell(stats: dict[str, Any], fmt: str, kind: str = "mean", interval: Sequence[float] | None = None) -> str:
    if stats["mean"] is None:
        return "-"
    if kind == "max":
        text = fmt.format(stats["max"])
    elif kind == "ci" and interval is not None:
        text = fmt.format(stats["mean"]) + " [" + ", ".join(fmt.format(v) for v in interval) + "]"
    else:
        text = fmt.format(stats["mean"])
        if stats["n"] > 1:
            text += " ± " + fmt.format(stats["std"])
    if stats["n"] < stats["of"]:
        text += f" ({stats['n']}/{stats['of']})"
    return text


def _overhead(ep: dict[str, Any]) -> float | None:
    """The tuner's own compute per repetition of an episode, ms (wall-clock; None in runs from before it was kept)."""
    value = ep.get("tuner_ms_per_rep", ep["metrics"].get("tuner_ms_per_rep"))
    return None if value is None else float(value)


def _by_seed(eps: Sequence[dict[str, Any]], metric: str) -> dict[int, float]:
    return {int(ep["seed"]): float(ep["metrics"][metric]) for ep in eps if ep["metrics"].get(metric) is not None}


def _paired(eps: Sequence[dict[str, Any]], ref: Sequence[dict[str, Any]], metric: str) -> dict[str, Any] | None:
    """``eps`` against ``ref`` on the seeds both have (None if they share none)."""
    a, b = _by_seed(eps, metric), _by_seed(ref, metric)
    seeds = sorted(set(a) & set(b))
    if not seeds:
        return None
    return {**paired_comparison([a[k] for k in seeds], [b[k] for k in seeds]), "seeds": seeds}


def _headroom_share(eps: Sequence[dict[str, Any]], ref: Sequence[dict[str, Any]],
                    top: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """The share of the headroom ``eps`` captures on the seeds all three share: (yield - ref's) / (top's - ref's),
    the ratio of the paired means with its bootstrap interval (:func:`.stats.ratio_of_means`), beside the
    headroom itself, top's yield minus ref's, with its interval (None if no seed is shared)."""
    a, b, c = (_by_seed(x, "yield") for x in (eps, ref, top))
    seeds = sorted(set(a) & set(b) & set(c))
    if not seeds:
        return None
    room = [c[k] - b[k] for k in seeds]
    share = ratio_of_means([a[k] - b[k] for k in seeds], room)
    return {"headroom": float(np.mean(room)), "headroom_interval": list(bootstrap_interval(room)),
            "share": share["ratio"], "interval": share["interval"], "seeds": seeds}


def summarise(episodes: Sequence[dict[str, Any]], offline_cost: dict[str, int], baseline: str = BASELINE,
              oracle: str = ORACLE) -> list[dict[str, Any]]:
    """One row per (scenario, tuner), in the order they first appear: the statistics over its seeds.

    Each row has ``stats`` (:func:`~agents.benchmark.metrics.aggregate`), ``intervals`` (the 95 % bootstrap
    interval over the seeds of each of :data:`INTERVAL_METRICS`), and, when the scenario has the
    ``baseline`` tuner, ``paired``: yield and scrap against it, paired by seed (:func:`.stats.paired_comparison`:
    the mean difference, its interval, the sign-flip test). When the scenario has the ``oracle`` tuner,
    ``regret`` is the oracle's yield minus the row's, paired by seed, with its interval. When the scenario has
    both, ``headroom`` is the oracle's yield minus the baseline's and the share of it the row captures,
    (yield - baseline's) / (oracle's - baseline's), each with its interval (the share is None where the
    oracle does no better than the baseline). ``overhead`` (when
    the episodes kept it) is the tuner's own compute per repetition, ms: the median over the seeds and every
    episode's value; wall-clock, it is kept out of ``stats``.
    """
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for ep in episodes:
        groups.setdefault((ep["scenario"], ep["tuner"]), []).append(ep)
    rows = []
    for (scenario, tuner), eps in groups.items():
        eps = sorted(eps, key=lambda ep: ep["seed"])
        intervals = {m: list(bootstrap_interval(list(_by_seed(eps, m).values())))
                     for m in INTERVAL_METRICS if _by_seed(eps, m)}
        row: dict[str, Any] = {"scenario": scenario, "tuner": tuner, "seeds": [ep["seed"] for ep in eps],
                               "offline_repetitions": offline_cost.get(tuner, 0),
                               "stats": aggregate([ep["metrics"] for ep in eps]), "intervals": intervals}
        overhead = [v for v in (_overhead(ep) for ep in eps) if v is not None]
        if overhead:
            row["overhead"] = {"tuner_ms_per_rep": float(np.median(overhead)), "values": overhead}
        ref = groups.get((scenario, baseline))
        if ref is not None and tuner != baseline:
            paired = {m: _paired(eps, ref, m) for m in INTERVAL_METRICS}
            row["paired"] = {"against": baseline, **{m: p for m, p in paired.items() if p is not None}}
        top = groups.get((scenario, oracle))
        if top is not None and tuner != oracle:
            gap = _paired(top, eps, "yield")
            if gap is not None:
                row["regret"] = {"against": oracle, "mean": gap["mean_difference"], "interval": gap["interval"],
                                 "seeds": gap["seeds"]}
            if ref is not None and tuner != baseline:
                share = _headroom_share(eps, ref, top)
                if share is not None:
                    row["headroom"] = share
        rows.append(row)
    return rows


def markdown_table(rows: Sequence[dict[str, Any]]) -> str:
    """The benchmark table (docs/benchmark.md; its readings: docs/results/benchmark.md): per column, what
    :data:`TABLE` says (a count when some seeds have no value)."""
    head = ["scenario", "tuner", *(h for _, h, _, _ in TABLE), "offline reps"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        cells = [row["scenario"], row["tuner"],
                 *(_cell(row["stats"][m], f, kind, row.get("intervals", {}).get(m)) if m in row["stats"] else "-"
                   for m, _, f, kind in TABLE),
                 str(row["offline_repetitions"])]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def paired_table(rows: Sequence[dict[str, Any]]) -> str:
    """Each tuner against the baseline, paired by seed, and its regret against the oracle (empty if none)."""
    rows = [r for r in rows if "paired" in r or "regret" in r]
    if not rows:
        return ""
    against = next((r["paired"]["against"] for r in rows if "paired" in r), BASELINE)

    def diff(p: dict[str, Any] | None) -> str:
        if p is None:
            return "-"
        lo, hi = p["interval"]
        return (f"{p['mean_difference']:+.2f} [{lo:+.2f}, {hi:+.2f}], p = {p['p_value']:.3g}, "
                f"{p['wins']}/{p['ties']}/{p['losses']}")

    head = ["scenario", "tuner", f"yield - {against}", f"scrap - {against}", "regret (oracle yield - yield)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        paired, regret = r.get("paired", {}), r.get("regret")
        gap = "-" if regret is None else (f"{regret['mean']:.2f} [{regret['interval'][0]:.2f}, "
                                          f"{regret['interval'][1]:.2f}]")
        lines.append("| " + " | ".join([r["scenario"], r["tuner"], diff(paired.get("yield")),
                                        diff(paired.get("scrap")), gap]) + " |")
    return "\n".join(lines) + "\n"


def is_fixed_reference(tuner: str) -> bool:
    """Whether ``tuner`` is one of the fixed references (``fixed-*``: weights set before the episode and held), not an
    adaptive tuner."""
    return tuner.startswith("fixed-")


def headroom_table(rows: Sequence[dict[str, Any]]) -> str:
    """Per scenario where the oracle beats the baseline: the headroom (oracle's yield - baseline's, mean over the
    seeds [95 % CI]) and the share of it each row captures, (yield - baseline's) / headroom [95 % CI], best
    first; the name of the best adaptive row (not a fixed reference: :func:`is_fixed_reference`) in bold (empty if
    no scenario has headroom)."""
    by_scenario: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        if r.get("headroom", {}).get("share") is not None and r["headroom"]["headroom"] > 0:
            by_scenario.setdefault(r["scenario"], []).append(r)
    if not by_scenario:
        return ""
    lines = ["| scenario | headroom | tuner | share captured |", "|---|---|---|---|"]
    for scenario, group in by_scenario.items():
        group = sorted(group, key=lambda r: -r["headroom"]["share"])
        best = next((r["tuner"] for r in group if not is_fixed_reference(r["tuner"])), None)
        for i, r in enumerate(group):
            h = r["headroom"]
            lo, hi = h["interval"]
            room = f"{h['headroom']:.2f} [{h['headroom_interval'][0]:.2f}, {h['headroom_interval'][1]:.2f}]"
            name = f"**{r['tuner']}**" if r["tuner"] == best else r["tuner"]
            lines.append(f"| {scenario if i == 0 else ''} | {room if i == 0 else ''} | {name} | "
                         f"{h['share']:.2f} [{lo:.2f}, {hi:.2f}] |")
    return "\n".join(lines) + "\n"


def more_scrap(rows: Sequence[dict[str, Any]]) -> list[str]:
    """One line per row that scraps more than the baseline on a scenario (mean over the paired seeds): the
    difference, its interval, the sign-flip p and the seeds it is worse, equal or better on."""
    out = []
    for r in rows:
        p = r.get("paired", {}).get("scrap")
        if p is not None and p["mean_difference"] > 0:
            lo, hi = p["interval"]
            out.append(f"{r['scenario']}: {r['tuner']} scraps {p['mean_difference']:+.3f} [{lo:+.3f}, {hi:+.3f}] "
                       f"more than {r['paired']['against']}, p = {p['p_value']:.3g}, worse/equal/better on "
                       f"{p['wins']}/{p['ties']}/{p['losses']} seeds")
    return out


def matrix(rows: Sequence[dict[str, Any]], metric: str = "yield") -> str:
    """One metric at a glance: one row per tuner, one column per scenario (mean over the seeds), the mean
    over the scenarios, and the repetitions the tuner's offline work cost."""
    scenarios = list(dict.fromkeys(row["scenario"] for row in rows))
    tuners = list(dict.fromkeys(row["tuner"] for row in rows))
    cell = {(row["tuner"], row["scenario"]): row for row in rows}
    head = ["tuner", *scenarios, "mean", "offline reps"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for tuner in tuners:
        values = [cell[(tuner, s)]["stats"].get(metric, {}).get("mean") if (tuner, s) in cell else None
                  for s in scenarios]
        known = [y for y in values if y is not None]
        offline = next(cell[(tuner, s)]["offline_repetitions"] for s in scenarios if (tuner, s) in cell)
        lines.append("| " + " | ".join([tuner, *("-" if y is None else f"{y:.2f}" for y in values),
                                        f"{np.mean(known):.2f}" if known else "-", str(offline)]) + " |")
    return "\n".join(lines) + "\n"


def yield_matrix(rows: Sequence[dict[str, Any]]) -> str:
    """:func:`matrix` of the yield."""
    return matrix(rows, "yield")


def repetition_seconds(episodes: Sequence[dict[str, Any]]) -> float | None:
    """The median wall time of a simulated repetition, s, without the tuner's own compute, over the episodes
    that ran whole in this process (none replayed from a log); None if there is none."""
    per = [(ep["wall_time_s"] - 1e-3 * ep["tuner_ms_per_rep"] * len(ep["evaluations"])) / len(ep["evaluations"])
           for ep in episodes
           if ep.get("replayed", 1) == 0 and ep.get("tuner_ms_per_rep") is not None and ep["evaluations"]]
    return float(np.median(per)) if per else None


def overhead_table(rows: Sequence[dict[str, Any]], repetition_s: float | None = None,
                   offline_time_s: Mapping[str, float | None] | None = None) -> str:
    """``overhead.md``: each tuner's own compute per repetition (its ask and tell calls), the median and the
    largest over all its episodes, ms, and as a share of ``repetition_s`` (a repetition's wall time) if given;
    and the repetitions of its offline work (``offline_repetitions`` of its rows, as in ``table.md``: they are part
    of what the row costs too); then, where ``offline_time_s`` knows it (the RL training), that work's wall time.
    Wall-clock and machine-dependent: apart from ``table.md``, which is deterministic."""
    per: dict[str, list[float]] = {}
    offline: dict[str, int] = {}
    for row in rows:
        per.setdefault(row["tuner"], []).extend(row.get("overhead", {}).get("values", []))
        offline[row["tuner"]] = max(offline.get(row["tuner"], 0), int(row.get("offline_repetitions", 0)))
    head = ["tuner", "median ms/rep", "max ms/rep", *(["median / repetition"] if repetition_s else []),
            "offline reps"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for tuner, values in per.items():
        if not values:
            continue
        med = float(np.median(values))
        cells = [tuner, f"{med:.3g}", f"{max(values):.3g}"]
        if repetition_s:
            cells.append(f"{100 * med / (1e3 * repetition_s):.2g} %")
        cells.append(str(offline[tuner]))
        lines.append("| " + " | ".join(cells) + " |")
    times = {t: v for t, v in (offline_time_s or {}).items() if v is not None and offline.get(t)}
    if times:
        lines += ["", "the wall time of the offline work, where recorded (the RL training):", "",
                  "| tuner | offline reps | offline wall time |", "|---|---|---|"]
        lines += [f"| {tuner} | {offline[tuner]} | {t / 60:.1f} min |" for tuner, t in times.items()]
    return "\n".join(lines) + "\n"


def report_text(rows: Sequence[dict[str, Any]]) -> str:
    """``table.md``: the table, the paired comparisons, the yield and the scrap matrices."""
    text = markdown_table(rows)
    paired = paired_table(rows)
    if paired:
        text += ("\npaired by seed (mean difference [95 % bootstrap CI], sign-flip test p, wins/ties/losses over "
                 "the seeds):\n\n" + paired)
    headroom = headroom_table(rows)
    if headroom:
        text += ("\nthe headroom (oracle's yield - the baseline's) and the share of it each tuner captures, "
                 "(yield - baseline's) / headroom, paired by seed [95 % bootstrap CI]:\n\n" + headroom)
    if any("paired" in r for r in rows):  # the run has the baseline
        harm = more_scrap(rows)
        text += ("\nscrapping more than the baseline:\n\n" + "".join(f"- {line}\n" for line in harm) if harm else
                 "\nno tuner scraps more than the baseline on any scenario.\n")
    text += "\nyield (fraction of the repetitions meeting every target):\n\n" + matrix(rows, "yield")
    text += ("\nscrap (fraction of the repetitions past twice a target, aborted or colliding, whatever they "
             "were for):\n\n" + matrix(rows, "scrap"))
    return text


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
    """``episodes.csv`` (one row per episode: its metrics, and the offline repetitions of its tuner's row,
    ``offline_repetitions``) and ``repetitions.csv`` (one row per repetition)."""
    keys = ("yield", "scrap", "first_met", "mean_recovery", "unrecovered", "mean_rmse_mm", "max_rmse_mm",
            "mean_max_error_mm", "worst_max_error_mm", "mean_effort", "aborted", "evaluations")
    ep_path, rep_path = out / "episodes.csv", out / "repetitions.csv"
    with ep_path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["tuner", "scenario", "seed", *keys, "changes", "recoveries", "tuner_ms_per_rep",
                    "offline_repetitions"])
        for ep in episodes:
            m = ep["metrics"]
            w.writerow([ep["tuner"], ep["scenario"], ep["seed"], *(m.get(k) for k in keys),
                        " ".join(map(str, m["changes"])), " ".join(map(str, m["recoveries"])), _overhead(ep),
                        ep.get("offline_repetitions", 0)])
    with rep_path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["tuner", "scenario", "seed", "index", "purpose", "targets_met", "rmse_mm", "max_error_mm",
                    "rms_du", "sat_ratio", "control_effort", "Q_mean", "R_mean", "product", "abrupt_change",
                    "aborted", "payload_mass", "thread_tension", "servo_bandwidth_mean", "viscous_mean",
                    "coulomb_mean", "scrap"])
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
                            float(np.mean(c["coulomb_friction"])) if "coulomb_friction" in c else None,
                            int(is_scrap(ev))])
    return ep_path, rep_path


def plot_scenario(path: Path, scenario: str, episodes: Sequence[dict[str, Any]], lines: Sequence[str] | None = None,
                  band: str = "iqr", targets: KpiTargets | None = None) -> Path:
    """Write the figure of one scenario (:func:`.figures.scenario_figure`) to ``path``."""
    return figures.save(figures.scenario_figure(scenario, episodes, lines=lines, band=band, targets=targets), path)


#: The charts across scenarios :func:`write_figures` writes: (metric, file name).
CHARTS: tuple[tuple[str, str], ...] = (("yield", "yield_intervals.png"), ("scrap", "scrap_intervals.png"))


def write_figures(out: Path, episodes: Sequence[dict[str, Any]], rows: Sequence[dict[str, Any]],
                  scenarios: Sequence[str] | None = None, lines: Sequence[str] | None = None, band: str = "iqr",
                  targets: KpiTargets | None = None) -> list[Path]:
    """``benchmark_<scenario>.png`` for each of ``scenarios`` (None: those of ``episodes``, in order), then
    the :data:`CHARTS` of ``rows`` (a chart no row has the metric of is left out).

    Args:
        out: The directory written to.
        episodes: The run's episodes.
        rows: Its summary rows (:func:`summarise`).
        scenarios: The scenarios to draw.
        lines: The tuners each scenario's figure draws (:func:`.figures.select_lines`).
        band: The band around the median (:data:`.figures.BANDS`).
        targets: The run's tracking targets (None: the defaults).

    Returns:
        The paths written.
    """
    names = list(dict.fromkeys(ep["scenario"] for ep in episodes)) if scenarios is None else list(scenarios)
    paths = [plot_scenario(out / f"benchmark_{s}.png", s, [ep for ep in episodes if ep["scenario"] == s],
                           lines=lines, band=band, targets=targets) for s in names]
    for metric, name in CHARTS:
        if any(metric in r.get("intervals", {}) for r in rows):
            paths.append(figures.save(figures.interval_chart(rows, metric, baseline=BASELINE), out / name))
    return paths


def table_from(*json_paths: Path, baseline: str = BASELINE) -> str:
    """``table.md`` again (:func:`report_text`), from the episodes of one or more runs' ``benchmark.json``: runs split
    across scenarios read as one table (a scenario and tuner in two runs pool their seeds). The offline repetitions
    are those the episodes recorded. ``baseline``: the row the others are paired with (e.g. a tuner's own weights
    against the same weights with the feedforward learner).

    Raises:
        ValueError: If no path is given, or a file holds no episodes (not a benchmark.json).
    """
    if not json_paths:
        raise ValueError("table_from needs at least one benchmark.json")
    episodes: list[dict[str, Any]] = []
    for path in json_paths:
        data = json.loads(Path(path).read_text())
        eps = data.get("episodes") if isinstance(data, dict) else None
        if not eps:
            raise ValueError(f"{path}: no episodes (not a benchmark run's benchmark.json)")
        episodes += eps
    offline = {ep["tuner"]: int(ep.get("offline_repetitions", 0)) for ep in episodes}
    return report_text(summarise(episodes, offline, baseline=baseline))


def figures_from(json_path: Path, out_dir: Path, lines: Sequence[str] | None = None,
                 band: str = "iqr") -> list[Path]:
    """The figures of :func:`write_figures` again, from a run's ``benchmark.json``, into ``out_dir`` (made).

    A summary written before the rows carried intervals is computed again from the episodes; the targets
    are the env's defaults unless the run's env keywords set them.

    Raises:
        ValueError: If the file holds no episodes (not a benchmark.json).
    """
    data = json.loads(Path(json_path).read_text())
    episodes = data.get("episodes") if isinstance(data, dict) else None
    if not episodes:
        raise ValueError(f"{json_path}: no episodes (not a benchmark run's benchmark.json)")
    rows = data.get("summary") or []
    if not rows or not all("intervals" in r for r in rows):
        rows = summarise(episodes, {})  # the offline cost is not drawn
    env = data.get("config", {}).get("env", {})
    keys = {"rmse_target_mm": "rmse_mm", "max_error_target_mm": "max_error_mm"}
    targets = KpiTargets(**{field: float(env[k]) for k, field in keys.items() if k in env})
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return write_figures(out_dir, episodes, rows, scenarios=data.get("config", {}).get("scenarios"), lines=lines,
                         band=band, targets=targets)
