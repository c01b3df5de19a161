#!/usr/bin/env python
"""Plot the open-loop planner's reference against the geometric path, and print its report.

The command is :mod:`agents.cli.plot_path` (``python scripts/plot_path.py --help``); installed, it is also
``tetrawinding-plot-path``.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a clone without installing

from agents.cli.plot_path import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main())
