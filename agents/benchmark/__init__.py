"""A held-out benchmark of tuners under changing conditions, on equal repetition budgets.

:mod:`.protocol` defines an episode (one scenario, one held-out seed, ``episode_length + 1``
repetitions, every one counted) and the tuners; :mod:`.offline` the work some tuners do before
the episodes (on the nominal plant, on other seeds); :mod:`.metrics` what an episode scores;
:mod:`.report` the table, CSV files and pictures. ``scripts/benchmark.py`` is the command line.
"""

from agents.benchmark.metrics import METRICS, aggregate, episode_metrics
from agents.benchmark.protocol import (
    BUILTIN,
    DEFAULT_SEEDS,
    OFFLINE_SEED,
    EpisodeResult,
    EpisodeTask,
    load_plugin,
    make_tuner,
    run_episode,
)

__all__ = [
    "BUILTIN",
    "DEFAULT_SEEDS",
    "METRICS",
    "OFFLINE_SEED",
    "EpisodeResult",
    "EpisodeTask",
    "aggregate",
    "episode_metrics",
    "load_plugin",
    "make_tuner",
    "run_episode",
]
