#!/usr/bin/env python
"""Compare the tuners as in the paper's results section: Tables 1-3 and the figures (see --help).

The command line is :mod:`agents.cli.compare` (also the console entry point ``tetrawinding-compare``).
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's package, also in the workers

from agents.cli.compare import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())
