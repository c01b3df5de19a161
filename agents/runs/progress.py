"""Progress and messages as parameters: the package counts and reports, the command line draws and prints.

Library code never prints (it logs). A long job of this package takes a *bar factory*, called as
``bar(total=..., desc=..., unit=...)`` and used as a context manager whose ``update()`` counts one
item (``tqdm.tqdm`` is one: the command lines in :mod:`agents.cli` pass it), and an *echo*, a
callable of one line of text (``print`` on the command line). The defaults draw nothing and log the
lines at INFO.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any, Protocol

logger = logging.getLogger(__name__)

#: One line of text to show the user (``print`` on the command line).
Echo = Callable[[str], object]


class Bar(Protocol):
    """What a job does with a progress bar: count items, inside a ``with`` block."""

    def update(self, n: float = 1) -> object:
        """Count ``n`` more items."""

    def __enter__(self) -> Any:
        """Start the bar (returns the bar)."""

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> object:
        """Close the bar."""


class BarFactory(Protocol):
    """A callable that makes a :class:`Bar`, e.g. ``tqdm.tqdm``."""

    def __call__(self, *, total: int, desc: str, unit: str) -> Bar:
        """A bar of ``total`` items named ``desc``."""


class _NoBar:
    def update(self, n: float = 1) -> None:
        return None

    def __enter__(self) -> _NoBar:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        return None


def no_bar(*, total: int, desc: str, unit: str) -> Bar:
    """A bar that draws nothing (the default of every job)."""
    return _NoBar()


def log_line(text: str) -> None:
    """The default echo: log ``text`` at INFO."""
    logger.info("%s", text)
