"""Where the package keeps what it computes once and reuses (planned references, compiled code), and how.

One root for every on-disk cache: ``$TETRAWINDING_CACHE`` if set, else
``$XDG_CACHE_HOME/tetrawinding``, else ``~/.cache/tetrawinding``; each cache has its own
sub-directory (``planner/``, ``nmpc/``). Deleting the root is safe whenever no process is
building an entry (everything in it is rebuilt on demand).

The caches share three tools, so that a cache can cost time but never a wrong or failed result:

* :func:`usable_dir`: a cache directory that cannot be created or written (a read-only file
  system, a path below a regular file, no permission) is replaced by a per-user directory under
  the system's temporary directory (``<tmp>/tetrawinding-<uid>/<sub>``, mode 0700; if that one
  is not a directory of ours that others cannot write, a ``mkdtemp`` made once per process), with
  one warning per process and directory. Caching then still works, also across processes, until
  the machine clears its temporary files.
* :func:`exclusive_lock`: an exclusive ``fcntl.flock`` on a lock file. The kernel releases it when
  its holder dies, so a crashed process never leaves a stale lock. The lock file may be deleted by
  whoever holds the lock: a waiter that then gets the lock of the deleted file notices (the path
  no longer names the file it locked) and locks the new file instead. If the lock file cannot be
  opened, the caller proceeds unlocked with a warning (atomic writes keep the entries valid; the
  work may be done twice).
* :func:`atomic_write`: a temporary file in the same directory, flushed and fsynced, then
  :func:`os.replace`: a reader sees the old file or the new one, never a part.

What the caches key and describe their entries with is JSON: :func:`jsonable` turns configs
(``dataclasses.asdict``) and reports into documents ``json.dumps`` accepts; the tuners' records
and result files use the same function.
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import os
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

logger = logging.getLogger(__name__)

#: Environment variable that overrides the cache root.
CACHE_ENV_VAR = "TETRAWINDING_CACHE"

#: Unusable cache directories already warned about in this process.
_WARNED: set[Path] = set()

#: Fresh temporary directories made by this process when the per-user one is unusable (name -> path).
_MADE: dict[str, Path] = {}


def cache_root() -> Path:
    """The cache root (not created here)."""
    override = os.environ.get(CACHE_ENV_VAR)
    if override:
        return Path(override).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "tetrawinding"


def _writable(directory: Path) -> OSError | None:
    """Create ``directory`` if needed and write a probe file in it; the error if that fails."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=directory, prefix=".probe-")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        return exc
    return None


def _fallback_dir(name: str) -> Path:
    """``<tmp>/tetrawinding-<uid>/<name>`` if it is a real directory of ours, else a fresh temporary one."""
    base = Path(tempfile.gettempdir()) / f"tetrawinding-{os.getuid()}"
    try:
        base.mkdir(mode=0o700, exist_ok=True)
        info = os.lstat(base)
        if stat.S_ISDIR(info.st_mode) and info.st_uid == os.getuid() and not info.st_mode & 0o022:
            directory = base / name
            if _writable(directory) is None:
                return directory
    except OSError:
        pass
    if name not in _MADE or _writable(_MADE[name]) is not None:
        _MADE[name] = Path(tempfile.mkdtemp(prefix=f"tetrawinding-{name}-"))
    return _MADE[name]


def usable_dir(preferred: Path) -> Path:
    """``preferred`` (created if needed) if it can be written, else a temporary fallback (see the module doc).

    Args:
        preferred: The cache directory the caller would like to use.

    Returns:
        A directory that exists and can be written.
    """
    error = _writable(preferred)
    if error is None:
        return preferred
    fallback = _fallback_dir(preferred.name or "cache")
    if preferred not in _WARNED:
        _WARNED.add(preferred)
        logger.warning("cache directory %s is not writable (%s): caching in %s instead", preferred, error, fallback)
    return fallback


@contextlib.contextmanager
def exclusive_lock(path: Path, blocking: bool = True) -> Iterator[bool]:
    """Hold an exclusive ``flock`` on ``path`` (created if missing) for the ``with`` block.

    Args:
        path: The lock file.
        blocking: Wait for the lock; if False, give up at once when another process holds it.

    Yields:
        True while the lock is held; False if it is not (``blocking=False`` and held elsewhere, or
        the lock file cannot be opened, which is logged as a warning when blocking).
    """
    fd = -1
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            if blocking:
                logger.warning("cannot open lock file %s (%s): proceeding without the lock", path, exc)
            break
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
        except OSError as exc:  # BlockingIOError: held by another process
            if blocking:
                logger.warning("cannot lock %s (%s): proceeding without the lock", path, exc)
            os.close(fd)
            fd = -1
            break
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(path))
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # the holder before us deleted (or replaced) the lock file: lock the current one
        fd = -1
    try:
        yield fd >= 0
    finally:
        if fd >= 0:
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a fsynced temporary file in the same directory and ``os.replace``."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def jsonable(x: Any) -> Any:
    """``x`` with numpy scalars and arrays, tuples and non-string keys made JSON-ready, recursively.

    Dicts keep their order (keys become ``str``), tuples and arrays become lists, numpy scalars
    the Python numbers they hold; anything else is returned as it is. The planner cache key is the
    hash of ``json.dumps`` of such a document, so a change here that altered the bytes of a
    document of plain Python numbers, strings, lists and dicts would change every key.
    """
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating):
        return float(x)
    if isinstance(x, np.generic):
        return x.item()
    return x
