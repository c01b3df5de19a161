"""Open-loop NMPC path planner (eq:pp:nmpc): geometric path -> feasible reference (p*, q*, u*).

Public entry points::

    from winding_env.planner import PlannerConfig, plan_reference, plan_with_report

    ref = plan_reference(TaskConfig(layers=1))                # a winding_env.reference.Reference
    ref, report = plan_with_report(TaskConfig(layers=1))      # plus a PlannerReport

Planning runs once per (task, planner configuration, URDF, format version) and is cached on disk
(:mod:`.cache`: one process plans an entry while the others wait for it, a corrupted entry is
rebuilt, an unwritable directory falls back to a temporary one). The references of the registered
tasks ship with the package (:data:`.cache.SHIPPED_DIR`, read behind the user's cache and
validated the same way), so that their first use plans nothing. The model, constraints and
constants are documented in :mod:`.openloop`, :mod:`.nlp`, :mod:`.thread` (``Psi_thread``) and
:mod:`.collision` (clearances).
"""

from __future__ import annotations

import logging
import time
from dataclasses import replace
from pathlib import Path

from winding_env.cache_paths import exclusive_lock, usable_dir
from winding_env.planner import cache
from winding_env.planner.openloop import PlannerConfig, PlannerReport, PlanningError, build_plan
from winding_env.reference import Reference, TaskConfig

logger = logging.getLogger(__name__)

__all__ = ["PlannerConfig", "PlannerReport", "PlanningError", "plan_reference", "plan_with_report"]

_DEFAULT_CONFIG = PlannerConfig()


def plan_with_report(
    task: TaskConfig,
    config: PlannerConfig = _DEFAULT_CONFIG,
    cache_dir: Path | str | None = None,
    use_cache: bool = True,
    shipped: bool = True,
) -> tuple[Reference, PlannerReport]:
    """Plan the reference of ``task`` (or load it from the cache) and report on it.

    Args:
        task: The winding task (geometry, pattern, timing).
        config: Planner weights, constraints and solver settings.
        cache_dir: Cache directory; None for :func:`cache.default_cache_dir`. If it cannot be
            written, a temporary directory is used instead (one warning per process).
        use_cache: Read and write the disk cache.
        shipped: Also read the entries shipped with the package (:data:`cache.SHIPPED_DIR`, behind
            ``cache_dir``; only with ``use_cache``).

    Returns:
        ``(reference, report)``; ``report.from_cache`` tells whether it was loaded.

    Raises:
        PlanningError: If the reference violates a constraint and ``config.strict``.
        ValueError: If part of the path is out of reach.
    """
    if not use_cache:
        return build_plan(task, config)
    preferred = Path(cache_dir).expanduser() if cache_dir is not None else cache.default_cache_dir()
    directory = usable_dir(preferred)
    key = cache.cache_key(task, config)
    # One planner per entry: a second process asking for it waits here, then loads the first's result.
    sources = [directory]
    if shipped and cache.SHIPPED_DIR.resolve() != directory.resolve() and key in cache.shipped_keys(cache.SHIPPED_DIR):
        sources.append(cache.SHIPPED_DIR)
    with exclusive_lock(cache.lock_path(directory, key)):
        for source in sources:
            start = time.perf_counter()
            loaded = _load_entry(source, key, config)
            if loaded is not None:
                logger.info("loaded planned reference %s from %s in %.3f s", key[:12],
                            "the shipped references" if source is cache.SHIPPED_DIR else source,
                            time.perf_counter() - start)
                return loaded
        logger.info("planning reference %s (not in %s%s)", key[:12], directory,
                    " nor among the shipped references" if len(sources) > 1 else "")
        ref, report = build_plan(task, config)
        cache.store(directory, key, ref, report.to_dict())
    return ref, report


def _load_entry(directory: Path, key: str, config: PlannerConfig) -> tuple[Reference, PlannerReport] | None:
    """A valid entry of ``directory`` with its report, or None (a miss or an invalid entry, logged)."""
    hit = cache.load(directory, key)
    if hit is None:
        return None
    ref, raw = hit
    try:
        report = replace(PlannerReport(**cache.report_fields(PlannerReport, raw)), from_cache=True)
    except TypeError as exc:
        logger.warning("planner cache entry %s in %s has an invalid report (%s): rebuilding", key[:12], directory,
                       exc)
        return None
    if not report.feasible and config.strict:
        raise PlanningError("cached planned reference violates: " + "; ".join(report.violations))
    return ref, report


def plan_reference(
    task: TaskConfig,
    config: PlannerConfig = _DEFAULT_CONFIG,
    cache_dir: Path | str | None = None,
    use_cache: bool = True,
    shipped: bool = True,
) -> Reference:
    """The planned reference of ``task`` (see :func:`plan_with_report`)."""
    return plan_with_report(task, config, cache_dir=cache_dir, use_cache=use_cache, shipped=shipped)[0]
