#!/usr/bin/env python
"""Tune the NMPC weights of TetraWinding-v0 (``--env TetraWinding-v1``: v1) with one tuner (ILC, BO or RL).

The command is :mod:`agents.cli.tune` (``python scripts/tune.py --help``); installed, it is also
``tetrawinding-tune``.
"""

from agents.cli.tune import main

if __name__ == "__main__":
    raise SystemExit(main())
