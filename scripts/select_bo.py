#!/usr/bin/env python
"""Set the adaptive BO tuners' hyper-parameters on training seeds (see --help).

The command line is :mod:`agents.cli.select_bo` (also the console entry point ``tetrawinding-select-bo``).
"""

from agents.cli.select_bo import main

if __name__ == "__main__":
    raise SystemExit(main())
