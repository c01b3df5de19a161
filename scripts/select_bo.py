#!/usr/bin/env python
"""Set the adaptive BO tuners' hyper-parameters on training seeds (see --help).

The command line is :mod:`agents.cli.select_bo` (also the console entry point ``tetrawinding-select-bo``).
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's package, also in the workers

from agents.cli.select_bo import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())
