#!/usr/bin/env python
"""Bench the planner, IPOPT against Gauss-Newton, or write the shipped references (see --help).

The command line is :mod:`agents.cli.planner_bench`.
"""

from agents.cli.planner_bench import main

if __name__ == "__main__":
    raise SystemExit(main())
