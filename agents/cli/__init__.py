"""The command-line front ends, importable: one module per command, each with ``main(argv=None)``.

``scripts/<name>.py`` and the console entry points of ``pyproject.toml`` both call these; the logic
they run lives in the package modules below them (``agents``, ``winding_env``). :mod:`.args` holds the
argument types every command shares (a nonsense value is an argparse error before anything runs).
"""
