"""The planner's readings: the references the package ships, and the IPOPT planner against the Gauss-Newton one.

**Shipped references.** :func:`shipped_configurations` lists what the registered envs and the scenario presets
load: every id of ``winding_env.ENV_VERSIONS``, every product a preset scenario starts with or switches to
(``changeover`` -> ``tetra80-fast``), at the product's own layers (the default task) and at 1 layer (the
benchmark's and the comparisons' task), each through the configuration ``gym.make`` builds
(``config_from_kwargs`` and ``task_of``). :func:`ship` plans each one (or loads it from the given cache,
never from the shipped directory) and copies its cache entry, byte for byte, into a directory, e.g.
``winding_env/planner/shipped/``.

**Planner bench.** :func:`bench` plans each case from scratch (no cache) with the planner of the registered
tasks (``PlannerConfig.method="ipopt"``) and with the Gauss-Newton one (``"gauss-newton"``), alternating the
two ``repeats`` times in one process, and reports per case the median wall times and their ratio, the largest
deviation of the Gauss-Newton plan from the IPOPT one (TCP path, m; joints, rad), both plans' planner cost
(:func:`planner_cost`, eq:pp:nmpc summed over the whole reference) and the exact post-check of each
(``PlannerReport``: feasibility, clearances, velocity ratio).
"""

from __future__ import annotations

import logging
import shutil
import statistics
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from winding_env import ENV_VERSIONS, version_kwargs
from winding_env.envs.config import config_from_kwargs
from winding_env.planner import PlannerConfig, PlannerReport, plan_with_report
from winding_env.planner import cache as plan_cache
from winding_env.planner.openloop import build_plan, task_pattern, tcp_positions
from winding_env.planner.thread import build_schedule, thread_penalty
from winding_env.products import get_product
from winding_env.reference import Reference, TaskConfig, build_reference
from winding_env.scenarios import PRESETS

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class ShippedConfiguration:
    """One configuration whose planned reference ships with the package.

    Attributes:
        env_id: The registered id.
        product: The product's name.
        layers: The layer override (None: the product's own).
        task: The task ``gym.make`` builds for it.
        planner: The planner settings ``gym.make`` builds for it.
    """

    env_id: str
    product: str
    layers: int | None
    task: TaskConfig
    planner: PlannerConfig

    @property
    def key(self) -> str:
        """The cache key of its entry."""
        return plan_cache.cache_key(self.task, self.planner)

    @property
    def label(self) -> str:
        """``env_id product layers``."""
        layers = get_product(self.product).layers if self.layers is None else self.layers
        return f"{self.env_id} {self.product} {layers} layer{'s' if layers != 1 else ''}"


def shipped_configurations() -> list[ShippedConfiguration]:
    """The configurations the registered envs and the preset scenarios load (module docstring), without repeats."""
    products: list[str] = []
    for scenario in PRESETS.values():
        products += [name for name in scenario.products() if name not in products]
    out: list[ShippedConfiguration] = []
    seen: set[str] = set()
    for env_id in ENV_VERSIONS:
        for name in products:
            for layers in (None, 1):
                config = config_from_kwargs(**{**version_kwargs(env_id), "layers": layers})
                entry = ShippedConfiguration(env_id, name, layers, config.task_of(get_product(name)), config.planner)
                if entry.key not in seen:
                    seen.add(entry.key)
                    out.append(entry)
    return out


def ship(directory: Path, cache_dir: Path | None = None,
         configurations: Iterable[ShippedConfiguration] | None = None) -> list[tuple[ShippedConfiguration, float]]:
    """Plan (or load from ``cache_dir``) each configuration and copy its entry into ``directory``.

    Returns:
        ``[(configuration, planning wall time of its entry, s)]``.
    """
    directory.mkdir(parents=True, exist_ok=True)
    source = plan_cache.default_cache_dir() if cache_dir is None else cache_dir
    out = []
    for entry in shipped_configurations() if configurations is None else configurations:
        _, report = plan_with_report(entry.task, entry.planner, cache_dir=source, shipped=False)
        for path in plan_cache.entry_paths(source, entry.key):
            shutil.copyfile(path, directory / path.name)
        logger.info("shipped %s (%s)", entry.label, entry.key[:12])
        out.append((entry, report.wall_time))
    return out


def planner_cost(task: TaskConfig, config: PlannerConfig, reference: Reference) -> float:
    """The cost of eq:pp:nmpc (the terms of :mod:`winding_env.planner.nlp`) summed over a whole reference.

    ``sum_k ||p_k - p^pp_k||^2_Qbar + w_vertex phi_k ||p_k - v_k||^2 + w_align (1 - phi_k) Psi_thread(p_k)
    + w_ori ||z_k - z_down||^2 + ||u_k - u_{k-1}||^2_Rbar`` with ``u_{-1} = 0``, on the exact TCP positions.
    """
    geometric = build_reference(task)
    schedule = build_schedule(geometric.n_samples, geometric.waypoints, geometric.waypoint_samples,
                              task.core.vertices, task_pattern(task), config.n_taper)
    q, u = np.asarray(reference.q), np.asarray(reference.u)
    p, z, _ = tcp_positions(q, np.array(task.tcp_offset))
    e = p - geometric.p
    ev = p - schedule.vertex
    du = np.diff(np.vstack([np.zeros((1, u.shape[1])), u]), axis=0)
    cost = (np.sum(np.array(config.q_bar) * e**2) + config.w_vertex * np.sum(schedule.taper * np.sum(ev**2, axis=1))
            + config.w_align * np.sum((1.0 - schedule.taper)
                                      * thread_penalty(p, schedule.anchor, schedule.tangent, config.align_eps))
            + config.w_ori * np.sum((z - np.array([0.0, 0.0, -1.0]))**2) + np.sum(np.array(config.r_bar) * du**2))
    return float(cost)


#: The bench's cases: name -> (env id, layers).
BENCH_CASES: dict[str, tuple[str, int]] = {
    "v0-1": ("TetraWinding-v0", 1),
    "v0-4": ("TetraWinding-v0", 4),
    "v1-1": ("TetraWinding-v1", 1),
    "v1-4": ("TetraWinding-v1", 4),
}

#: The planner of the registered tasks and the faster one (``PlannerConfig.method``), in the bench's order.
PLANNERS: tuple[str, str] = ("ipopt", "gauss-newton")


@dataclass(frozen=True)
class BenchRow:
    """One case of the bench (lengths in m, angles in rad, times in s)."""

    case: str
    n_samples: int
    walls: dict[str, list[float]]
    max_path_deviation: float
    max_joint_deviation: float
    cost: dict[str, float]
    reports: dict[str, PlannerReport]

    @property
    def medians(self) -> dict[str, float]:
        """Median wall time per planner."""
        return {name: statistics.median(w) for name, w in self.walls.items()}

    @property
    def speedup(self) -> float:
        """Median IPOPT wall time over median Gauss-Newton wall time."""
        return self.medians[PLANNERS[0]] / self.medians[PLANNERS[1]]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dictionary."""
        return {"case": self.case, "n_samples": self.n_samples, "walls": self.walls, "medians": self.medians,
                "speedup": self.speedup, "max_path_deviation": self.max_path_deviation,
                "max_joint_deviation": self.max_joint_deviation, "cost": self.cost,
                "reports": {name: r.to_dict() for name, r in self.reports.items()}}


def bench_case(case: str, repeats: int = 3,
               progress: Callable[[str], None] | None = None) -> BenchRow:
    """Plan ``case`` (a key of :data:`BENCH_CASES`) with both planners, alternating, ``repeats`` times each.

    Raises:
        ValueError: On an unknown case or ``repeats < 1``.
    """
    if case not in BENCH_CASES:
        raise ValueError(f"unknown case {case!r}; known: {', '.join(BENCH_CASES)}")
    if repeats < 1:
        raise ValueError(f"repeats must be at least 1, got {repeats}")
    env_id, layers = BENCH_CASES[case]
    config = config_from_kwargs(**{**version_kwargs(env_id), "layers": layers})
    walls: dict[str, list[float]] = {name: [] for name in PLANNERS}
    plans: dict[str, tuple[Reference, PlannerReport]] = {}
    for i in range(repeats):
        for name in PLANNERS if i % 2 == 0 else PLANNERS[::-1]:
            start = time.perf_counter()
            plans[name] = build_plan(config.task, replace(config.planner, method=name))
            walls[name].append(time.perf_counter() - start)
            if progress is not None:
                progress(f"{case} {name} {i + 1}/{repeats}: {walls[name][-1]:.1f} s")
    (old, old_report), (new, new_report) = plans[PLANNERS[0]], plans[PLANNERS[1]]
    return BenchRow(
        case=case, n_samples=old_report.n_samples, walls=walls,
        max_path_deviation=float(np.max(np.linalg.norm(np.asarray(new.p) - np.asarray(old.p), axis=1))),
        max_joint_deviation=float(np.max(np.abs(np.asarray(new.q) - np.asarray(old.q)))),
        cost={name: planner_cost(config.task, config.planner, ref) for name, (ref, _) in plans.items()},
        reports={PLANNERS[0]: old_report, PLANNERS[1]: new_report},
    )


def bench(cases: Sequence[str], repeats: int = 3, progress: Callable[[str], None] | None = None) -> list[BenchRow]:
    """:func:`bench_case` of each case."""
    return [bench_case(case, repeats, progress) for case in cases]


def bench_markdown(rows: Sequence[BenchRow]) -> str:
    """The bench as a Markdown table (times in s, deviations in mm and rad, clearances in mm)."""
    a, b = PLANNERS
    lines = [f"| case | samples | {a} median s | {b} median s | ratio | max path dev mm | max joint dev rad "
             f"| cost {a} | cost {b} | post-check {a} | post-check {b} |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        m = r.medians
        lines.append(f"| {r.case} | {r.n_samples} | {m[a]:.1f} | {m[b]:.1f} | {r.speedup:.2f} | "
                     f"{1e3 * r.max_path_deviation:.2e} | {r.max_joint_deviation:.2e} | {r.cost[a]:.9g} | "
                     f"{r.cost[b]:.9g} | {_check(r.reports[a])} | {_check(r.reports[b])} |")
    return "\n".join(lines)


def _check(report: PlannerReport) -> str:
    body = "" if report.min_nozzle_body_clearance is None else f", body {1e3 * report.min_nozzle_body_clearance:.2f}"
    state = "feasible" if report.feasible else "VIOLATES " + "; ".join(report.violations)
    return (f"{state}: core {1e3 * report.min_clearance:.2f}, self {1e3 * report.min_self_distance:.0f}{body}, "
            f"v {report.max_velocity_ratio:.3f}, failed {report.failed_solves}")
