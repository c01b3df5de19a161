#!/usr/bin/env python
"""Run TetraWinding-v0 (``--env``: or v1) once per weight setting (and plant condition) and print the KPIs (see --help).

The command line is :mod:`agents.cli.landscape` (also the console entry point ``tetrawinding-landscape``).
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's package, also in the workers

from agents.cli.landscape import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())
