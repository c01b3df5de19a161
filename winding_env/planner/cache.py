"""Disk cache of planned references: one ``.npz`` of arrays plus one JSON manifest per entry.

The key is the SHA-256 of a canonical JSON document holding :data:`FORMAT_VERSION`, every field of
the :class:`~winding_env.reference.TaskConfig` (core included) and of the
:class:`~winding_env.planner.openloop.PlannerConfig`, and the SHA-256 of the URDF file bytes. Any
change to the geometry, the planner settings, the robot model or the stored format gives a new key.
The nozzle settings (``nozzle``, ``d_min_nozzle``, and :data:`NOZZLE_FORMAT`) enter it only when
a nozzle is set: without one the planner is the one from before they existed, and its entries
keep their keys; likewise ``method`` only when it is not ``"ipopt"``.

Entry ``<dir>/plan-<key>.npz`` holds ``t, p, q, u, waypoints, waypoint_samples``;
``<dir>/plan-<key>.json`` (the manifest) holds the format version, the key, the SHA-256 of the npz
bytes, the array shapes, ``tcp_speed`` and the planner report.

Guarantees (:func:`winding_env.planner.plan_with_report` uses this module so):

* **One planner per entry.** Loading, planning and storing an entry happen under an exclusive
  ``fcntl`` lock on ``<dir>/plan-<key>.lock`` (:func:`lock_path`). Of several processes asking
  for the same entry at once, one plans; the others wait and then load its result. The lock is
  released by the kernel if its holder dies; the waiter then plans itself.
* **Atomic writes.** Both files are written through a fsynced temporary file in the same
  directory and :func:`os.replace`, npz first and manifest last, so a reader never sees a
  half-written entry, even one that does not take the lock.
* **Validation.** An entry is used only if the manifest parses, its version and key match, the
  npz bytes hash to the manifest's digest (a truncated or altered npz fails here), every array is
  present with the recorded shape, consistent sample counts and finite values. Otherwise the
  problem is logged as a warning and the caller rebuilds (and overwrites) the entry; a bad entry
  is never silently used.
* **Location.** ``cache_dir`` if given, else ``planner/`` under the package's cache root
  (:mod:`winding_env.cache_paths`: ``$TETRAWINDING_CACHE``, else ``~/.cache/tetrawinding``); a
  directory that cannot be written is replaced by a temporary one with one warning
  (:func:`winding_env.cache_paths.usable_dir`). A write that fails anyway (a full disk) is logged
  and the planned reference is returned uncached.
* **No pruning.** Entries are a few hundred kB and only a change of the task, the planner
  settings or the URDF makes a new one; delete the directory to reclaim them.
* **Shipped entries.** The package carries the entries of the registered tasks in
  :data:`SHIPPED_DIR` (``winding_env/planner/shipped/``, package data), written by
  ``tetrawinding-planner-bench --ship`` with the planner of their time (the files and the planner
  that produced each: ``docs/results/planner.md``). It is a read-only second cache directory
  behind the user's: :func:`winding_env.planner.plan_with_report` looks there when the user's
  directory has no valid entry of the key, validates a shipped entry exactly like a cached one
  (:func:`load`: manifest, key, digest, shapes, finite values) and never writes to it. A bad
  shipped entry is logged as a warning and the task is planned (and cached in the user's
  directory) as if nothing were shipped.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

import numpy as np

from winding_env import robot
from winding_env.cache_paths import atomic_write, cache_root, jsonable
from winding_env.reference import Reference, TaskConfig

logger = logging.getLogger(__name__)

#: Bumped whenever the planner's algorithm or the stored layout changes.
FORMAT_VERSION = 1

_ARRAYS = ("t", "p", "q", "u", "waypoints", "waypoint_samples")

#: Planner settings that enter the key only with a nozzle (``PlannerConfig.nozzle`` not None).
_NOZZLE_FIELDS = ("nozzle", "d_min_nozzle")

#: The step solver of the planner of before ``PlannerConfig.method`` existed (absent from its keys).
_DEFAULT_METHOD = "ipopt"

#: Bumped whenever the nozzle constraint changes (enters the key of the planners with a nozzle only).
NOZZLE_FORMAT = 1


#: Read-only directory of the entries shipped with the package (see the module docstring).
SHIPPED_DIR = Path(__file__).with_name("shipped")


def default_cache_dir() -> Path:
    """``planner/`` under the package's cache root."""
    return cache_root() / "planner"


def cache_key(task: TaskConfig, planner: Any) -> str:
    """SHA-256 hex digest identifying a (task, planner config, URDF, format version) combination."""
    settings = asdict(planner)
    if settings.get("method") == _DEFAULT_METHOD:
        # The planner of before the method could be chosen: its entries (the shipped ones too) keep their keys.
        del settings["method"]
    if settings.get("nozzle") is None:
        # No nozzle constraint: the planner of before the nozzle existed, whose entries keep their keys.
        settings = {k: v for k, v in settings.items() if k not in _NOZZLE_FIELDS}
    else:
        settings["nozzle_format"] = NOZZLE_FORMAT
    doc = {
        "format": FORMAT_VERSION,
        "task": jsonable(asdict(task)),
        "planner": jsonable(settings),
        "urdf_sha256": hashlib.sha256(Path(robot.URDF_PATH).read_bytes()).hexdigest(),
    }
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()


def entry_paths(cache_dir: Path, key: str) -> tuple[Path, Path]:
    """``(npz, manifest)`` paths of an entry."""
    return cache_dir / f"plan-{key}.npz", cache_dir / f"plan-{key}.json"


def shipped_keys(shipped_dir: Path | None = None) -> frozenset[str]:
    """Keys of the entries in ``shipped_dir`` (default :data:`SHIPPED_DIR`; those with a manifest: :func:`load` still
    validates them)."""
    shipped_dir = SHIPPED_DIR if shipped_dir is None else shipped_dir
    if not shipped_dir.is_dir():
        return frozenset()
    return frozenset(path.stem.removeprefix("plan-") for path in shipped_dir.glob("plan-*.json"))


def entry_dir(cache_dir: Path, key: str, shipped: bool = True) -> Path | None:
    """The directory that holds the files of entry ``key``: ``cache_dir``, else (with ``shipped``)
    :data:`SHIPPED_DIR`, else None.

    Only the presence of the files is checked (nothing is read or validated): what to tell a user
    before a build, e.g. whether a reference is about to be planned.
    """
    for directory in (cache_dir, SHIPPED_DIR if shipped else None):
        if directory is not None and all(path.is_file() for path in entry_paths(directory, key)):
            return directory
    return None


def lock_path(cache_dir: Path, key: str) -> Path:
    """The lock file that serialises building and loading an entry."""
    return cache_dir / f"plan-{key}.lock"


def store(cache_dir: Path, key: str, reference: Reference, report: dict[str, Any]) -> bool:
    """Write an entry; returns False (and logs) if the directory is not writable."""
    npz_path, man_path = entry_paths(cache_dir, key)
    arrays = {name: np.asarray(getattr(reference, name)) for name in _ARRAYS}
    buf = io.BytesIO()
    np.savez(buf, **arrays)  # type: ignore[arg-type]  # numpy's stub types **kwds poorly
    data = buf.getvalue()
    manifest = {
        "format": FORMAT_VERSION,
        "key": key,
        "npz_sha256": hashlib.sha256(data).hexdigest(),
        "shapes": {name: list(arr.shape) for name, arr in arrays.items()},
        "tcp_speed": float(reference.tcp_speed),
        "report": jsonable(report),
    }
    try:
        cache_dir.mkdir(parents=True, exist_ok=True)
        atomic_write(npz_path, data)
        atomic_write(man_path, json.dumps(manifest, indent=1, sort_keys=True).encode())
    except OSError as exc:
        logger.warning("could not write planner cache entry %s: %s", man_path, exc)
        return False
    logger.info("stored planned reference in %s", npz_path)
    return True


def _check_arrays(arrays: dict[str, np.ndarray], shapes: dict[str, list[int]]) -> str | None:
    for name in _ARRAYS:
        if name not in arrays:
            return f"array {name!r} missing"
        if list(arrays[name].shape) != list(shapes.get(name, [])):
            return f"array {name!r} has shape {arrays[name].shape}, manifest says {shapes.get(name)}"
        if not np.all(np.isfinite(arrays[name])):
            return f"array {name!r} has non-finite values"
    k = arrays["t"].shape[0]
    m = arrays["waypoints"].shape[0]
    expected = {"t": (k,), "p": (k, 3), "q": (k, robot.NQ), "u": (k, robot.NQ), "waypoints": (m, 3),
                "waypoint_samples": (m,)}
    for name, shape in expected.items():
        if arrays[name].shape != shape:
            return f"array {name!r} has shape {arrays[name].shape}, expected {shape}"
    if k < 2 or np.any(arrays["waypoint_samples"] < 0) or np.any(arrays["waypoint_samples"] >= k):
        return "inconsistent sample counts"
    return None


def load(cache_dir: Path, key: str) -> tuple[Reference, dict[str, Any]] | None:
    """Load a valid entry, or return None (a miss, or an invalid entry, which is logged)."""
    npz_path, man_path = entry_paths(cache_dir, key)
    if not man_path.exists():
        if npz_path.exists():
            logger.warning("planner cache %s has no manifest: rebuilding", npz_path)
        return None
    try:
        manifest = json.loads(man_path.read_text())
        if not isinstance(manifest, dict):
            raise ValueError("manifest is not a JSON object")
    except (OSError, ValueError) as exc:
        logger.warning("planner cache manifest %s is unreadable (%s): rebuilding", man_path, exc)
        return None
    if manifest.get("format") != FORMAT_VERSION or manifest.get("key") != key:
        logger.warning("planner cache manifest %s is stale (format %r, key %r): rebuilding", man_path,
                       manifest.get("format"), str(manifest.get("key"))[:12])
        return None
    try:
        data = npz_path.read_bytes()
    except OSError as exc:
        logger.warning("planner cache file %s is unreadable (%s): rebuilding", npz_path, exc)
        return None
    if hashlib.sha256(data).hexdigest() != manifest.get("npz_sha256"):
        logger.warning("planner cache file %s does not match its manifest digest: rebuilding", npz_path)
        return None
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            arrays = {name: np.array(npz[name]) for name in npz.files}
        problem = _check_arrays(arrays, manifest.get("shapes", {}))
        tcp_speed = float(manifest["tcp_speed"])
        report = dict(manifest["report"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        problem = f"{type(exc).__name__}: {exc}"
    if problem is not None:
        logger.warning("planner cache entry %s is corrupted (%s): rebuilding", npz_path, problem)
        return None
    arrays["waypoint_samples"] = arrays["waypoint_samples"].astype(np.int64)
    for arr in arrays.values():
        arr.setflags(write=False)
    ref = Reference(
        t=arrays["t"], p=arrays["p"], q=arrays["q"], u=arrays["u"], waypoints=arrays["waypoints"],
        waypoint_samples=arrays["waypoint_samples"], tcp_speed=tcp_speed,
    )
    return ref, report


def report_fields(cls: Any, report: dict[str, Any]) -> dict[str, Any]:
    """Keep the keys of ``report`` that are fields of the dataclass ``cls`` (tuples restored)."""
    names = {f.name for f in fields(cls)}
    out = {k: v for k, v in report.items() if k in names}
    if "violations" in out:
        out["violations"] = tuple(out["violations"])
    return out
