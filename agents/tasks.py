"""Deprecated: the module is :mod:`agents.jobs` (an executor's unit of work is a *job*).

Every name of :mod:`agents.jobs` is still importable from here, and the old names ``TuningTask``
and ``run_tuning_task`` too, with a ``DeprecationWarning``; both go in the next version.
"""

from __future__ import annotations

import warnings
from typing import Any

from agents import jobs

#: Old name -> new name.
RENAMED: dict[str, str] = {"TuningTask": "TuningJob", "run_tuning_task": "run_tuning_job"}


def __getattr__(name: str) -> Any:
    new = RENAMED.get(name, name)
    if not hasattr(jobs, new):
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    warnings.warn(f"{__name__}.{name} is deprecated: use agents.jobs.{new}", DeprecationWarning, stacklevel=2)
    return getattr(jobs, new)
