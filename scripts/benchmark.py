#!/usr/bin/env python
"""Benchmark tuners under changing conditions on equal repetition budgets (see --help).

The command line is :mod:`agents.cli.benchmark` (also the console entry point ``tetrawinding-benchmark``).
"""

from agents.cli.benchmark import main

if __name__ == "__main__":
    raise SystemExit(main())
