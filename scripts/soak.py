#!/usr/bin/env python
"""Soak test: environments come and go and long runs go on without leaking (see --help).

The command line is :mod:`agents.cli.soak` (also the console entry point ``tetrawinding-soak``).
"""

from agents.cli.soak import main

if __name__ == "__main__":
    raise SystemExit(main())
