"""One writer per run directory: a lock file naming its holder, kept fresh by a heartbeat.

A script's run holds its directory for its whole life (:func:`hold_run_dir`): the lock file
``DIR/run.lock`` holds the holder's host, PID, start time and command, and a daemon thread touches
it every :data:`HEARTBEAT_S` seconds. A second process that finds a live lock is refused before it
writes anything (:class:`RunDirBusy`, naming the holder and what to do); the lock is removed when
the run ends, also on an exception or Ctrl-C. A log that a worker process writes (a benchmark
episode, a tuning run of ``compare``) has a lock of its own, ``<log>.lock``, held while the worker
writes it (:func:`hold_log`; a second worker waits for it).

**Stale locks.** A lock left by a process that died is taken over, with a warning:

* on the same machine (same host name, boot and PID namespace), at once when its PID is gone (or
  reused by another process: the start time differs, or a zombie). A live PID holds the lock
  whatever its heartbeat says;
* from another machine, once its heartbeat is older than :data:`STALE_AFTER_S` seconds. The age is
  measured on the file system's own clock (the mtime of a file the reader has just written against
  the lock's mtime), so the machines' clocks need not agree.

A takeover is atomic: the processes that find the same stale lock race for a takeover file named
after that lock's token, created with ``O_EXCL``; only the winner (which checks that the lock is
still the stale one) removes and replaces it, the others find a fresh lock and are refused. A
holder that finds its lock taken over (it was paused past the timeout) logs an error and, when it
took the lock in the main thread, interrupts it (``KeyboardInterrupt``): it stops instead of writing
beside the new holder.

**Why a lock file, not flock alone.** ``flock``/``fcntl`` locks live in the kernel of the machine
that took them: on NFS they depend on the lock daemon (lockd/statd, often missing, disabled or lost
on a server reboot), ``flock`` is emulated (or local only) on many NFS clients, and a lock held by
a machine that vanished is never freed. The lock here only needs what every shared file system
gives: an atomic ``link`` (``O_EXCL`` where hard links are missing), ``rename``/``unlink``,
``utime`` and close-to-open consistency (a file opened afresh shows the server's attributes). The
holder's record is written to a private file first and linked into place, so the lock file never
exists half written (and a retried ``link`` whose reply was lost is recognised, as ``open(2)``
advises for NFS).

**What holds with Dask workers on several machines** (the run directory on a shared file system,
as docs/cluster.md requires): the client holds the run directory, so a second client on the same
directory, from any machine, is refused. Each episode log is held by the worker running it, so a
task that outlives its client (Dask cannot stop a task once it runs) or that the scheduler declared
lost while it still runs cannot be doubled by its retry: the retry waits until the first copy ends
or goes stale. The guarantees rest on a process never pausing (SIGSTOP, a frozen VM, a partitioned
network) for longer than :data:`STALE_AFTER_S` while it holds a lock; one that does learns of the
takeover at its next heartbeat and stops.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
import socket
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

logger = logging.getLogger(__name__)

#: The lock file of a run directory.
LOCK_NAME = "run.lock"
#: Seconds between two heartbeats of a holder.
HEARTBEAT_S = 10.0
#: Seconds without a heartbeat after which a lock from another machine is stale.
STALE_AFTER_S = 60.0


class RunDirBusy(RuntimeError):
    """The run directory (or log) is held by another live process."""


def _read(path: str) -> str | None:
    try:
        with open(path) as fh:
            return fh.read()
    except OSError:
        return None


def _machine() -> dict[str, Any]:
    """What identifies this process and the machine it runs on."""
    boot = _read("/proc/sys/kernel/random/boot_id")
    try:
        pid_ns: str | None = os.readlink("/proc/self/ns/pid")
    except OSError:
        pid_ns = None
    return {"host": socket.gethostname(), "boot_id": boot.strip() if boot else None, "pid_ns": pid_ns}


def _pid_start(pid: int) -> str | None:
    """The start time of process ``pid`` (clock ticks after boot, Linux), or None where unknown."""
    stat = _read(f"/proc/{pid}/stat")
    return stat.rpartition(")")[2].split()[19] if stat else None


def _alive(pid: int, start: str | None) -> bool:
    """Whether process ``pid`` of this machine runs (and is the one that started at ``start``)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # it exists, owned by someone else
    stat = _read(f"/proc/{pid}/stat")
    if stat is None:
        return True  # no /proc: trust the signal
    fields = stat.rpartition(")")[2].split()
    return fields[0] != "Z" and (start is None or fields[19] == start)


@dataclass(frozen=True)
class LockHolder:
    """The record of a lock file (:meth:`describe` for people)."""

    token: str
    host: str
    pid: int
    started: float
    command: str
    boot_id: str | None = None
    pid_ns: str | None = None
    pid_start: str | None = None

    def describe(self) -> str:
        """``"PID 12 on host h, started 2024-05-01 12:00:00 UTC (tune: python scripts/tune.py ...)"``."""
        when = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(self.started))
        return f"PID {self.pid} on host {self.host}, started {when} ({self.command})"


def _holder(text: str) -> LockHolder | None:
    try:
        data = json.loads(text)
        holder = LockHolder(**{k: data.get(k) for k in LockHolder.__dataclass_fields__})
    except (ValueError, TypeError, AttributeError):
        return None
    ok = isinstance(holder.token, str) and holder.token.isalnum() and isinstance(holder.pid, int)
    return holder if ok and isinstance(holder.started, int | float) else None


class RunLock:
    """An exclusive lock file (module docstring); use :func:`hold_run_dir` or :func:`hold_log`.

    Args:
        path: The lock file.
        command: What the holder runs (shown to whoever is refused).
        wait: Seconds to wait for a live holder to let go (0: refuse at once; ``math.inf``: wait).
        heartbeat_s: Seconds between heartbeats.
        stale_after_s: Seconds without a heartbeat after which another machine's lock is stale.
        stop_on_loss: If the lock is found taken over, interrupt the thread that took it when that
            is the main thread (else only log an error).
    """

    def __init__(self, path: str | Path, command: str, wait: float = 0.0, heartbeat_s: float = HEARTBEAT_S,
                 stale_after_s: float = STALE_AFTER_S, stop_on_loss: bool = True) -> None:
        if not (wait >= 0 and heartbeat_s > 0 and stale_after_s > heartbeat_s):
            raise ValueError(f"need wait >= 0 and 0 < heartbeat_s < stale_after_s, got wait={wait}, "
                             f"heartbeat_s={heartbeat_s}, stale_after_s={stale_after_s}")
        self.path = Path(path)
        self.command = command
        self.wait, self.heartbeat_s, self.stale_after_s = wait, heartbeat_s, stale_after_s
        self.stop_on_loss = stop_on_loss
        self.token = uuid.uuid4().hex
        #: True once the heartbeat found the lock taken over by another process.
        self.lost = False
        self._stop = threading.Event()
        self._beat: threading.Thread | None = None
        self._main = False
        self._text = ""

    # ------------------------------------------------------------------ acquiring
    def _record(self) -> str:
        me = _machine()
        return json.dumps({"token": self.token, "host": me["host"], "pid": os.getpid(), "started": time.time(),
                           "command": self.command, "boot_id": me["boot_id"], "pid_ns": me["pid_ns"],
                           "pid_start": _pid_start(os.getpid())})

    def _private(self) -> Path:
        """This holder's record in a private file beside the lock (linked into place to take the lock)."""
        tmp = self.path.with_name(f".{self.path.name}.{self.token}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "w") as fh:
            fh.write(self._text)
            fh.flush()
            os.fsync(fh.fileno())
        return tmp

    def _put(self, tmp: Path) -> bool:
        """Link the private record ``tmp`` into place as the lock; True if this process holds it now."""
        try:
            os.link(tmp, self.path)
            return True
        except FileExistsError:
            return os.stat(tmp).st_nlink == 2  # NFS: the link was made, its reply lost
        except OSError:  # no hard links on this file system: exclusive create
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                return False
            with os.fdopen(fd, "w") as fh:
                fh.write(tmp.read_text())
                fh.flush()
                os.fsync(fh.fileno())
            return True

    def _inspect(self, clock: Path) -> tuple[LockHolder | None, str, float] | None:
        """The lock's holder, identity and age in s (file-system clock), or None if there is none."""
        try:
            fd = os.open(self.path, os.O_RDONLY)  # opened afresh: the server's attributes (close-to-open)
        except FileNotFoundError:
            return None
        with os.fdopen(fd) as fh:
            st = os.fstat(fh.fileno())
            text = fh.read()
        os.utime(clock)
        age = max(0.0, os.stat(clock).st_mtime - st.st_mtime)
        holder = _holder(text)
        return holder, holder.token if holder is not None else f"ino{st.st_ino}", age

    def _stale(self, holder: LockHolder | None, age: float) -> str | None:
        """Why the lock is stale, or None if its holder may be alive."""
        me = _machine()
        if holder is not None and (holder.host, holder.boot_id, holder.pid_ns) == (me["host"], me["boot_id"],
                                                                                  me["pid_ns"]):
            return None if _alive(holder.pid, holder.pid_start) else f"its process {holder.pid} is gone"
        if age > self.stale_after_s:  # another machine (or a PID this one cannot see): the heartbeat decides
            return f"no heartbeat for {age:.0f} s (stale after {self.stale_after_s:g} s)"
        return None

    def _take_over(self, identity: str, tmp: Path, clock: Path) -> bool:
        """Replace the stale lock ``identity``; True if this process holds the lock now."""
        n = 1
        while True:  # one winner per stale lock: the takeover file of its token is created once
            mutex = self.path.with_name(f"{self.path.name}.takeover-{identity}-{n}")
            try:
                os.close(os.open(mutex, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644))
                break
            except FileExistsError:
                try:
                    os.utime(clock)
                    age = os.stat(clock).st_mtime - os.stat(mutex).st_mtime
                except FileNotFoundError:
                    return False  # that takeover is over: look at the lock again
                if age <= self.stale_after_s:
                    time.sleep(0.05)
                    return False  # another process is taking it over right now
                n += 1  # its taker died in the middle: the next takeover file
        try:
            now = self._inspect(clock)
            if now is None or now[1] != identity:
                return False  # released or replaced meanwhile
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.path)
            return self._put(tmp)
        finally:
            for stale in self.path.parent.glob(f"{self.path.name}.takeover-{identity}-*"):
                with contextlib.suppress(FileNotFoundError):
                    stale.unlink()

    def busy_message(self, holder: LockHolder | None, age: float) -> str:
        """What a refused process is told."""
        who = holder.describe() if holder is not None else "a process whose lock file cannot be read"
        where = "directory" if self.path.name == LOCK_NAME else "log"
        target = self.path.parent if self.path.name == LOCK_NAME else self.path.with_suffix("")
        return (f"{target} is in use: the {where} is held by {who}, last heartbeat {age:.0f} s ago "
                f"(lock file {self.path}). Wait for that run to end, or stop it and continue with --resume; "
                f"a lock whose holder died is taken over by the next run (on another host after "
                f"{self.stale_after_s:g} s without a heartbeat)")

    def acquire(self) -> None:
        """Take the lock (taking over a stale one), else wait up to ``wait`` s.

        Raises:
            RunDirBusy: If a live process holds it after ``wait`` seconds.
        """
        self._text = self._record()
        tmp = self._private()
        deadline = time.monotonic() + self.wait
        told, warned = False, ""
        try:
            while True:
                if self._put(tmp):
                    break
                found = self._inspect(tmp)
                if found is None:
                    continue  # released meanwhile
                holder, identity, age = found
                reason = self._stale(holder, age)
                if reason is not None:
                    if warned != identity:
                        logger.warning("%s: taking over the lock of %s: %s", self.path,
                                       holder.describe() if holder else "an unreadable lock file", reason)
                        warned = identity
                    if self._take_over(identity, tmp, tmp):
                        break
                    continue
                if time.monotonic() >= deadline:
                    raise RunDirBusy(self.busy_message(holder, age))
                if not told:
                    logger.warning("%s: waiting for %s to let go", self.path, holder.describe() if holder else "?")
                    told = True
                time.sleep(min(1.0, max(0.0, deadline - time.monotonic())))
        finally:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
        self._main = threading.current_thread() is threading.main_thread()
        self._stop.clear()
        self._beat = threading.Thread(target=self._heartbeat, name=f"heartbeat {self.path}", daemon=True)
        self._beat.start()
        logger.debug("%s: held by PID %d", self.path, os.getpid())

    # ------------------------------------------------------------------ holding
    def _owner(self) -> str | None:
        """The token in the lock file ("" if there is none; None if it cannot be read now)."""
        try:
            text = self.path.read_text()
        except FileNotFoundError:
            return ""
        except OSError:
            return None
        holder = _holder(text)
        return None if holder is None else holder.token

    def _heartbeat(self) -> None:
        while not self._stop.wait(self.heartbeat_s):
            owner = self._owner()
            if owner == "":  # someone removed the lock file of this live run: put it back
                tmp = self._private()
                try:
                    if self._put(tmp):
                        logger.warning("%s: the lock file of this live run was removed; put back", self.path)
                        continue
                finally:
                    with contextlib.suppress(FileNotFoundError):
                        tmp.unlink()
                owner = self._owner()
            if owner is not None and owner != self.token:
                self.lost = True
                stop = self.stop_on_loss and self._main
                logger.error("%s: the lock of this process was taken over by another process (was this one paused "
                             "for over %g s?): %s", self.path, self.stale_after_s,
                             "stopping" if stop else "the two may now write at once")
                if stop:
                    import _thread

                    _thread.interrupt_main()
                return
            if owner == self.token:
                try:
                    os.utime(self.path)
                except OSError as exc:
                    logger.warning("%s: heartbeat failed (%s); retrying in %g s", self.path, exc, self.heartbeat_s)

    def release(self) -> None:
        """Stop the heartbeat and remove the lock file (if it is still this holder's)."""
        self._stop.set()
        if self._beat is not None:
            self._beat.join(timeout=5.0)
            self._beat = None
        if not self.lost and self._owner() == self.token:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.path)

    def __enter__(self) -> RunLock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def _command(command: str) -> str:
    return f"{command}: {' '.join([Path(sys.argv[0]).name, *sys.argv[1:]]) if sys.argv and sys.argv[0] else '?'}"


@contextlib.contextmanager
def hold_run_dir(directory: str | Path, command: str, on_busy: Callable[[str], NoReturn] | None = None,
                 **kwargs: Any) -> Iterator[RunLock]:
    """Hold ``directory`` (created if missing) exclusively for the ``with`` block.

    Args:
        directory: The run directory (a script's ``--out``/``--resume``).
        command: The command's name, shown with this process's arguments to a refused process.
        on_busy: Called with the message instead of raising :class:`RunDirBusy` (a script passes
            ``parser.error``).
        **kwargs: :class:`RunLock`'s ``wait``, ``heartbeat_s``, ``stale_after_s``, ``stop_on_loss``.

    Raises:
        RunDirBusy: If another live process holds it (and ``on_busy`` is None).
    """
    d = Path(directory)
    created = not d.exists()
    lock = RunLock(d / LOCK_NAME, _command(command), **kwargs)
    try:
        lock.acquire()
    except RunDirBusy as exc:
        if on_busy is not None:
            on_busy(str(exc))
        raise
    try:
        yield lock
    finally:
        lock.release()
        if created:  # a run that wrote nothing (refused, bad flags) leaves no directory behind
            with contextlib.suppress(OSError):
                d.rmdir()


def hold_log(path: str | Path, command: str = "worker", wait: float = float("inf"), **kwargs: Any) -> RunLock:
    """The lock of one log a worker writes (``<path>.lock``): waits for a live holder by default, never interrupts."""
    return RunLock(Path(f"{path}.lock"), _command(command), wait=wait, stop_on_loss=False, **kwargs)


def move_aside(directory: str | Path, aside: str | Path) -> Path:
    """Move every entry of ``directory`` but its lock into ``aside`` (``--force``: the old run kept beside)."""
    d, target = Path(directory), Path(aside)
    target.mkdir(parents=True)
    for entry in d.iterdir():
        if not entry.name.startswith((LOCK_NAME, f".{LOCK_NAME}.")):
            shutil.move(str(entry), str(target / entry.name))
    return target


__all__ = ["HEARTBEAT_S", "LOCK_NAME", "STALE_AFTER_S", "LockHolder", "RunDirBusy", "RunLock", "hold_log",
           "hold_run_dir", "move_aside"]
