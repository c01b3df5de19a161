"""Append-only JSON-lines logs of tuning runs: nothing lost when a run is killed, and resumable.

A :class:`RunLog` is one file: a header line (the run's configuration) and then one line per
evaluation, each written and flushed to disk (``fsync``) as soon as the repetition completes. A
run killed at any moment (Ctrl-C, SIGKILL, a lost machine) leaves every finished evaluation on
disk; at worst the last line is cut short, and it is dropped when the log is read again.

:meth:`agents.base.Tuner.run` replays a log it is given: each logged repetition is fed to the
tuner again (``ask``, checked against the logged action, then ``tell`` with the logged outcome)
instead of being simulated, which rebuilds the tuner's whole state exactly (ILC: S, weights,
counters; BO: every point told back; the same random draws), then restores the environment from
the last record's snapshot and carries on. The run is deterministic, so the resumed result equals
an uninterrupted one.

A log refuses to be mixed with another configuration: opening an existing file whose header
differs from the run's raises :class:`RunLogMismatch` naming the first difference.

A log two processes wrote at once (evaluations twice or out of order, a second header, a torn line
in the middle) is refused as damaged, :class:`RunLogDamaged`, naming the file and the lines;
:func:`repair_log` (the command ``python -m agents.cli.repair RUN_DIR_OR_LOG``) keeps the first
complete copy of each evaluation, and the repaired run resumes. A run holds its directory
(:mod:`agents.runs.lock`), so that a second writer cannot damage a log in the first place.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)

#: Version of the file format.
FORMAT = 1


class RunLogMismatch(ValueError):
    """The log on disk belongs to a run of another configuration."""


class RunLogDamaged(ValueError):
    """The log on disk is damaged: evaluations twice or out of order, a second header, a torn line.

    Two processes writing one log at once leave it so (before runs held their directory, see
    :mod:`agents.runs.lock`). :func:`repair_log` keeps the first complete copy of each evaluation.

    Attributes:
        path: The log.
        problems: ``(line number, what is wrong)`` of each damaged line.
    """

    def __init__(self, path: Path, problems: list[tuple[int, str]]) -> None:
        self.path, self.problems = path, problems
        shown = "; ".join(f"line {n}: {what}" for n, what in problems[:6])
        more = f"; and {len(problems) - 6} more" if len(problems) > 6 else ""
        super().__init__(
            f"{path} is a damaged run log ({shown}{more}): two processes wrote it at once. Nothing was changed; "
            f"`python -m agents.cli.repair {path}` keeps the first complete copy of each evaluation (the damaged "
            "file is kept beside it), then --resume continues the run"
        )

    def __reduce__(self) -> tuple[Any, ...]:  # raised on a worker: it travels back pickled
        return (type(self), (self.path, self.problems))


@dataclass
class LogScan:
    """A run log read line by line (:func:`scan_log`).

    Attributes:
        header: The header (without ``type``).
        records: ``(line number, record)`` of the records a repair keeps, in order.
        problems: ``(line number, what is wrong)`` of the lines that make the log damaged.
        cut: Bytes of a last line cut short (no newline; a kill in mid-write), 0 if none.
        size: Bytes of the file.
    """

    header: dict[str, Any]
    records: list[tuple[int, dict[str, Any]]] = field(default_factory=list)
    problems: list[tuple[int, str]] = field(default_factory=list)
    cut: int = 0
    size: int = 0


def scan_log(path: str | Path) -> LogScan:
    """Read a run log, keeping the first complete copy of each evaluation and naming every damaged line.

    Evaluation records carry ``index`` 1, 2, 3, ... in order; a record whose index was seen already
    (a second copy), one that skips ahead (out of order: it and every later one are unusable), a
    second header, and a line that does not parse (other than the last, which a kill may cut short)
    are problems.

    Raises:
        ValueError: If the file is not a run log (no header on its first line).
    """
    path = Path(path)
    data = path.read_bytes()
    lines = data.split(b"\n")
    complete = lines[:-1]  # the part after the last newline is a line a kill cut short (or empty)
    try:
        head = json.loads(complete[0]) if complete else None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path} is not a run log (first line: {exc})") from exc
    if not isinstance(head, dict) or head.get("type") != "header":
        raise ValueError(f"{path} is not a run log (no header line)")
    scan = LogScan({k: v for k, v in head.items() if k != "type"}, cut=len(lines[-1]) if lines[-1].strip() else 0,
                   size=len(data))
    seen: dict[int, int] = {}
    gap: int | None = None
    for n, line in enumerate(complete[1:], start=2):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            scan.problems.append((n, "a torn record (it does not parse)"))
            continue
        if not isinstance(record, dict):
            scan.problems.append((n, "not a record"))
        elif record.get("type") == "header":
            scan.problems.append((n, "a second header (the first is line 1)"))
        elif record.get("type") == "evaluation" and isinstance(record.get("index"), int):
            index = record["index"]
            if index in seen:
                scan.problems.append((n, f"evaluation {index} again (first on line {seen[index]})"))
            elif gap is not None or index != len(seen) + 1:
                gap = n if gap is None else gap
                scan.problems.append((n, f"evaluation {index} out of order (expected {len(seen) + 1})"))
            else:
                seen[index] = n
                scan.records.append((n, record))
        else:
            scan.records.append((n, record))
    return scan


@dataclass(frozen=True)
class RepairReport:
    """What :func:`repair_log` did.

    Attributes:
        path: The log.
        kept: Records kept.
        dropped: ``(line number, what was wrong)`` of each line dropped.
        aside: Where the damaged file was kept (None: the log was intact and left as it was).
    """

    path: Path
    kept: int
    dropped: tuple[tuple[int, str], ...] = ()
    aside: Path | None = None


def repair_log(path: str | Path) -> RepairReport:
    """Rewrite a damaged log with the first complete copy of each evaluation, in order (:func:`scan_log`).

    The damaged file is kept beside it as ``<name>.damaged-<UTC time>``; an intact log is left as it
    is. The caller must hold the log (:mod:`agents.runs.lock`): :mod:`agents.cli.repair` does.
    """
    path = Path(path)
    scan = scan_log(path)
    if not scan.problems:
        return RepairReport(path, len(scan.records))
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    aside = path.with_name(f"{path.name}.damaged-{stamp}")
    tmp = path.with_name(f".{path.name}.repair")
    with tmp.open("w") as fh:
        for record in [{"type": "header", **scan.header}, *(r for _, r in scan.records)]:
            fh.write(json.dumps(record, allow_nan=True) + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    try:
        os.link(path, aside)
    except OSError:  # no hard links on this file system
        shutil.copy2(path, aside)
    os.replace(tmp, path)
    logger.warning("%s: repaired (%d records kept, %d lines dropped); the damaged file is %s", path,
                   len(scan.records), len(scan.problems), aside)
    return RepairReport(path, len(scan.records), tuple(scan.problems), aside)


def first_difference(a: Any, b: Any, old: str = "on disk", new: str = "now", path: str = "") -> str | None:
    """The first place where two JSON-like values differ, as ``"key.sub: <a> <old>, <b> <new>"`` (None: equal)."""
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b)):
            if key not in a or key not in b:
                return f"{path}{key}: present in only one"
            diff = first_difference(a[key], b[key], old, new, f"{path}{key}.")
            if diff:
                return diff
        return None
    if a != b:
        return f"{path.rstrip('.')}: {a!r} {old}, {b!r} {new}"
    return None


def _canonical(data: Any) -> Any:
    return json.loads(json.dumps(data, sort_keys=True))


class RunLog:
    """One run's evaluation log (see the module docstring).

    Args:
        path: The ``.jsonl`` file; created with its header if missing.
        header: The run's configuration (JSON-ready): what must be equal for a log to be resumed.

    Raises:
        RunLogMismatch: If the file exists with another header.
        RunLogDamaged: If the file is damaged (:func:`scan_log`): two processes wrote it at once.
        ValueError: If the file exists but is not a run log.
    """

    def __init__(self, path: str | Path, header: dict[str, Any]) -> None:
        self.path = Path(path)
        self.header = _canonical({"format": FORMAT, **header})
        self.records: list[dict[str, Any]] = []
        if self.path.exists() and self.path.stat().st_size > 0:
            self._read()
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._write_line({"type": "header", **self.header}, mode="w")

    def _read(self) -> None:
        scan = scan_log(self.path)
        if scan.cut:
            logger.warning("%s: dropping a truncated last line (%d bytes) left by an interrupted run",
                           self.path, scan.cut)
        diff = first_difference(scan.header, self.header)
        if diff is not None:
            raise RunLogMismatch(
                f"{self.path} holds the log of a run with another configuration ({diff}); "
                "resume it with the same settings, or write this run to another directory"
            )
        if scan.problems:
            raise RunLogDamaged(self.path, scan.problems)
        self.records = [record for _, record in scan.records]
        if scan.cut:  # rewrite without the partial line, so that appends start on a fresh line
            with self.path.open("r+b") as fh:
                fh.truncate(scan.size - scan.cut)

    def _write_line(self, record: dict[str, Any], mode: str = "a") -> None:
        with self.path.open(mode) as fh:
            fh.write(json.dumps(record, allow_nan=True) + "\n")
            fh.flush()
            os.fsync(fh.fileno())

    def append(self, record: dict[str, Any]) -> None:
        """Write one record and flush it to disk before returning."""
        self._write_line(record)
        self.records.append(json.loads(json.dumps(record, allow_nan=True)))

    def evaluations(self) -> list[dict[str, Any]]:
        """The evaluation records, in order."""
        return [r for r in self.records if r.get("type") == "evaluation"]

    def __iter__(self) -> Iterator[dict[str, Any]]:
        return iter(self.records)

    def __len__(self) -> int:
        return len(self.records)


def open_run_log(directory: str | Path, name: str, header: dict[str, Any], resume: bool = False,
                 force: bool = False) -> RunLog:
    """The log ``directory/name`` of a script's run, with the scripts' rules for an existing one.

    * ``resume``: the log must exist and match ``header``; it is replayed and continued.
    * otherwise an existing non-empty log is refused (nothing is overwritten) unless ``force``,
      which keeps it beside the new one as ``<name>.<UTC time>.jsonl``.

    Raises:
        ValueError: With the message a script shows (what is there, and the flags that proceed).
        RunLogMismatch: If the log to resume belongs to another configuration.
    """
    d = Path(directory)
    path = d / name
    if resume:
        if not path.is_file():
            raise ValueError(f"--resume {d}: no run log {name} there")
        return RunLog(path, header)
    if path.is_file() and path.stat().st_size > 0:
        if not force:
            n = max(sum(1 for line in path.read_text().splitlines() if line.strip()) - 1, 0)
            raise ValueError(f"{d} holds the log of an earlier run ({n} evaluations): continue it with --resume {d}, "
                             "write elsewhere with --out, or start over with --force (the old log is kept)")
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        kept = path.with_name(f"{path.stem}.{stamp}.jsonl")
        path.rename(kept)
        logger.warning("kept the earlier run's log as %s", kept)
    return RunLog(path, header)


def _is_run_log(path: Path) -> bool:
    try:
        with path.open("rb") as fh:
            head = json.loads(fh.readline())
    except (OSError, ValueError):
        return False
    return isinstance(head, dict) and head.get("type") == "header"


def repair_run(path: str | Path) -> list[RepairReport]:
    """Repair every damaged run log of a run directory, or the one log ``path`` (:func:`repair_log`).

    Holds what a run holds while it repairs (:mod:`agents.runs.lock`): the directory (for a log, every
    directory above it that has a run's lock file) and each log, so a live run is never repaired
    under its feet.

    Raises:
        agents.runs.lock.RunDirBusy: If a live run holds the directory or a log.
        ValueError: If ``path`` is missing, or a file that is not a run log.
    """
    import contextlib

    from agents.runs.lock import LOCK_NAME, hold_log, hold_run_dir

    p = Path(path)
    if not p.exists():
        raise ValueError(f"no run directory or run log {p}")
    with contextlib.ExitStack() as stack:
        if p.is_dir():
            stack.enter_context(hold_run_dir(p, "repair"))
            logs = sorted(q for q in p.rglob("*.jsonl") if _is_run_log(q))
        else:
            for parent in reversed(p.resolve().parents):
                if (parent / LOCK_NAME).exists():
                    stack.enter_context(hold_run_dir(parent, "repair"))
            logs = [p]
        reports = []
        for log in logs:
            with hold_log(log, "repair", wait=0.0):
                reports.append(repair_log(log))
    return reports
