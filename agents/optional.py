"""Optional dependencies of the tuners, imported when first needed with an error that says how to install them."""

from __future__ import annotations

import importlib
from types import ModuleType


def require(module: str, hint: str) -> ModuleType:
    """``importlib.import_module(module)``, or an ImportError carrying ``hint`` (what to install, and how)."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:  # pragma: no cover - depends on the installation
        raise ImportError(hint) from exc
