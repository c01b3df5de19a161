#!/usr/bin/env python
"""Demo (``make demo``): tune TetraWinding-v0 (``--env``: or v1) with the paper's iterative law from identity weights.

The command is :mod:`agents.cli.demo` (``python scripts/demo.py --help``); installed, it is also
``tetrawinding-demo``.
"""

from agents.cli.demo import main

if __name__ == "__main__":
    raise SystemExit(main())
