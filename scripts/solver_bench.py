#!/usr/bin/env python
"""Time the NMPC backends on one repetition of the winding task (was scripts/bench.py).

The command is :mod:`agents.cli.solver_bench` (``python scripts/solver_bench.py --help``); installed, it is also
``tetrawinding-solver-bench``.
"""

from agents.cli.solver_bench import main

if __name__ == "__main__":
    raise SystemExit(main())
