#!/usr/bin/env python
"""Time the NMPC backends on one repetition of the winding task (was scripts/bench.py).

The command is :mod:`agents.cli.solver_bench` (``python scripts/solver_bench.py --help``); installed, it is also
``tetrawinding-solver-bench``.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a clone without installing

from agents.cli.solver_bench import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())
