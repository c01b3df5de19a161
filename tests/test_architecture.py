"""The layering of docs/architecture.md, held by the code: no import cycle, and no layer imports one it must not know.

The import graph is read from the source (every ``import`` statement, also those inside functions),
so a lazy import that would close a cycle or cross a layer counts as much as a top-level one.
"""

from __future__ import annotations

import ast
import functools
import re
from pathlib import Path

import pytest

import winding_env

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("winding_env", "agents")


def _modules() -> dict[str, Path]:
    found = {}
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join(parts)] = path
    return found


def _resolve(name: str, known: dict[str, Path]) -> str | None:
    """The longest known module that ``name`` lies in (``a.b.c`` -> ``a.b`` if ``a.b.c`` is a name in it)."""
    while name and name not in known:
        name = name.rpartition(".")[0]
    return name or None


def _defining_module(target: str) -> str:
    """``target`` (``module.name``), with a name the root package re-exports lazily replaced by its module."""
    head, _, name = target.rpartition(".")
    return winding_env.EXPORTS[name] if head == "winding_env" and name in winding_env.EXPORTS else target


def import_graph() -> dict[str, set[str]]:
    """Module -> the project modules it imports (a package's ``__init__`` importing its own children excluded).

    The sources are parsed once per process (every layer's test reads the same graph); each call gets its own copy.
    """
    return {module: set(deps) for module, deps in _parsed_import_graph().items()}


@functools.cache
def _parsed_import_graph() -> dict[str, frozenset[str]]:
    known = _modules()
    graph: dict[str, set[str]] = {m: set() for m in known}
    for module, path in known.items():
        package = module if path.name == "__init__.py" else module.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*anchor, base] if base else anchor)
                targets = [f"{base}.{alias.name}" for alias in node.names] or [base]
            else:
                continue
            for target in targets:
                dep = _resolve(_defining_module(target), known)
                if dep is None or dep == module:
                    continue
                if module.startswith(dep + ".") and known[dep].name == "__init__.py":
                    continue  # a module importing its own package's names (the __init__ runs first anyway)
                if dep.startswith(module + ".") and path.name == "__init__.py":
                    continue  # a package re-exporting its children
                graph[module].add(dep)
    return {module: frozenset(deps) for module, deps in graph.items()}


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every elementary cycle found by a depth-first search (each reported once, from its smallest member)."""
    cycles: set[tuple[str, ...]] = set()
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cyc = stack[stack.index(nxt):]
                k = cyc.index(min(cyc))
                cycles.add(tuple(cyc[k:] + cyc[:k]))
            elif nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)
    return [list(c) for c in sorted(cycles)]


def test_cycle_finder_finds_a_planted_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert find_cycles(graph) == [["a", "b", "c"]]
    assert find_cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_in_the_packages():
    cycles = find_cycles(import_graph())
    assert not cycles, "import cycles: " + "; ".join(" -> ".join([*c, c[0]]) for c in cycles)


#: Layer (module prefix) -> project modules it may import (with their sub-modules; the bare root package
#: ``winding_env``, which registers the ids, stands for itself, and a name it re-exports for the module that
#: defines it; ``winding_env.*`` is any of its modules).
#: Everything else is forbidden.
#: The table of docs/architecture.md, "what each package owns and knows nothing of".
ALLOWED: dict[str, tuple[str, ...]] = {
    "winding_env.robot": ("winding_env.robot",),
    "winding_env.geometry": (),
    "winding_env.trajectory": (),
    "winding_env.cache_paths": (),
    "winding_env.quiet": (),
    "winding_env.kpi": ("winding_env.trajectory",),
    "winding_env.reference": ("winding_env.geometry", "winding_env.robot"),
    "winding_env.planner": ("winding_env.planner", "winding_env.reference", "winding_env.geometry",
                            "winding_env.robot", "winding_env.cache_paths", "winding_env.quiet"),
    "winding_env.nmpc": ("winding_env.nmpc", "winding_env.robot", "winding_env.cache_paths", "winding_env.quiet"),
    "winding_env.conditions": (),
    "winding_env.products": ("winding_env.geometry", "winding_env.reference"),
    "winding_env.scenarios": ("winding_env.conditions", "winding_env.products"),
    "winding_env.plant": ("winding_env.robot", "winding_env.conditions", "winding_env.servo"),
    # the plant's physics steps compiled: built and cached by the compile cache of nmpc/ (nothing else of it)
    "winding_env.servo": ("winding_env.nmpc.codegen",),
    # the clearance truth, a layer beside the plant: PyBullet bodies of the robot, the nozzle and the cores
    "winding_env.clearance": ("winding_env.clearance", "winding_env.robot", "winding_env.geometry"),
    "winding_env.rollout": ("winding_env.nmpc", "winding_env.plant", "winding_env.reference",
                            "winding_env.trajectory", "winding_env.conditions"),
    "winding_env.envs": ("winding_env.envs", "winding_env.cache_paths", "winding_env.geometry", "winding_env.nmpc",
                         "winding_env.kpi", "winding_env.planner", "winding_env.plant", "winding_env.reference",
                         "winding_env.rollout", "winding_env.trajectory", "winding_env.robot", "winding_env.render",
                         "winding_env.conditions", "winding_env.products", "winding_env.scenarios",
                         "winding_env.clearance"),
    "winding_env.render": ("winding_env.robot", "winding_env.geometry", "winding_env.reference",
                           "winding_env.trajectory"),
    # independent repetitions through gym.make: knows the env only by its registered id
    "winding_env.parallel": ("winding_env", "winding_env.parallel"),
    # the tuners use the Gymnasium API and the env's documented helpers only
    "agents": ("agents", "winding_env", "winding_env.cache_paths", "winding_env.envs.weights",
               "winding_env.envs.correction", "winding_env.kpi", "winding_env.parallel"),
    # the landscape and calibration (no tuner) draw the schedules reset draws, without an env: the scenarios,
    # their conditions and the config that validates overrides as gym.make does
    **{layer: ("agents", "winding_env", "winding_env.cache_paths", "winding_env.kpi", "winding_env.parallel",
               "winding_env.conditions", "winding_env.scenarios", "winding_env.envs.config")
       for layer in ("agents.benchmark.calibration", "agents.readings.landscape")},
    # the readings that are not tuners measure what the tuners use: the env through its id and documented helpers
    "agents.readings": ("agents", "winding_env", "winding_env.cache_paths", "winding_env.envs.weights",
                        "winding_env.kpi", "winding_env.parallel"),
    # the two ways of computing clearances timed against each other: the plant's client, and the env by its id
    "agents.readings.clearance_timing": ("winding_env", "winding_env.clearance", "winding_env.geometry",
                                         "winding_env.plant"),
    # the planner's readings: the shipped configurations as gym.make builds them (ids, presets, config), the planner
    "agents.readings.planner_bench": ("agents", "winding_env", "winding_env.envs.config", "winding_env.planner",
                                      "winding_env.products", "winding_env.reference", "winding_env.scenarios"),
    # the command-line front ends sit on top of everything
    "agents.cli": ("agents", "winding_env", "winding_env.*"),
}


#: The rooms of ``agents/`` and the rooms each may import (its own included). ``api`` is the top of the package:
#: the tuner interface (base, records, space), fixed weights and the optional imports; ``runs.files`` (the run log
#: the run loop appends to, and the lock that keeps one writer on it) lies below the families, the rest of ``runs``
#: above them. The families do not know each other.
ROOMS: dict[str, set[str]] = {
    "api": {"api", "runs.files"},
    "runs.files": {"runs.files"},
    "ilc": {"api", "ilc"},
    "bo": {"api", "bo"},
    "rl": {"api", "rl", "runs.files"},
    "feedforward": {"api", "feedforward"},
    "runs": {"api", "runs", "runs.files", "ilc", "bo", "rl", "feedforward"},
    "benchmark": {"api", "runs", "runs.files", "ilc", "bo", "rl", "feedforward", "benchmark"},
    "readings": {"api", "runs", "runs.files", "ilc", "bo", "rl", "feedforward", "benchmark", "readings"},
    "cli": {"api", "runs", "runs.files", "ilc", "bo", "rl", "feedforward", "benchmark", "readings", "cli"},
}


def _room(module: str) -> str | None:
    """The room of ``agents/`` a module lies in (None outside ``agents``)."""
    parts = module.split(".")
    if parts[0] != "agents":
        return None
    if module in ("agents.runs.log", "agents.runs.lock"):
        return "runs.files"
    return parts[1] if len(parts) > 1 and parts[1] in ROOMS else "api"


def test_the_rooms_of_agents_import_only_the_rooms_below_them():
    graph = import_graph()
    rooms = {_room(m) for m in graph} - {None}
    assert rooms == set(ROOMS), f"rooms in the tree: {sorted(rooms)}; the table: {sorted(ROOMS)}"
    bad = sorted((m, dep) for m, deps in graph.items() if _room(m) is not None for dep in deps
                 if _room(dep) is not None and _room(dep) != _room(m)
                 and _room(dep) not in ROOMS[_room(m)])
    assert not bad, f"imports that run up or across the rooms of agents/: {bad}"
    assert _room("agents.ilc.tuner") == "ilc" and _room("agents.base") == "api" and _room("winding_env.kpi") is None
    assert _room("agents.runs.lock") == "runs.files" and _room("agents.runs.jobs") == "runs"


def _layer(module: str) -> str | None:
    for prefix in sorted(ALLOWED, key=len, reverse=True):
        if module == prefix or module.startswith(prefix + "."):
            return prefix
    return None


@pytest.mark.parametrize("layer", sorted(ALLOWED))
def test_layer_imports_only_what_it_may_know(layer):
    graph = import_graph()
    members = [m for m in graph if _layer(m) == layer]
    assert members, f"no module in layer {layer}: update the table"
    bad = sorted(
        (m, dep) for m in members for dep in graph[m]
        if not any(dep == a or (a.endswith(".*") and dep.startswith(a[:-1]))
                   or (a != "winding_env" and dep.startswith(a + ".")) for a in ALLOWED[layer])
    )
    assert not bad, f"{layer} imports what it must not know: {bad}"


def test_a_name_the_root_package_re_exports_counts_as_its_module():
    assert _defining_module("winding_env.TetraWindingEnv") == "winding_env.envs.tetra_winding"
    assert _defining_module("winding_env.kpi") == "winding_env.kpi"
    for name, module in winding_env.EXPORTS.items():
        assert getattr(winding_env, name) is getattr(__import__(module, fromlist=[name]), name)


#: A relative path climbing out of its directory: one or more parent steps, a name, maybe more of the path.
_PARENT_PATH = re.compile(r"((?:\.\./)+)([\w.-]+)(?:/[\w./-]*)?")


def outside_references(text: str, directory: Path) -> list[str]:
    """The relative paths in ``text`` whose first name after the parent steps, resolved from ``directory``, is
    nothing inside the repository (what follows it may be a file yet to be written)."""
    found = []
    for match in _PARENT_PATH.finditer(text):
        target = (directory / match.group(1) / match.group(2)).resolve()
        if not (target.is_relative_to(ROOT) and target.exists()):
            found.append(match.group(0))
    return found


def test_outside_references_are_found_and_paths_inside_are_not():
    docs, tests = ROOT / "docs", ROOT / "tests"
    assert outside_references("see [the paper](../shared/paper/x.tex)", docs) == ["../shared/paper/x.tex"]
    assert outside_references("cd ../other-repo && make", ROOT) == ["../other-repo"]
    assert outside_references("open ../../x/y.md", tests) == ["../../x/y.md"]
    assert outside_references("[readme](../README.md), ../winding_env/kpi.py", docs) == []
    assert outside_references("a/b, ./c, .. and `../`", ROOT) == []


def test_nothing_below_the_command_line_imports_it():
    """agents.cli sits on top: no module of winding_env or agents outside it imports it."""
    bad = sorted((m, dep) for m, deps in import_graph().items() if _layer(m) != "agents.cli"
                 for dep in deps if _layer(dep) == "agents.cli")
    assert not bad, f"modules importing the command-line front ends: {bad}"


#: The scripts that are not front ends of agents.cli (kpi_digest.py stays byte-identical: it pins the digest).
NOT_THIN = ("kpi_digest.py",)
#: Most lines of a script.
SCRIPT_LINES = 150


def _script_imports(path: Path) -> list[str]:
    names = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            names.append("." * node.level + (node.module or ""))
    return names


@pytest.mark.parametrize("name", sorted(p.name for p in (ROOT / "scripts").glob("*.py") if p.name not in NOT_THIN))
def test_script_is_a_thin_front_end_of_agents_cli(name):
    """``scripts/<name>.py`` imports only agents.cli (and the standard library), and is short."""
    import sys

    path = ROOT / "scripts" / name
    bad = [n for n in _script_imports(path) if not (n == "agents.cli" or n.startswith("agents.cli.")
                                                  or n.split(".")[0] in sys.stdlib_module_names)]
    assert not bad, f"scripts/{name} imports {bad}: its logic belongs in the package, behind agents.cli"
    lines = len(path.read_text().splitlines())
    assert lines <= SCRIPT_LINES, f"scripts/{name} has {lines} lines (at most {SCRIPT_LINES})"


def test_the_script_checks_see_a_fat_script(tmp_path):
    fat = tmp_path / "fat.py"
    fat.write_text("import sys\nimport numpy as np\nfrom agents.base import Tuner\nfrom . import x\n"
                   "from agents.cli.tune import main\n")
    assert _script_imports(fat) == ["sys", "numpy", "agents.base", ".", "agents.cli.tune"]


def _entry_points() -> dict[str, str]:
    import tomllib

    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]


@pytest.mark.parametrize("entry", sorted(_entry_points()))
def test_console_entry_point_is_the_command_of_its_script(entry):
    """``tetrawinding-<name>`` runs ``agents.cli.<name>:main``, the command of ``scripts/<name>.py``."""
    import importlib

    name = entry.removeprefix("tetrawinding-").replace("-", "_")
    assert _entry_points()[entry] == f"agents.cli.{name}:main"
    module = importlib.import_module(f"agents.cli.{name}")
    assert callable(module.main) and callable(module.build_parser)
    assert f"from agents.cli.{name} import main" in (ROOT / "scripts" / f"{name}.py").read_text()


def test_the_repository_refers_to_nothing_outside_it():
    """No text in the repository points into a directory beside it (a clone has only the repository)."""
    offenders = []
    for path in ROOT.rglob("*"):
        if any(part.startswith(".") for part in path.relative_to(ROOT).parts) or not path.is_file():
            continue
        if path.suffix not in {".py", ".md", ".toml", ".txt", ".cfg", ".yaml", ".yml"} and path.name != "Makefile":
            continue
        if path == Path(__file__).resolve():  # its planted cases refer outside on purpose
            continue
        found = outside_references(path.read_text(errors="replace"), path.parent)
        offenders += [f"{path.relative_to(ROOT)}: {ref}" for ref in found]
    assert not offenders, f"files referring outside the repository: {offenders}"


def _layout_block() -> str:
    return (ROOT / "docs" / "architecture.md").read_text().split("## Layout", 1)[1].split("```", 2)[1]


def _listed_under(block: str, top: str) -> set[str]:
    """The entries the layout block lists one level under ``top`` (``winding_env/``, ``agents/``)."""
    listed, inside = set(), False
    for line in block.splitlines():
        if line.startswith(top):
            inside = True
            continue
        if inside and line.startswith("  ") and not line.startswith("   "):
            listed.add(line.split()[0])
        elif inside and line and not line.startswith(" "):
            inside = False
    return listed


@pytest.mark.parametrize("package", ["winding_env", "agents"])
def test_the_layout_lists_the_package_tree(package):
    """Every module and sub-package of the package is in the Layout block of docs/architecture.md, and nothing
    else is."""
    block = _layout_block()
    listed = _listed_under(block, f"{package}/")
    actual = {p.name + "/" if p.is_dir() else p.name for p in (ROOT / package).iterdir()
              if p.name not in ("__init__.py", "__pycache__") and (p.is_dir() or p.suffix == ".py")}
    assert listed == actual, f"the layout lists {sorted(listed - actual)}, not in the tree; " \
                             f"misses {sorted(actual - listed)}"
    for entry in ("winding_env/", "agents/", "scripts/", "tests/", "docs/"):
        assert f"\n{entry}" in block, f"the layout misses {entry}"


def test_the_layout_reader_sees_a_missing_entry():
    block = "\nagents/   the tuners\n  base.py   x\n  ilc/   y\n                z\nscripts/  s\n"
    assert _listed_under(block, "agents/") == {"base.py", "ilc/"}
