#!/usr/bin/env python
"""Plot the open-loop planner's reference against the geometric path, and print its report.

The command is :mod:`agents.cli.plot_path` (``python scripts/plot_path.py --help``); installed, it is also
``tetrawinding-plot-path``.
"""

from agents.cli.plot_path import main

if __name__ == "__main__":
    raise SystemExit(main())
