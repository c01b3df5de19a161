"""Readings that are not tuners: measurements of the env, the controller and the tuners' own cost.

* :mod:`.paper`: the paper's comparison, Tables 1-3 and Figures 1-3 (``scripts/compare.py``);
* :mod:`.landscape`: the KPI landscape over weights and plant conditions (``scripts/landscape.py``);
* :mod:`.soak`: environments that come and go, and long runs, without leaks (``scripts/soak.py``);
* :mod:`.solver_bench`: the NMPC backends timed on one repetition (``scripts/solver_bench.py``);
* :mod:`.scaling`: the benchmark's episode throughput per executor;
* :mod:`.bo_overhead`: the adaptive BO tuners' own compute per repetition (``scripts/bo_overhead.py``);
* :mod:`.clearance_timing`: the two ways of computing clearances, timed against each other.
"""
