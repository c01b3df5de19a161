"""The ``--executor {serial,process,dask} --workers N --scheduler ADDRESS`` flags of scripts with independent work."""

from __future__ import annotations

import argparse
from concurrent.futures import Executor

from winding_env.parallel.executors import KINDS, make_executor


def _workers(text: str) -> int:
    try:
        value = int(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--workers must be a positive integer, got {text!r}") from exc
    if not 1 <= value <= 1024:
        raise argparse.ArgumentTypeError(f"--workers must be an integer in [1, 1024], got {value}")
    return value


def _address(text: str) -> str:
    if not text or any(c.isspace() for c in text) or ":" not in text:
        raise argparse.ArgumentTypeError(f"--scheduler is a dask scheduler address like tcp://host:8786, got {text!r}")
    return text


def add_executor_arguments(parser: argparse.ArgumentParser, default: str = "process", workers: int = 2) -> None:
    """Add the executor flags to ``parser`` (an argument group ``execution``)."""
    g = parser.add_argument_group("execution (independent repetitions and episodes)")
    g.add_argument("--executor", choices=KINDS, default=default,
                   help=f"where independent work runs: in this process, a local process pool, or dask "
                        f"(default {default})")
    g.add_argument("--workers", type=_workers, default=workers,
                   help=f"worker processes of the pool or the local dask cluster (default {workers})")
    g.add_argument("--scheduler", type=_address, default=None,
                   help="address of a running dask scheduler (tcp://host:8786); with --executor dask only")


def check_executor_arguments(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Reject combinations the flags cannot express (an argparse error, exit status 2)."""
    if args.scheduler is not None and args.executor != "dask":
        parser.error("--scheduler needs --executor dask")


def executor_from_arguments(args: argparse.Namespace, parser: argparse.ArgumentParser | None = None) -> Executor:
    """The executor the flags ask for (a context manager that releases what it started).

    With ``parser``, a scheduler that cannot be reached (or a missing dask) ends the script with
    one error line (exit status 2) instead of a traceback.
    """
    try:
        if args.executor == "serial":
            return make_executor("serial")
        if args.executor == "process":
            return make_executor("process", workers=args.workers)
        return make_executor("dask", workers=args.workers, scheduler=args.scheduler)
    except (ConnectionError, ImportError) as exc:
        if parser is None:
            raise
        parser.error(str(exc))
