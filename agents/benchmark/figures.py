"""The benchmark's figures: one per scenario, and one chart of an interval metric across scenarios.

A scenario's figure (:func:`scenario_figure`) draws a few tuners only (:func:`select_lines`): the oracle,
the best fixed weights and the adaptive tuners of the run; the others are in the table. Each tuner is a
line of the median over the seeds with a band (interquartile by default, or min-max), on three panels
(RMSE, max error, and the worst error of the vector against its target, which decides the yield and the
scrap), with the targets as lines; the conditions that change over the episode have a small panel of
their own. The repetition axis has integer ticks and every legend stands outside the data.

:func:`interval_chart` draws a metric of the summary rows (the yield, the scrap) with its 95 % bootstrap
interval, one dot per tuner in one panel per scenario (the tuners the scenarios' figures draw in their colours,
the others hollow).

Every ``*_figure``/``*_chart`` function returns an open :class:`matplotlib.figure.Figure` (the caller
closes it: :func:`layout_of` reads what a reader sees from it first); :func:`save` writes and closes one.
matplotlib is imported on first use.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from winding_env.kpi import KpiTargets

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

#: The references a scenario's figure draws when the run has them: the ceiling and the best fixed weights.
REFERENCE_LINES: tuple[str, ...] = ("oracle", "fixed-nominal-best", "fixed-robust")

#: The adaptive tuners a scenario's figure draws when the run has them (the warm-started ones).
ADAPTIVE_LINES: tuple[str, ...] = ("ilc-monitor-warm", "ilc-safe", "bo-tv", "bo-et", "bo-safe")

#: Without any of :data:`ADAPTIVE_LINES`, this many of the run's other adaptive tuners are drawn.
MAX_ADAPTIVE = 4

#: Without any reference or adaptive tuner, this many of the run's tuners are drawn.
MAX_LINES = 6

#: Tuners whose weights do not move during an episode (besides the ``fixed-`` ones).
STATIC_TUNERS: tuple[str, ...] = ("oracle", "bo-offline", "bo-offline-tied")

#: The references' colours (the same in every figure); other tuners take the colour cycle in order.
REFERENCE_COLOURS: dict[str, str] = {"oracle": "black", "fixed-nominal-best": "0.5", "fixed-robust": "tab:brown"}
_UNDRAWN = "#4a5a70"
_CYCLE: tuple[str, ...] = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:pink",
                           "tab:olive", "tab:cyan")

#: The bands a scenario's figure can draw around the median over the seeds.
BANDS: dict[str, tuple[float, float]] = {"iqr": (25.0, 75.0), "minmax": (0.0, 100.0)}
_BAND_TEXT = {"iqr": "interquartile band", "minmax": "min-max band"}


def is_adaptive(tuner: str) -> bool:
    """True unless ``tuner``'s weights stay put over an episode (``fixed-*`` and :data:`STATIC_TUNERS`)."""
    return not tuner.startswith("fixed-") and tuner not in STATIC_TUNERS


def select_lines(tuners: Sequence[str], lines: Sequence[str] | None = None) -> list[str]:
    """The tuners of ``tuners`` (those of a run, in table order) that a scenario's figure draws.

    Args:
        tuners: The run's tuners.
        lines: The ones to draw, in this order; None: the default selection, which is the
            :data:`REFERENCE_LINES` and the :data:`ADAPTIVE_LINES` the run has; without any of the latter,
            the first :data:`MAX_ADAPTIVE` adaptive tuners of the run (:func:`is_adaptive`); and with
            nothing of either, the first :data:`MAX_LINES` tuners of the run.

    Raises:
        ValueError: If ``lines`` is empty or names a tuner the run does not have.
    """
    present = list(dict.fromkeys(tuners))
    if lines is not None:
        missing = [t for t in lines if t not in present]
        if not lines or missing:
            raise ValueError(f"lines: {', '.join(missing) if missing else 'none given'}; the run has "
                             f"{', '.join(present) or 'no tuner'}")
        return list(dict.fromkeys(lines))
    refs = [t for t in REFERENCE_LINES if t in present]
    adaptive = [t for t in ADAPTIVE_LINES if t in present]
    if not adaptive:
        adaptive = [t for t in present if is_adaptive(t)][:MAX_ADAPTIVE]
    return refs + adaptive or present[:MAX_LINES]


def colours(tuners: Sequence[str]) -> dict[str, str]:
    """A colour per tuner: :data:`REFERENCE_COLOURS` for the references, the cycle in order for the others."""
    others = [t for t in dict.fromkeys(tuners) if t not in REFERENCE_COLOURS]
    return {**{t: REFERENCE_COLOURS[t] for t in tuners if t in REFERENCE_COLOURS},
            **{t: _CYCLE[k % len(_CYCLE)] for k, t in enumerate(others)}}


@dataclass(frozen=True)
class Layout:
    """What a reader sees of a figure's axes and legends (:func:`layout_of`).

    Attributes:
        xticks: Per axes (in the figure's order), the x tick values inside its view.
        legends: The legends' labels, one tuple per legend.
        overlaps: For each legend that overlaps an axes' area, ``(legend index, axes index)``.
    """

    xticks: tuple[tuple[float, ...], ...]
    legends: tuple[tuple[str, ...], ...]
    overlaps: tuple[tuple[int, int], ...]


def layout_of(fig: Figure) -> Layout:
    """:class:`Layout` of ``fig``, drawn first (the layout engine places the legends when it draws)."""
    fig.canvas.draw()
    axes = fig.get_axes()
    xticks = []
    for ax in axes:
        lo, hi = sorted(ax.get_xlim())
        xticks.append(tuple(float(t) for t in ax.get_xticks() if lo <= t <= hi))
    legends = [lg for lg in [*fig.legends, *(ax.get_legend() for ax in axes)] if lg is not None]
    overlaps = []
    for i, lg in enumerate(legends):
        box = lg.get_window_extent()
        for j, ax in enumerate(axes):
            area = ax.get_window_extent()
            w = min(box.x1, area.x1) - max(box.x0, area.x0)
            h = min(box.y1, area.y1) - max(box.y0, area.y0)
            if w > 0.5 and h > 0.5:  # more than touching, in pixels
                overlaps.append((i, j))
    return Layout(xticks=tuple(xticks), legends=tuple(tuple(t.get_text() for t in lg.get_texts()) for lg in legends),
                  overlaps=tuple(overlaps))


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig: Figure, path: Path, dpi: int = 110) -> Path:
    """Write ``fig`` to ``path`` (whatever stands outside the axes included) and close it."""
    plt = _pyplot()
    try:
        fig.savefig(path, dpi=dpi, bbox_inches="tight")
    finally:
        plt.close(fig)
    return path


def _series(eps: Sequence[dict[str, Any]], of: Any) -> np.ndarray:
    """``of(evaluation)`` per seed (rows) and repetition (columns); a shorter episode is padded with NaN."""
    n = max(len(ep["evaluations"]) for ep in eps)
    out = np.full((len(eps), n), np.nan)
    for i, ep in enumerate(eps):
        out[i, : len(ep["evaluations"])] = [of(ev) for ev in ep["evaluations"]]
    return out


def _condition_series(evaluations: Sequence[dict[str, Any]]) -> dict[str, np.ndarray]:
    """The conditions that change over an episode, each as a series (per-joint fields: their mean)."""
    series: dict[str, list[float]] = {}
    for ev in evaluations:
        for key, value in ev.get("info", {}).get("conditions", {}).items():
            series.setdefault(key, []).append(float(np.mean(value)))
    return {k: np.array(v) for k, v in series.items() if np.ptp(v) > 0}


def _seeds(n: int) -> str:
    return f"{n} seed" + "s" * (n != 1)


def _integer_reps(ax: Axes, n: int) -> None:
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(integer=True, min_n_ticks=1))
    ax.set_xlim(0.5, n + 0.5)


def _log_y(ax: Axes) -> None:
    """A log y axis labelled in plain numbers (1, 0.5, 2), not in powers of ten; 1-2-5 ticks over a short range."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullFormatter

    ax.set_yscale("log")
    lo, hi = ax.get_ylim()
    if math.log10(hi / lo) < 2.0:
        decades = range(math.floor(math.log10(lo)), math.ceil(math.log10(hi)) + 1)
        ax.yaxis.set_major_locator(FixedLocator([k * 10.0**d for d in decades for k in (1, 2, 5)
                                                 if lo <= k * 10.0**d <= hi]))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.yaxis.set_minor_formatter(NullFormatter())


def _outside(ax: Axes, **kwargs: Any) -> None:
    """The axes' legend to the right of its data area."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=8, **kwargs)


def scenario_figure(scenario: str, episodes: Sequence[dict[str, Any]], lines: Sequence[str] | None = None,
                    band: str = "iqr", targets: KpiTargets | None = None) -> Figure:
    """The figure of one scenario's episodes (those of every tuner and seed of the run).

    Panels: RMSE and max error per repetition (mm, log scale), the worst error of the vector against its
    target (``max_i (e_i + 1)``: 1 at a target, 2 at scrap), each with the median over the seeds and a band
    per tuner of :func:`select_lines` and the targets as lines; below, the conditions of the first seed
    that change (each scaled to its range over the episode, the range in the legend), and dotted lines at
    its product changes.

    Args:
        scenario: Its name (the title).
        episodes: The scenario's episodes (benchmark.json's ``episodes`` of that scenario).
        lines: The tuners to draw (:func:`select_lines`).
        band: ``"iqr"`` or ``"minmax"`` over the seeds (:data:`BANDS`).
        targets: The run's tracking targets (None: the defaults).

    Raises:
        ValueError: If there are no episodes, ``band`` is unknown or ``lines`` names a tuner not in them.
    """
    if not episodes:
        raise ValueError(f"scenario {scenario}: no episodes to draw")
    if band not in BANDS:
        raise ValueError(f"band must be one of {', '.join(BANDS)}, not {band!r}")
    targets = targets or KpiTargets()
    by_tuner: dict[str, list[dict[str, Any]]] = {}
    for ep in episodes:
        by_tuner.setdefault(ep["tuner"], []).append(ep)
    drawn = select_lines(list(by_tuner), lines)
    colour = colours(drawn)
    plt = _pyplot()
    fig, axes = plt.subplots(4, 1, figsize=(10, 9), sharex=True, layout="constrained",
                             gridspec_kw={"height_ratios": [3, 3, 3, 1.4]})
    panels = ((axes[0], lambda ev: (float(ev["e"][0]) + 1.0) * targets.rmse_mm, targets.rmse_mm, "RMSE [mm]"),
              (axes[1], lambda ev: (float(ev["e"][3]) + 1.0) * targets.max_error_mm, targets.max_error_mm,
               "max error [mm]"),
              (axes[2], lambda ev: max(float(x) for x in ev["e"]) + 1.0, 1.0, "worst error / target"))
    lo_q, hi_q = BANDS[band]
    n_reps = 1
    for tuner in drawn:
        eps = sorted(by_tuner[tuner], key=lambda ep: ep["seed"])
        for ax, of, _, _ in panels:
            values = np.maximum(_series(eps, of), 1e-3)  # the log axis: a KPI at its floor drawn at 1e-3
            reps = np.arange(1, values.shape[1] + 1)
            n_reps = max(n_reps, len(reps))
            ax.plot(reps, np.nanmedian(values, axis=0), "-o", ms=3, lw=1.4, color=colour[tuner],
                    label=f"{tuner} ({_seeds(len(eps))})" if ax is axes[0] else tuner)
            if len(eps) > 1:
                ax.fill_between(reps, np.nanpercentile(values, lo_q, axis=0), np.nanpercentile(values, hi_q, axis=0),
                                color=colour[tuner], alpha=0.15, lw=0)
    for ax, _, tgt, label in panels:
        ax.axhline(tgt, color="tab:red", ls="--", lw=1, label="target")
        ax.axhline(2 * tgt, color="tab:red", ls=":", lw=1, label="scrap (2 x target)")
        _log_y(ax)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, which="both")
    handles, labels = axes[0].get_legend_handles_labels()
    axes[0].legend(handles, labels, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=8,
                   title="median over seeds")
    others = [t for t in by_tuner if t not in drawn]
    if others:
        axes[2].annotate("in the table, not drawn:\n" + "\n".join(others), (1.01, 1.0), xycoords="axes fraction",
                         va="top", fontsize=7, color="0.35")
    first = min(episodes, key=lambda ep: ep["seed"])
    cond = axes[3]
    series = _condition_series(first["evaluations"])
    for j, (key, values) in enumerate(series.items()):
        lo, hi = float(values.min()), float(values.max())
        cond.plot(np.arange(1, len(values) + 1), (values - lo) / (hi - lo), color=f"{0.15 + 0.15 * (j % 4):.2f}",
                  ls=("-", "--", ":", "-.")[j % 4], lw=1.5, drawstyle="steps-mid",
                  label=f"{key}: {values[0]:.3g} -> {values[-1]:.3g}")
    products = [ev.get("info", {}).get("product") for ev in first["evaluations"]]
    for i in range(1, len(products)):
        if products[i] != products[i - 1]:
            for ax in axes:
                ax.axvline(i + 1, color="0.3", lw=1, ls=":")
            cond.annotate(f"{products[i]}", (i + 1.1, 0.95), xycoords=("data", "axes fraction"), fontsize=7,
                          va="top")
    cond.set_yticks([0.0, 1.0], ["min", "max"])
    cond.set_ylim(-0.1, 1.1)
    cond.set_ylabel(f"conditions\n(seed {first['seed']})")
    cond.grid(alpha=0.3)
    if series:
        _outside(cond)
    else:
        cond.annotate("no condition changes", (0.5, 0.5), xycoords="axes fraction", ha="center", va="center",
                      fontsize=8, color="0.35")
    _integer_reps(cond, n_reps)
    cond.set_xlabel("repetition of the episode (every repetition counts)")
    seeds = sorted({int(ep["seed"]) for ep in episodes})
    fig.suptitle(f"scenario {scenario}: median over {_seeds(len(seeds))}, {_BAND_TEXT[band]}")
    return fig


def interval_chart(rows: Sequence[dict[str, Any]], metric: str = "yield", baseline: str = "fixed-nominal-best",
                   ncols: int = 4) -> Figure:
    """``metric``'s mean with its 95 % bootstrap interval per tuner (rows of dots), one panel per scenario.

    Args:
        rows: The summary rows (:func:`agents.benchmark.report.summarise`: ``stats`` and ``intervals``).
        metric: A metric with an interval (``"yield"``, ``"scrap"``).
        baseline: The tuner whose mean is a dashed line across its scenario's panel (if the run has it).
        ncols: Panels per row.

    Raises:
        ValueError: If no row has ``metric`` with its interval.
    """
    rows = [r for r in rows if r.get("stats", {}).get(metric, {}).get("mean") is not None
            and metric in r.get("intervals", {})]
    if not rows:
        raise ValueError(f"no summary row has {metric!r} with its interval")
    scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
    tuners = list(dict.fromkeys(r["tuner"] for r in rows))
    cell = {(r["scenario"], r["tuner"]): r for r in rows}
    drawn = colours(select_lines(tuners))  # the colours of the scenarios' figures; the others hollow
    colour = {t: drawn.get(t, _UNDRAWN) for t in tuners}
    ncols = max(1, min(ncols, len(scenarios)))
    nrows = math.ceil(len(scenarios) / ncols)
    plt = _pyplot()
    fig, axes = plt.subplots(nrows, ncols, figsize=(2.6 * ncols + 1.8, 0.32 * len(tuners) * nrows + 1.2 * nrows),
                             sharey=True, squeeze=False, layout="constrained")
    y = np.arange(len(tuners))[::-1]
    for k, ax in enumerate(axes.flat):
        if k >= len(scenarios):
            ax.set_visible(False)
            continue
        scenario = scenarios[k]
        for t, yt in zip(tuners, y, strict=True):
            r = cell.get((scenario, t))
            if r is None:
                continue
            mean = float(r["stats"][metric]["mean"])
            lo, hi = (float(v) for v in r["intervals"][metric])
            ax.errorbar([mean], [yt], xerr=[[max(mean - lo, 0.0)], [max(hi - mean, 0.0)]], fmt="o", ms=5,
                        color=colour[t], mfc=colour[t] if t in drawn else "white", capsize=3, lw=1.3)
        if (scenario, baseline) in cell:
            ax.axvline(float(cell[(scenario, baseline)]["stats"][metric]["mean"]), color="0.5", ls="--", lw=1)
        ax.set_title(scenario, fontsize=9)
        ax.set_xlim(-0.05, 1.05)
        ax.set_yticks(y, tuners, fontsize=8)
        ax.grid(alpha=0.3, axis="x")
        ax.set_xlabel(metric)
    n_seeds = sorted({len(r["seeds"]) for r in rows if "seeds" in r})
    seeds = _seeds(n_seeds[-1]) if len(n_seeds) == 1 else f"{'/'.join(map(str, n_seeds))} seeds"
    fig.suptitle(f"{metric}: mean over {seeds} and its 95 % bootstrap interval"
                 + (f"; dashed: {baseline}" if any(t == baseline for t in tuners) else ""), fontsize=10)
    return fig
