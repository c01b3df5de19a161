#!/usr/bin/env python
"""Time the adaptive BO tuners' own compute per repetition (see --help).

The command line is :mod:`agents.cli.bo_overhead`.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's package, also in the workers

from agents.cli.bo_overhead import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())
