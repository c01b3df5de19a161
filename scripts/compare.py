#!/usr/bin/env python
"""Compare the tuners as in the paper's results section: Tables 1-3 and the figures (see --help).

The command line is :mod:`agents.cli.compare` (also the console entry point ``tetrawinding-compare``).
"""

from agents.cli.compare import main

if __name__ == "__main__":
    raise SystemExit(main())
