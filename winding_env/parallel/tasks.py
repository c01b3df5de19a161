"""Deprecated: the module is :mod:`winding_env.parallel.jobs` (an executor's unit of work is a *job*).

Every name of :mod:`~winding_env.parallel.jobs` is still importable from here, and the old names
``RepetitionTask`` and ``run_repetition_task`` too, with a ``DeprecationWarning``; both go in the
next version.
"""

from __future__ import annotations

import warnings
from typing import Any

from winding_env.parallel import jobs

#: Old name -> new name.
RENAMED: dict[str, str] = {"RepetitionTask": "RepetitionJob", "run_repetition_task": "run_repetition_job"}


def __getattr__(name: str) -> Any:
    new = RENAMED.get(name, name)
    if not hasattr(jobs, new):
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    warnings.warn(f"{__name__}.{name} is deprecated: use winding_env.parallel.jobs.{new}", DeprecationWarning,
                  stacklevel=2)
    return getattr(jobs, new)
