#!/usr/bin/env python
"""Run TetraWinding-v0 (``--env``: or v1) once per weight setting (and plant condition) and print the KPIs (see --help).

The command line is :mod:`agents.cli.landscape` (also the console entry point ``tetrawinding-landscape``).
"""

from agents.cli.landscape import main

if __name__ == "__main__":
    raise SystemExit(main())
