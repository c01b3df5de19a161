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
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

logger = logging.getLogger(__name__)

#: Version of the file format.
FORMAT = 1


class RunLogMismatch(ValueError):
    """The log on disk belongs to a run of another configuration."""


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
        lines = self.path.read_bytes().split(b"\n")
        complete = lines[:-1]  # the part after the last newline is a line a kill cut short (or empty)
        if lines[-1].strip():
            logger.warning("%s: dropping a truncated last line (%d bytes) left by an interrupted run",
                           self.path, len(lines[-1]))
        try:
            head = json.loads(complete[0]) if complete else None
        except json.JSONDecodeError as exc:
            raise ValueError(f"{self.path} is not a run log (first line: {exc})") from exc
        if not isinstance(head, dict) or head.get("type") != "header":
            raise ValueError(f"{self.path} is not a run log (no header line)")
        head = {k: v for k, v in head.items() if k != "type"}
        diff = first_difference(head, self.header)
        if diff is not None:
            raise RunLogMismatch(
                f"{self.path} holds the log of a run with another configuration ({diff}); "
                "resume it with the same settings, or write this run to another directory"
            )
        for i, line in enumerate(complete[1:], start=2):
            if not line.strip():
                continue
            try:
                self.records.append(json.loads(line))
            except json.JSONDecodeError as exc:
                raise ValueError(f"{self.path}, line {i}: corrupted record ({exc})") from exc
        if lines[-1].strip():  # rewrite without the partial line, so that appends start on a fresh line
            with self.path.open("r+b") as fh:
                fh.truncate(sum(len(x) + 1 for x in complete))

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
