#!/usr/bin/env python
"""Tune the NMPC weights of TetraWinding-v0 (``--env TetraWinding-v1``: v1) with one tuner (ILC, BO or RL).

The command is :mod:`agents.cli.tune` (``python scripts/tune.py --help``); installed, it is also
``tetrawinding-tune``.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a clone without installing

from agents.cli.tune import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())
