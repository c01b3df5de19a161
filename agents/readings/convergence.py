"""The convergence map: how many repetitions a tuner needs to meet the spec, from many start weights.

:func:`plan_convergence` turns a request (tuners, the start weights as a grid or a seeded Sobol set over
log10 Q x log10 R, optionally with the pose weights gridded on ``TetraWinding-v1``, seeds, a budget) into a
:class:`ConvergencePlan` of independent jobs, one per (tuner, start, seed) (:class:`ConvergenceJob`,
:func:`run_convergence_job`: picklable, they run on any executor of :mod:`winding_env.parallel`).
:func:`run_convergence` runs them, resumably (each job logs its repetitions to its own run log and, done,
writes its row beside it: a killed run replays what it logged and skips what it finished), and writes
``convergence.json``, ``convergence.csv``, ``summary.md`` and one heat map per tuner (``map_<tuner>.png``).

Each start sets the env's initial weights (``gym.make`` keywords ``initial_q``, ``initial_r``; on v1 with a
gridded pose ``axis_weight``, ``posture_weight``): the tuner's first repetition runs them, as a tuner that
starts from the env's weights does, and every repetition after it counts, probes included. Per start a row
records (:func:`job_row`):

* ``reps_to_spec``: the index of the first repetition of the tuner's own weights that meets the spec, every
  repetition before it counted (probes included); None if none does within the budget;
* ``met``; ``start_worst``, ``best_worst`` and ``final_worst``: the worst error ``max_i e_i`` of the start, the
  smallest over the tuner's own repetitions, and that of the weights it holds at the end (the last repetition
  run with them);
* ``contraction``: the geometric mean of ``||e_{k+1}|| / ||e_k||`` (2-norm) over the tuner's updates (its own
  repetitions after the first; probes and held repetitions are no updates); None with fewer than two;
* ``stop``: why the run stopped (the tuner's stop reason, else ``budget`` or ``done``);
* ``probes`` and ``offline_reps``: the repetitions spent on sensitivity probes, and those of offline work the
  tuner reports (the robust ILC's nominal sweep), which the map does not count.

The summary per tuner: the fraction of starts that met the spec, within 4 and within 10 repetitions, the
median repetitions of those that met it, the repetitions from identity weights (when the identity is a start),
and the starts whose held weights are worse than the start (``final_worst > start_worst``).
"""

from __future__ import annotations

import csv
import json
import math
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.base import TuningResult
from agents.benchmark.protocol import TUNERS, make_tuner
from agents.runs.lock import hold_log
from agents.runs.log import RunLog
from agents.runs.progress import BarFactory, Echo, log_line, no_bar
from winding_env.cache_paths import atomic_write, jsonable
from winding_env.parallel.jobs import DEFAULT_ENV_ID, check_env_id

#: The start grid of the default map: log10 Q in {0, 1.5, 3, 4.5} x log10 R in {-4.5, -3, -1.5, 0}.
DEFAULT_LOG_Q: tuple[float, ...] = (0.0, 1.5, 3.0, 4.5)
DEFAULT_LOG_R: tuple[float, ...] = (-4.5, -3.0, -1.5, 0.0)

#: The box of log10 Q and log10 R the Sobol starts fill by default: the action's bounds.
Q_RANGE: tuple[float, float] = (0.0, 6.0)
R_RANGE: tuple[float, float] = (-6.0, 0.0)

#: The repetition counts the summary reads the map at.
WITHIN: tuple[int, ...] = (4, 10)


@dataclass(frozen=True)
class Start:
    """One start: ``Q = 10^log_q I3``, ``R = 10^log_r I6``; on v1 ``pose = (w_axis, w_posture)`` or the env's."""

    log_q: float
    log_r: float
    pose: tuple[float, float] | None = None

    @property
    def label(self) -> str:
        """A file-name-safe label."""
        text = f"q{self.log_q:+.3f}_r{self.log_r:+.3f}"
        return text if self.pose is None else text + f"_a{self.pose[0]:.4g}_p{self.pose[1]:.4g}"

    def env_kwargs(self) -> dict[str, Any]:
        """The ``gym.make`` keywords that make the env's first repetition run this start."""
        out: dict[str, Any] = {"initial_q": [10.0**self.log_q] * 3, "initial_r": [10.0**self.log_r] * 6}
        if self.pose is not None:
            out |= {"axis_weight": self.pose[0], "posture_weight": self.pose[1]}
        return out


def grid_starts(log_q: Sequence[float] = DEFAULT_LOG_Q, log_r: Sequence[float] = DEFAULT_LOG_R,
                poses: Sequence[tuple[float, float]] | None = None) -> list[Start]:
    """Every (log Q, log R[, pose]) of the grid, poses outermost, then log R, then log Q.

    Raises:
        ValueError: A value outside the bounds (Q in [1, 1e6], R in [1e-6, 1]).
    """
    _check_box(log_q, log_r)
    return [Start(float(q), float(r), None if p is None else (float(p[0]), float(p[1])))
            for p in (poses or [None]) for r in log_r for q in log_q]  # type: ignore[list-item]


def sobol_starts(n: int, seed: int = 0, q_range: tuple[float, float] = Q_RANGE,
                 r_range: tuple[float, float] = R_RANGE,
                 poses: Sequence[tuple[float, float]] | None = None) -> list[Start]:
    """``n`` starts of a scrambled Sobol sequence over ``q_range`` x ``r_range`` (log10), seeded; with ``poses``,
    each at every pose.

    Raises:
        ValueError: ``n < 1`` or a range outside the bounds or empty.
    """
    from scipy.stats import qmc

    if n < 1:
        raise ValueError(f"a Sobol set needs at least one start, got {n}")
    if not (q_range[0] < q_range[1] and r_range[0] < r_range[1]):
        raise ValueError(f"the Sobol ranges must be lo < hi, got {q_range} and {r_range}")
    _check_box(q_range, r_range)
    pts = qmc.Sobol(d=2, scramble=True, seed=seed).random(n)
    lo, hi = np.array([q_range[0], r_range[0]]), np.array([q_range[1], r_range[1]])
    xy = np.round(lo + pts * (hi - lo), 4)
    return [Start(float(q), float(r), None if p is None else (float(p[0]), float(p[1])))
            for p in (poses or [None]) for q, r in xy]  # type: ignore[list-item]


def _check_box(log_q: Sequence[float], log_r: Sequence[float]) -> None:
    bad = [f"log10 Q = {q:g}" for q in log_q if not (Q_RANGE[0] <= q <= Q_RANGE[1])]
    bad += [f"log10 R = {r:g}" for r in log_r if not (R_RANGE[0] <= r <= R_RANGE[1])]
    if bad:
        raise ValueError(f"start weights outside the bounds (log10 Q in {list(Q_RANGE)}, log10 R in "
                         f"{list(R_RANGE)}): {', '.join(bad)}")


@dataclass(frozen=True)
class ConvergenceJob:
    """One (tuner, start, seed): small, picklable data.

    Attributes:
        tuner: A name of :data:`agents.benchmark.protocol.TUNERS` or a plug-in ``"package.module:Class"``.
        start: The start weights.
        seed: The seed of the first ``reset``.
        env_id: The registered env.
        env_kwargs: The task's ``gym.make`` keywords (the start's are added).
        budget: Most repetitions.
        log_path: The job's run log (its row is written beside it, ``.row.json``).
    """

    tuner: str
    start: Start
    seed: int
    env_id: str
    env_kwargs: dict[str, Any]
    budget: int
    log_path: str

    @property
    def header(self) -> dict[str, Any]:
        """What the job's log must match to be resumed."""
        return jsonable({"kind": "convergence", "tuner": self.tuner, "start": asdict(self.start), "seed": self.seed,
                         "env_id": self.env_id, "env": self.env_kwargs, "budget": self.budget})

    @property
    def row_path(self) -> Path:
        """Where the finished job's row is written."""
        return Path(f"{self.log_path}.row.json")


def _worst(e: Sequence[float]) -> float:
    return float(max(e))


def job_row(job: ConvergenceJob, res: TuningResult) -> dict[str, Any]:
    """The map's row of a finished job (the module docstring)."""
    evs = res.evaluations
    own = [ev for ev in evs if ev.purpose in ("initial", "update")]
    norms = [float(np.linalg.norm(ev.e)) for ev in own]
    ratios = [b / a for a, b in zip(norms, norms[1:], strict=False) if a > 0 and b > 0]
    contraction = float(math.exp(sum(math.log(q) for q in ratios) / len(ratios))) if ratios else None
    final = res.final_weights
    held = [ev for ev in evs if ev.weights == final] if final is not None else []
    final_worst = _worst(held[-1].e) if held else None
    s = res.summary
    return jsonable({
        "tuner": job.tuner, "log_q": job.start.log_q, "log_r": job.start.log_r,
        "x": job.start.log_q - job.start.log_r, "pose": job.start.pose, "seed": job.seed,
        "reps_to_spec": res.converged_at_evaluation, "met": res.converged_at_evaluation is not None,
        "start_worst": _worst(evs[0].e), "best_worst": min(_worst(ev.e) for ev in (own or evs[:1])),
        "final_worst": final_worst, "contraction": contraction, "n_updates": max(len(own) - 1, 0),
        "stop": s.get("stop_reason") or res.stopped_by, "probes": sum(ev.purpose == "sensitivity" for ev in evs),
        "evaluations": len(evs), "offline_reps": int(s.get("n_offline_repetitions", 0) or 0),
        "final_weights": final, "wall_s": res.wall_time_s,
    })


def map_tuner(name: str) -> Any:
    """The tuner the map starts at a start: the row's law from the env's weights (:attr:`TunerEntry.from_start`:
    ``ilc-robust``'s law without the benchmark's warm start and monitoring), else the row itself."""
    entry = TUNERS.get(name)
    if entry is not None and entry.from_start is not None:
        tuner = entry.from_start()
        tuner.name = name
        return tuner
    return make_tuner(name)


def run_convergence_job(job: ConvergenceJob) -> dict[str, Any]:
    """Run (or resume, or read back) one job on this process's warm env for its start; its row."""
    from winding_env.parallel import with_warm_env

    row_path = job.row_path
    if row_path.is_file():
        try:
            row = json.loads(row_path.read_text())
            if row.get("header") == job.header:
                return dict(row["row"])
        except (OSError, ValueError, KeyError):
            pass  # unreadable: run (replay) the job again
    with hold_log(job.log_path, "convergence job"):
        log = RunLog(job.log_path, job.header)
        tuner = map_tuner(job.tuner)
        kwargs = {**job.env_kwargs, **job.start.env_kwargs()}
        res = with_warm_env(kwargs, lambda env: tuner.run(env, budget=job.budget, seed=job.seed, log=log),
                            env_id=job.env_id)
    row = job_row(job, res)
    atomic_write(row_path, json.dumps({"header": job.header, "row": row}).encode())
    return row


@dataclass(frozen=True)
class ConvergencePlan:
    """What :func:`run_convergence` runs.

    Attributes:
        tuners: The tuners' names.
        starts: The start weights.
        seeds: The seeds.
        env_id: The registered env.
        env_kwargs: The task's ``gym.make`` keywords.
        budget: Most repetitions per job.
        sampling: ``"grid"`` or ``"sobol"`` (how the starts were drawn: the map's kind).
        extra: What ``convergence.json`` records of the request.
    """

    tuners: tuple[str, ...]
    starts: tuple[Start, ...]
    seeds: tuple[int, ...]
    env_id: str = DEFAULT_ENV_ID
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    budget: int = 14
    sampling: str = "grid"
    extra: dict[str, Any] = field(default_factory=dict)

    def jobs(self, out: Path) -> list[ConvergenceJob]:
        """One job per (start, tuner, seed), the tuners of a start together (they share its warm env)."""
        return [ConvergenceJob(t, st, s, self.env_id, self.env_kwargs, self.budget,
                               str(out / "jobs" / f"{t.replace(':', '_').replace('/', '_')}__{st.label}__s{s}.jsonl"))
                for st in self.starts for t in self.tuners for s in self.seeds]

    def config(self) -> dict[str, Any]:
        """The run's configuration (``run.json``): a resumed run must have the same."""
        return jsonable({"tuners": list(self.tuners), "starts": [asdict(s) for s in self.starts],
                         "seeds": list(self.seeds), "env_id": self.env_id, "env": self.env_kwargs,
                         "budget": self.budget, "sampling": self.sampling})


def plan_convergence(*, tuners: Sequence[str], starts: Sequence[Start], seeds: Sequence[int] = (0,),
                     env_id: str = DEFAULT_ENV_ID, layers: int | None = 4, edges: int | None = None,
                     budget: int = 14, sampling: str = "grid") -> ConvergencePlan:
    """The plan of a convergence map, refusing what cannot run before anything runs.

    Raises:
        ValueError: No tuner or start or seed, a tuner that needs offline work from the benchmark and has no law
            from the start (the map starts every tuner from its start weights; ``ilc-robust`` has one) or is
            computed, a plug-in that does not load, a pose on an env without pose weights, an unknown env id or a
            budget below 1.
    """
    from agents.benchmark.protocol import load_plugin

    check_env_id(env_id)
    if not tuners or not starts or not seeds:
        raise ValueError("a convergence map needs at least one tuner, one start and one seed")
    if budget < 1:
        raise ValueError(f"budget must be at least 1, got {budget}")
    for name in tuners:
        entry = TUNERS.get(name)
        if entry is None:
            if ":" not in name:
                raise ValueError(f"unknown tuner {name!r}; built-in: {', '.join(TUNERS)} (or 'package.module:Class')")
            load_plugin(name)
        elif (entry.offline is not None and entry.from_start is None) or entry.computed:
            raise ValueError(f"tuner {name!r} starts from the benchmark's offline work ({entry.offline or 'a grid'}), "
                             "not from a start of the map: choose tuners that start from the env's weights")
    if any(st.pose is not None for st in starts) and env_id == DEFAULT_ENV_ID:
        raise ValueError(f"pose weights are a start of TetraWinding-v1 only, not of {env_id}")
    kwargs: dict[str, Any] = {"layers": layers, "edges": edges}
    return ConvergencePlan(tuple(tuners), tuple(starts), tuple(int(s) for s in seeds), env_id, kwargs, budget,
                           sampling, {"layers": layers, "edges": edges})


def _prepare(out: Path, config: dict[str, Any], resume: bool, force: bool, echo: Echo) -> None:
    from agents.runs.lock import move_aside

    marker = out / "run.json"
    if marker.is_file():
        held = json.loads(marker.read_text())
        if resume:
            if held != config:
                diff = sorted(k for k in set(held) | set(config) if held.get(k) != config.get(k))
                raise ValueError(f"--resume {out}: the run there has another configuration (differs in "
                                 f"{', '.join(diff)}): give the same flags, or write elsewhere with --out")
            return
        if not force:
            raise ValueError(f"{out} holds a convergence run: continue it with --resume, write elsewhere with --out, "
                             "or start over with --force (the old run is kept beside it)")
        aside = move_aside(out, out.with_name(f"{out.name}.{time.strftime('%Y%m%d-%H%M%S')}"))
        echo(f"moved the earlier run to {aside}")
    elif resume:
        raise ValueError(f"--resume {out}: no convergence run there (no run.json)")
    out.mkdir(parents=True, exist_ok=True)
    marker.write_text(json.dumps(config, indent=1))


def summarise(rows: Sequence[dict[str, Any]], tuners: Sequence[str]) -> list[dict[str, Any]]:
    """One summary per tuner (the module docstring), in the order of ``tuners``."""
    out = []
    for t in tuners:
        mine = [r for r in rows if r["tuner"] == t]
        n = len(mine)
        reps = [int(r["reps_to_spec"]) for r in mine if r["met"]]
        ident = [r for r in mine if r["log_q"] == 0.0 and r["log_r"] == 0.0 and r["pose"] is None]
        worse = [r for r in mine if r["final_worst"] is not None and r["final_worst"] > r["start_worst"] + 1e-12]
        contractions = [r["contraction"] for r in mine if r["contraction"] is not None]
        out.append({
            "tuner": t, "starts": n, "met": len(reps), "met_fraction": len(reps) / n if n else 0.0,
            **{f"within_{k}": sum(v <= k for v in reps) for k in WITHIN},
            **{f"within_{k}_fraction": (sum(v <= k for v in reps) / n if n else 0.0) for k in WITHIN},
            "median_reps": statistics.median(reps) if reps else None,
            "from_identity": [r["reps_to_spec"] for r in ident] if ident else None,
            "worse_than_start": len(worse),
            "median_contraction": statistics.median(contractions) if contractions else None,
            "probes": sum(int(r["probes"]) for r in mine),
            "offline_reps": max((int(r["offline_reps"]) for r in mine), default=0),
        })
    return out


def summary_markdown(summary: Sequence[dict[str, Any]], env_id: str) -> str:
    """The summary as a Markdown table."""
    lines = [f"{env_id}: repetitions to the spec, every probe counted",
             "",
             "| tuner | starts met | within 4 | within 10 | median reps | from identity | held worse than start | "
             "median contraction | probes | offline reps |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for s in summary:
        n = s["starts"]
        ident = s["from_identity"]
        ident_text = "-" if ident is None else ", ".join("never" if v is None else str(v) for v in ident)
        med = "-" if s["median_reps"] is None else f"{s['median_reps']:g}"
        con = "-" if s["median_contraction"] is None else f"{s['median_contraction']:.3f}"
        lines.append(f"| {s['tuner']} | {s['met']} / {n} | {s['within_4']} / {n} | {s['within_10']} / {n} | {med} | "
                     f"{ident_text} | {s['worse_than_start']} / {n} | {con} | {s['probes']} | {s['offline_reps']} |")
    return "\n".join(lines)


def write_files(out: Path, plan: ConvergencePlan, rows: Sequence[dict[str, Any]],
                summary: Sequence[dict[str, Any]], command: str) -> list[Path]:
    """``convergence.json`` (everything), ``convergence.csv`` (a row per job) and ``summary.md``."""
    out.mkdir(parents=True, exist_ok=True)
    data = {"command": command, **plan.config(), **plan.extra, "summary": list(summary), "rows": list(rows)}
    (out / "convergence.json").write_text(json.dumps(jsonable(data), indent=1))
    fields = ["tuner", "log_q", "log_r", "x", "pose", "seed", "reps_to_spec", "met", "start_worst", "best_worst",
              "final_worst", "contraction", "n_updates", "stop", "probes", "evaluations", "offline_reps", "wall_s"]
    with open(out / "convergence.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        for r in rows:
            writer.writerow({k: (" ".join(f"{v:g}" for v in r[k]) if k == "pose" and r[k] else r[k]) for k in fields})
    (out / "summary.md").write_text(f"`{command}`\n\n" + summary_markdown(summary, plan.env_id) + "\n")
    return [out / "convergence.json", out / "convergence.csv", out / "summary.md"]


def draw_maps(out: Path, plan: ConvergencePlan, rows: Sequence[dict[str, Any]], seed: int | None = None) -> list[Path]:
    """One heat map per tuner: repetitions to the spec over the starts (log10 Q across, log10 R up), unmet
    starts marked with a cross; a grid draws cells, a Sobol set points. The first seed (or ``seed``) is drawn.
    Several poses: one panel each."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import BoundaryNorm, ListedColormap

    seed = plan.seeds[0] if seed is None else seed
    poses = list(dict.fromkeys(st.pose for st in plan.starts))
    vmax = plan.budget
    bounds = [0.5, 1.5, 2.5, 3.5, 4.5, 6.5, 10.5, vmax + 0.5] if vmax > 10 else list(np.arange(0.5, vmax + 1.0))
    cmap = ListedColormap(plt.get_cmap("viridis")(np.linspace(0.0, 0.95, len(bounds) - 1)))
    norm = BoundaryNorm(bounds, cmap.N)
    paths = []
    for t in plan.tuners:
        fig, axes = plt.subplots(1, len(poses), figsize=(4.6 * len(poses) + 1.2, 4.2), squeeze=False)
        image = None
        for ax, pose in zip(axes[0], poses, strict=True):
            mine = [r for r in rows if r["tuner"] == t and r["seed"] == seed
                    and (None if r["pose"] is None else tuple(r["pose"])) == pose]
            qs = sorted({r["log_q"] for r in mine})
            rs = sorted({r["log_r"] for r in mine})
            if plan.sampling == "grid" and qs and rs:
                grid = np.full((len(rs), len(qs)), np.nan)
                for r in mine:
                    if r["met"]:
                        grid[rs.index(r["log_r"]), qs.index(r["log_q"])] = r["reps_to_spec"]
                dq = (qs[1] - qs[0]) if len(qs) > 1 else 1.0
                dr = (rs[1] - rs[0]) if len(rs) > 1 else 1.0
                extent = (qs[0] - dq / 2, qs[-1] + dq / 2, rs[0] - dr / 2, rs[-1] + dr / 2)
                image = ax.imshow(grid, origin="lower", extent=extent, cmap=cmap, norm=norm, aspect="auto")
                for r in mine:
                    text = str(r["reps_to_spec"]) if r["met"] else "x"
                    ax.text(r["log_q"], r["log_r"], text, ha="center", va="center", fontsize=11,
                            color="white" if r["met"] and r["reps_to_spec"] > 3 else "black",
                            fontweight="bold")
                ax.set_xticks(qs)
                ax.set_yticks(rs)
            else:
                met = [r for r in mine if r["met"]]
                unmet = [r for r in mine if not r["met"]]
                image = ax.scatter([r["log_q"] for r in met], [r["log_r"] for r in met],
                                   c=[r["reps_to_spec"] for r in met], cmap=cmap, norm=norm, s=60, edgecolors="k")
                ax.scatter([r["log_q"] for r in unmet], [r["log_r"] for r in unmet], marker="x", c="red", s=60,
                           label="spec not met")
                if unmet:
                    ax.legend(loc="lower right", fontsize=8)
            qq = np.linspace(Q_RANGE[0], Q_RANGE[1], 2)
            for x, style in ((0.0, ":"), (4.5, "--")):  # identity ratio; the stability limit of v0's default task
                ax.plot(qq, qq - x, style, color="grey", lw=0.8)
            lo_q = min(r["log_q"] for r in mine) if mine else 0.0
            hi_q = max(r["log_q"] for r in mine) if mine else 6.0
            lo_r = min(r["log_r"] for r in mine) if mine else -6.0
            hi_r = max(r["log_r"] for r in mine) if mine else 0.0
            ax.set_xlim(lo_q - 1.0, hi_q + 1.0)
            ax.set_ylim(lo_r - 1.0, hi_r + 1.0)
            ax.set_xlabel("log10 Q (start)")
            ax.set_ylabel("log10 R (start)")
            title = t if pose is None else f"{t}, pose {pose[0]:g}, {pose[1]:g}"
            n_met = sum(r["met"] for r in mine)
            ax.set_title(f"{title}: {n_met}/{len(mine)} met", fontsize=10)
        if image is not None:
            bar = fig.colorbar(image, ax=list(axes[0]), ticks=[(a + b) / 2 for a, b in zip(bounds, bounds[1:],
                                                                                             strict=False)])
            bar.ax.set_yticklabels([f"{int(a + 0.5)}" if b - a == 1 else f"{int(a + 0.5)}-{int(b - 0.5)}"
                                    for a, b in zip(bounds, bounds[1:], strict=False)])
            bar.set_label("repetitions to the spec (probes counted); x: not met")
        fig.suptitle(f"{plan.env_id}, seed {seed}, budget {plan.budget}; dotted: Q/R = 1, dashed: Q/R = 10^4.5",
                     fontsize=9)
        path = out / f"map_{t.replace(':', '_').replace('/', '_')}.png"
        fig.savefig(path, dpi=110, bbox_inches="tight")
        plt.close(fig)
        paths.append(path)
    return paths


def run_convergence(plan: ConvergencePlan, executor: Any, out: Path, command: str, *, resume: bool = False,
                    force: bool = False, echo: Echo = log_line, bar: BarFactory = no_bar,
                    prepare: Callable[[], object] | None = None) -> dict[str, Any]:
    """Run ``plan``'s jobs on ``executor`` (resumably), print the summary, write the files and the maps into ``out``.

    Args:
        plan: From :func:`plan_convergence`.
        executor: Where the jobs run.
        out: The run directory (held by the caller).
        command: The command line (in ``convergence.json`` and ``summary.md``).
        resume: Continue the run in ``out`` (the same configuration).
        force: Start over where a run is (it is moved aside).
        echo: Where the summary and the written paths go.
        bar: The progress bar of the jobs.
        prepare: Called once before the jobs (the command runs the robust ILC's nominal sweep there, so that the
            workers find it cached).

    Returns:
        ``{"summary": [...], "rows": [...], "files": [...]}``.

    Raises:
        ValueError: A run in ``out`` in the way, or a resume of another configuration.
    """
    from winding_env.parallel import SerialExecutor, run_jobs

    _prepare(out, plan.config(), resume, force, echo)
    if prepare is not None:
        prepare()
    jobs = plan.jobs(out)
    (out / "jobs").mkdir(parents=True, exist_ok=True)
    with bar(total=len(jobs), desc=f"convergence map: {len(plan.tuners)} tuner(s) x {len(plan.starts)} start(s) x "
                                   f"{len(plan.seeds)} seed(s)", unit="job") as b:
        if isinstance(executor, SerialExecutor):  # it runs a job inside submit: one at a time, so the bar moves
            rows = [run_jobs(executor, run_convergence_job, [job], progress=lambda: b.update(1))[0] for job in jobs]
        else:
            rows = run_jobs(executor, run_convergence_job, jobs, progress=lambda: b.update(1))
    summary = summarise(rows, plan.tuners)
    echo(summary_markdown(summary, plan.env_id))
    files = write_files(out, plan, rows, summary, command)
    files += draw_maps(out, plan, rows)
    echo("wrote " + ", ".join(str(p) for p in files))
    return {"summary": summary, "rows": rows, "files": [str(p) for p in files]}


def robust_sweep_preparer(plan: ConvergencePlan) -> Callable[[], object] | None:
    """What runs the robust ILC's nominal sweep of the plan's task once, before the jobs (None: no tuner needs it).

    The sweep holds the pose of each start (v1), so one is run per pose of the plan.
    """
    if "ilc-robust" not in plan.tuners:
        return None

    def prepare() -> None:
        import gymnasium as gym

        from agents.ilc.sweep import env_task, nominal_sweep
        from agents.space import initial_weights_of

        for start in {st.pose: st for st in plan.starts}.values():  # one start per pose: its env's task
            env = gym.make(plan.env_id, **plan.env_kwargs, **start.env_kwargs())
            try:
                env_id, kwargs = env_task(env)
                pose = (initial_weights_of(env) or {}).get("pose")
            finally:
                env.close()
            nominal_sweep(env_id, kwargs, pose)

    return prepare
