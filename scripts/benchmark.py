#!/usr/bin/env python
"""Benchmark tuners under changing conditions on equal repetition budgets (see --help).

The command line is :mod:`agents.cli.benchmark` (also the console entry point ``tetrawinding-benchmark``).
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's package, also in the workers

from agents.cli.benchmark import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())
