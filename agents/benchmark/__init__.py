"""A held-out benchmark of tuners under changing conditions, on equal repetition budgets, and the other readings.

:mod:`.protocol` defines an episode (one scenario, one held-out seed, ``episode_length + 1``
repetitions, every one counted; :class:`EpisodeJob`, :func:`run_episode`) and the tuners (the
table :data:`TUNERS`: one row per tuner, its name, factory and offline need); :mod:`.offline` the
work some tuners do before the episodes (on the nominal plant, on other seeds); :mod:`.oracle` the
oracle bound (a grid's best tied weights at every repetition, knowing its conditions) over :mod:`.grid` (tied
settings at many plants, which ``fixed-robust`` reads too); :mod:`.metrics` what an episode scores;
:mod:`.report` the table, CSV files and pictures; :mod:`.runner` a whole run
(``scripts/benchmark.py``). Beside it: :mod:`.calibration` (tied weights over the schedules of the
scenarios, the nominal-best rule) and :mod:`.landscape` (``scripts/landscape.py``), :mod:`.paper`
(the paper's comparison, Tables 1-3 and figures: ``scripts/compare.py``), :mod:`.scaling` (scale-out)
and :mod:`.soak` (leaks: ``scripts/soak.py``); :mod:`.progress` is how they report progress.
"""

from agents.benchmark.metrics import METRICS, aggregate, episode_metrics
from agents.benchmark.protocol import (
    BUILTIN,
    DEFAULT_SEEDS,
    NEEDS_OFFLINE,
    OFFLINE_SEED,
    TUNERS,
    EpisodeJob,
    EpisodeResult,
    TunerEntry,
    load_plugin,
    make_tuner,
    run_episode,
)

__all__ = [
    "BUILTIN",
    "DEFAULT_SEEDS",
    "METRICS",
    "NEEDS_OFFLINE",
    "OFFLINE_SEED",
    "TUNERS",
    "EpisodeJob",
    "EpisodeResult",
    "TunerEntry",
    "aggregate",
    "episode_metrics",
    "load_plugin",
    "make_tuner",
    "run_episode",
]
