"""Set the adaptive BO tuners' hyper-parameters on training seeds: a small selection study.

For each variant of :data:`~agents.benchmark.protocol.NEEDS_BOTORCH` (``bo-safe``, ``bo-et``, ``bo-tv``) and each
candidate config (overrides of its :mod:`agents.bo.adaptive.config` fields), every (scenario, seed) episode runs as
the benchmark runs it (:class:`~agents.benchmark.protocol.EpisodeJob`, :func:`~agents.benchmark.protocol.run_episode`,
``hold=True``, ``episode_length + 1`` repetitions), warm-started from the same offline work as the benchmark's
``bo-warm`` (the nominal-best sweep and offline tied BO on the nominal plant, :func:`agents.benchmark.runner.
run_offline`; its BO budget is a parameter, recorded). The seeds must be training seeds (>= :data:`~agents.
benchmark.protocol.OFFLINE_SEED`): the held-out seeds of the benchmark (< 1000) are refused, so that no held-out
seed ever sets a hyper-parameter.

A config's score is its mean yield over the episodes (the fraction of repetitions meeting every target), ties
broken by the lower mean scrap (:mod:`agents.benchmark.metrics`), then by the candidate order. A variant's
*chosen* config is the best one, unless the variant's current default is among the candidates and the best beats
it by at most one repetition of the study's (then the default stays: one repetition is within the noise).

:func:`run_selection` writes ``selection.json`` (the study's configuration, the offline cost, every episode's
metrics, the rows and the choice) and ``selection.md`` (the table) to its directory; every episode logs to
``episodes/`` and a killed study resumes. ``python scripts/select_bo.py`` (:mod:`agents.cli.select_bo`) is its
command line.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.base import jsonable
from agents.benchmark.calibration import check_schedule, resolve_scenarios
from agents.benchmark.protocol import NEEDS_BOTORCH, OFFLINE_SEED, EpisodeJob, adaptive_config, run_episode
from agents.benchmark.runner import run_offline
from agents.runs.progress import BarFactory, Echo, log_line, no_bar
from winding_env.parallel import run_jobs
from winding_env.parallel.jobs import check_env_id

#: The candidate configs of the study by default, every other field at its default: the set that set the
#: defaults of :mod:`agents.bo.adaptive.config` (docs/results/v1.md), so that the command without ``--candidate``
#: reruns that study.
DEFAULT_CANDIDATES: dict[str, tuple[dict[str, Any], ...]] = {
    "bo-tv": ({"eps": 0.01}, {"eps": 0.03}, {"eps": 0.1}, {"eps": 0.2}, {"eps": 0.3}),
    "bo-et": ({"threshold": 2.0, "patience": 2}, {"threshold": 4.0, "patience": 2}, {"threshold": 8.0, "patience": 2}),
    "bo-safe": ({"safety_beta": 1.0}, {"safety_beta": 4.0}, {"safety_beta": 9.0}, {"safety_beta": 16.0}),
}


def normalise(variant: str, overrides: Mapping[str, Any]) -> dict[str, Any]:
    """``overrides`` with an integer given for a float field made a float (``threshold=2`` is ``2.0``), so that
    one config has one label and one log name however it was typed.

    Raises:
        ValueError: As :func:`~agents.benchmark.protocol.adaptive_config`.
    """
    defaults = adaptive_config(variant, {})
    out = {}
    for key, value in overrides.items():
        if isinstance(getattr(defaults, key, None), float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        out[key] = value
    adaptive_config(variant, out)
    return out


def config_label(variant: str, overrides: Mapping[str, Any]) -> str:
    """A candidate's name in the results: ``"bo-tv[eps=0.01]"`` (``"bo-tv[default]"`` without overrides)."""
    inner = ",".join(f"{k}={overrides[k]:g}" if isinstance(overrides[k], float) else f"{k}={overrides[k]}"
                     for k in sorted(overrides))
    return f"{variant}[{inner or 'default'}]"


@dataclass(frozen=True)
class SelectionConfig:
    """What a selection study runs.

    Attributes:
        env_id: The registered env of every episode and of the offline work.
        env_kwargs: The rest of ``gym.make`` 's keyword arguments (e.g. ``{"layers": 1}``).
        scenarios: Scenario preset names.
        seeds: Training seeds of the episodes' resets (each >= :data:`OFFLINE_SEED`).
        episode_length: Steps after each reset (the budget is one more).
        offline_budget: Evaluations of the offline tied BO of the warm start (the benchmark's default is 100).
        candidates: Variant -> candidate configs (overrides of its config's fields; ``{}`` is its defaults).
    """

    env_id: str
    env_kwargs: dict[str, Any]
    scenarios: tuple[str, ...]
    seeds: tuple[int, ...]
    episode_length: int = 20
    offline_budget: int = 30
    candidates: dict[str, tuple[dict[str, Any], ...]] = field(default_factory=lambda: dict(DEFAULT_CANDIDATES))

    def __post_init__(self) -> None:
        """Validate the study.

        Raises:
            ValueError: On an unregistered env, no scenario or an unknown one, no seed, a repeated seed or one
                below :data:`OFFLINE_SEED` (a held-out seed), a bad episode length or offline budget, an unknown
                variant, no candidate or a repeated one, or a candidate its config refuses.
        """
        check_env_id(self.env_id)
        if not self.scenarios:
            raise ValueError("a selection study needs at least one scenario")
        if not self.seeds:
            raise ValueError("a selection study needs at least one training seed")
        if len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"the seeds must not repeat, got {list(self.seeds)}")
        held_out = [s for s in self.seeds if isinstance(s, bool) or not isinstance(s, int) or s < OFFLINE_SEED]
        if held_out:
            raise ValueError(f"hyper-parameters are set on training seeds (>= {OFFLINE_SEED}) only; seeds below "
                             f"{OFFLINE_SEED} are the benchmark's held-out seeds, got {held_out}")
        if isinstance(self.episode_length, bool) or not isinstance(self.episode_length, int) \
                or not 1 <= self.episode_length <= 1000:
            raise ValueError(f"episode_length must be an integer in [1, 1000], got {self.episode_length!r}")
        if isinstance(self.offline_budget, bool) or not isinstance(self.offline_budget, int) \
                or not 2 <= self.offline_budget <= 10_000:
            raise ValueError(f"offline_budget must be an integer in [2, 10000], got {self.offline_budget!r}")
        if not self.candidates:
            raise ValueError("a selection study needs at least one variant with candidates")
        for variant, configs in self.candidates.items():
            if variant not in NEEDS_BOTORCH:
                raise ValueError(f"unknown variant {variant!r}; the adaptive BO tuners are {', '.join(NEEDS_BOTORCH)}")
            if not configs:
                raise ValueError(f"{variant}: no candidate config")
            labels = [config_label(variant, c) for c in configs]
            if len(set(labels)) != len(labels):
                raise ValueError(f"{variant}: a candidate config is given twice ({labels})")
            for overrides in configs:
                adaptive_config(variant, overrides)
        resolved, definitions = resolve_scenarios(list(self.scenarios), self.env_id)
        if definitions:
            raise ValueError("a selection study runs scenario presets by name only")
        for scenario in resolved:
            check_schedule(scenario, list(self.seeds), self.episode_length)

    @property
    def repetitions(self) -> int:
        """Repetitions one candidate runs: scenarios x seeds x (episode length + 1)."""
        return len(self.scenarios) * len(self.seeds) * (self.episode_length + 1)

    def to_dict(self) -> dict[str, Any]:
        """The study's configuration, as ``selection.json`` records it."""
        data = asdict(self)
        data["candidates"] = {v: [dict(c) for c in cs] for v, cs in self.candidates.items()}
        return {"kind": "bo-selection", **data}


def score_rows(episodes: Sequence[dict[str, Any]], study: SelectionConfig) -> list[dict[str, Any]]:
    """One row per (variant, candidate), in the study's order: mean yield and scrap over its episodes, per scenario.

    Args:
        episodes: ``{"variant", "config", "scenario", "seed", "metrics"}`` (:func:`agents.benchmark.metrics.
            episode_metrics`).
        study: The study.

    Raises:
        ValueError: If a candidate has no episode.
    """
    rows = []
    for variant, configs in study.candidates.items():
        for overrides in configs:
            label = config_label(variant, overrides)
            mine = [ep for ep in episodes if ep["variant"] == variant and ep["config"] == dict(overrides)]
            if not mine:
                raise ValueError(f"no episode of {label}")
            per_scenario = {sc: float(np.mean([ep["metrics"]["yield"] for ep in mine if ep["scenario"] == sc]))
                            for sc in study.scenarios if any(ep["scenario"] == sc for ep in mine)}
            rows.append({"variant": variant, "config": dict(overrides), "label": label,
                         "is_default": adaptive_config(variant, overrides) == adaptive_config(variant, {}),
                         "episodes": len(mine),
                         "yield": float(np.mean([ep["metrics"]["yield"] for ep in mine])),
                         "scrap": float(np.mean([ep["metrics"]["scrap"] for ep in mine])),
                         "worst_max_error_mm": float(np.max([ep["metrics"]["worst_max_error_mm"] for ep in mine])),
                         "yield_by_scenario": per_scenario})
    return rows


def choose(rows: Sequence[dict[str, Any]], repetitions: int) -> dict[str, dict[str, Any]]:
    """Each variant's best and chosen candidate (module docstring).

    Args:
        rows: :func:`score_rows`.
        repetitions: Repetitions behind each row's mean yield (one repetition is ``1 / repetitions`` of yield).

    Returns:
        Variant -> ``{"best": label, "chosen": label, "config": overrides of the chosen, "kept_default": bool,
        "margin_repetitions": how many repetitions the best beats the default by (None without a default)}``.

    Raises:
        ValueError: If ``repetitions < 1``.
    """
    if repetitions < 1:
        raise ValueError(f"repetitions must be positive, got {repetitions}")
    out: dict[str, dict[str, Any]] = {}
    for variant in dict.fromkeys(r["variant"] for r in rows):
        mine = [r for r in rows if r["variant"] == variant]
        best = min(range(len(mine)), key=lambda j: (-mine[j]["yield"], mine[j]["scrap"], j))
        default = next((r for r in mine if r["is_default"]), None)
        chosen, margin, kept = mine[best], None, False
        if default is not None:
            margin = (mine[best]["yield"] - default["yield"]) * repetitions
            if mine[best] is not default and margin <= 1.0 + 1e-9:
                chosen, kept = default, True
        out[variant] = {"best": mine[best]["label"], "chosen": chosen["label"], "config": dict(chosen["config"]),
                        "kept_default": kept,
                        "margin_repetitions": None if margin is None else round(float(margin), 6)}
    return out


def selection_table(rows: Sequence[dict[str, Any]], choice: Mapping[str, Mapping[str, Any]],
                    study: SelectionConfig) -> str:
    """The study's Markdown table: a row per candidate, the chosen ones marked."""
    head = ["config", "yield", "scrap", "worst max error (mm)", *[f"yield {s}" for s in study.scenarios], "chosen"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        mark = ""
        c = choice[r["variant"]]
        if c["chosen"] == r["label"]:
            mark = "chosen (default kept: best within one repetition)" if c["kept_default"] else "chosen"
        elif c["best"] == r["label"]:
            mark = "best"
        if r["is_default"]:
            mark = f"{mark}, current default" if mark else "current default"
        cells = [r["label"], f"{r['yield']:.3f}", f"{r['scrap']:.3f}", f"{r['worst_max_error_mm']:.2f}",
                 *[f"{r['yield_by_scenario'].get(s, math.nan):.3f}" for s in study.scenarios], mark]
        lines.append("| " + " | ".join(cells) + " |")
    n = study.repetitions
    lines.append("")
    lines.append(f"{study.env_id} {study.env_kwargs}, scenarios {' '.join(study.scenarios)}, training seeds "
                 f"{' '.join(map(str, study.seeds))}, episode length {study.episode_length}: {n} repetitions per "
                 f"config (one repetition = {1 / n:.4f} of yield); warm start: nominal-best sweep + offline tied BO "
                 f"of {study.offline_budget} evaluations.")
    return "\n".join(lines) + "\n"


def _log_name(variant: str, overrides: Mapping[str, Any], scenario: str, seed: int) -> str:
    inner = "_".join(f"{k}-{overrides[k]}" for k in sorted(overrides)) or "default"
    return f"{variant}__{inner}__{scenario}__s{seed}.jsonl"


def run_selection(study: SelectionConfig, executor: Any, out: Path, bar: BarFactory = no_bar,
                  echo: Echo = log_line) -> dict[str, Any]:
    """Run the study on ``executor`` into ``out``; write ``selection.json`` and ``selection.md``.

    Args:
        study: The study.
        executor: Where the offline sweep and the episodes run.
        out: The study's directory (logs under ``offline/`` and ``episodes/``: a rerun resumes).
        bar: The progress bars (offline jobs, episodes).
        echo: Where the table and the written paths go.

    Returns:
        What ``selection.json`` holds: ``{"config", "offline_repetitions", "rows", "choice", "episodes"}``.
    """
    out.mkdir(parents=True, exist_ok=True)
    offline_config = {"env": study.env_kwargs, "env_id": study.env_id, "bo_offline_budget": study.offline_budget}
    variants = list(study.candidates)
    warm = run_offline(offline_config, variants, out, executor, bar=bar)["bo-warm"]
    offline = jsonable(warm)
    jobs, keys = [], []
    for variant, configs in study.candidates.items():
        for overrides in configs:
            for scenario in study.scenarios:
                for seed in study.seeds:
                    jobs.append(EpisodeJob(
                        tuner=variant, scenario=scenario, seed=seed, env_kwargs=study.env_kwargs,
                        budget=study.episode_length + 1,
                        log_path=str(out / "episodes" / _log_name(variant, overrides, scenario, seed)),
                        offline=offline, label=config_label(variant, overrides), env_id=study.env_id,
                        config=dict(overrides)))
                    keys.append((variant, dict(overrides), scenario, seed))
    (out / "episodes").mkdir(exist_ok=True)
    with bar(total=len(jobs), desc="selection episodes", unit="episode") as b:
        results = run_jobs(executor, run_episode, jobs, progress=lambda: b.update(1))
    episodes = [{"variant": v, "config": c, "label": config_label(v, c), "scenario": sc, "seed": seed,
                 "metrics": res.metrics, "wall_time_s": res.wall_time_s,
                 "tuner_ms_per_rep": 1e3 * res.tuner_time_s / max(len(res.evaluations), 1)}
                for (v, c, sc, seed), res in zip(keys, results, strict=True)]
    rows = score_rows(episodes, study)
    choice = choose(rows, study.repetitions)
    table = selection_table(rows, choice, study)
    data = {"config": study.to_dict(), "offline_repetitions": int(warm["repetitions"]), "rows": rows,
            "choice": choice, "episodes": episodes}
    (out / "selection.json").write_text(json.dumps(jsonable(data), indent=1, allow_nan=True))
    (out / "selection.md").write_text(table)
    echo(table)
    echo("chosen: " + ", ".join(f"{v}: {c['chosen']}" for v, c in choice.items()))
    echo(f"written: {out / 'selection.json'}, {out / 'selection.md'}")
    return data
