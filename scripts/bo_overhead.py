#!/usr/bin/env python
"""Time the adaptive BO tuners' own compute per repetition (see --help).

The command line is :mod:`agents.cli.bo_overhead`.
"""

from agents.cli.bo_overhead import main

if __name__ == "__main__":
    raise SystemExit(main())
