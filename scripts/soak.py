#!/usr/bin/env python
"""Soak test: environments come and go and long runs go on without leaking (see --help).

The command line is :mod:`agents.cli.soak` (also the console entry point ``tetrawinding-soak``).
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's package, also in the workers

from agents.cli.soak import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())
