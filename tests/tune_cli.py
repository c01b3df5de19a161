"""Run the ``tune`` command in the test process (:func:`agents.cli.tune.main`) and read back what it wrote."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from agents.cli import tune


def tune_result(argv: list[str]) -> dict[str, Any]:
    """``tune`` with ``argv`` (exit status 0, else the test fails); the ``result.json`` it wrote."""
    assert tune.main(argv) == 0
    out = Path(argv[argv.index("--resume" if "--resume" in argv else "--out") + 1])
    return json.loads((out / "result.json").read_text())
