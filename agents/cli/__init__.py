"""The command-line front ends, importable: one module per command, each with ``main(argv=None)``.

``scripts/<name>.py`` and the console entry points of ``pyproject.toml`` both call these; the logic
they run lives in the package modules below them (``agents``, ``winding_env``). :mod:`.args` holds the
argument types every command shares (a nonsense value is an argparse error before anything runs).

Commands (module / console entry point / logic): :mod:`.demo` / ``tetrawinding-demo`` / :mod:`agents.runs.tuning`;
:mod:`.tune` / ``tetrawinding-tune`` / :mod:`agents.runs.tuning`, :mod:`agents.rl.runner`; :mod:`.solver_bench` /
``tetrawinding-solver-bench`` / :mod:`agents.readings.solver_bench`; :mod:`.plot_path` / ``tetrawinding-plot-path`` /
:mod:`winding_env.planner.plots`; and ``compare``, ``benchmark``, ``landscape``, ``soak`` likewise.
"""
