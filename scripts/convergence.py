#!/usr/bin/env python
"""The convergence map: repetitions to the spec from many start weights, per tuner (see --help).

The command line is :mod:`agents.cli.convergence` (also the console entry point ``tetrawinding-convergence``).
"""

from agents.cli.convergence import main

if __name__ == "__main__":
    raise SystemExit(main())
