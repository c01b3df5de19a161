#!/usr/bin/env python
"""Demo (``make demo``): tune TetraWinding-v0 (``--env``: or v1) with the paper's iterative law from identity weights.

The command is :mod:`agents.cli.demo` (``python scripts/demo.py --help``); installed, it is also
``tetrawinding-demo``.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a clone without installing

from agents.cli.demo import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())
