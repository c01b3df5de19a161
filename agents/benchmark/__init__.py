"""A held-out benchmark of tuners under changing conditions, on equal repetition budgets.

:mod:`.protocol` defines an episode (one scenario, one held-out seed, ``episode_length + 1``
repetitions, every one counted; :class:`EpisodeJob`, :func:`run_episode`) and the tuners (the
table :data:`TUNERS`: one row per tuner, its name, factory and offline need); :mod:`.offline` the
work some tuners do before the episodes (on the nominal plant, on other seeds); :mod:`.metrics`
what an episode scores; :mod:`.report` the table, CSV files and pictures; :mod:`.scaling` how
the episodes scale out. ``scripts/benchmark.py`` is the command line.
"""

import warnings
from typing import Any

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


def __getattr__(name: str) -> Any:
    if name == "EpisodeTask":
        warnings.warn("agents.benchmark.EpisodeTask is deprecated: use EpisodeJob", DeprecationWarning, stacklevel=2)
        return EpisodeJob
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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
