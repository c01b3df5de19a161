"""The layering of docs/architecture.md, held by the code: no import cycle, and no layer imports one it must not know.

The import graph is read from the source (every ``import`` statement, also those inside functions),
so a lazy import that would close a cycle or cross a layer counts as much as a top-level one.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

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


def import_graph() -> dict[str, set[str]]:
    """Module -> the project modules it imports (a package's ``__init__`` importing its own children excluded)."""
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
                dep = _resolve(target, known)
                if dep is None or dep == module:
                    continue
                if module.startswith(dep + ".") and known[dep].name == "__init__.py":
                    continue  # a module importing its own package's names (the __init__ runs first anyway)
                if dep.startswith(module + ".") and path.name == "__init__.py":
                    continue  # a package re-exporting its children
                graph[module].add(dep)
    return graph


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
#: ``winding_env``, which only registers the ids, stands for itself; ``winding_env.*`` is any of its modules).
#: Everything else is forbidden.
#: The table of docs/architecture.md, "what each package owns and knows nothing of".
ALLOWED: dict[str, tuple[str, ...]] = {
    "winding_env.robot": ("winding_env.robot",),
    "winding_env.geometry": (),
    "winding_env.trajectory": (),
    "winding_env.cache_paths": (),
    "winding_env.kpi": ("winding_env.trajectory",),
    "winding_env.reference": ("winding_env.geometry", "winding_env.robot"),
    "winding_env.planner": ("winding_env.planner", "winding_env.reference", "winding_env.geometry",
                            "winding_env.robot", "winding_env.cache_paths"),
    "winding_env.nmpc": ("winding_env.nmpc", "winding_env.robot", "winding_env.cache_paths"),
    "winding_env.conditions": (),
    "winding_env.products": ("winding_env.geometry", "winding_env.reference"),
    "winding_env.scenarios": ("winding_env.conditions", "winding_env.products"),
    "winding_env.plant": ("winding_env.robot", "winding_env.conditions"),
    # the clearance truth, a layer beside the plant: PyBullet bodies of the robot, the nozzle and the cores
    "winding_env.clearance": ("winding_env.clearance", "winding_env.robot", "winding_env.geometry"),
    # the two ways of computing clearances timed against each other: the plant's client, and the env by its id
    "winding_env.clearance.timing": ("winding_env", "winding_env.clearance", "winding_env.geometry",
                                     "winding_env.plant"),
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
    "agents": ("agents", "winding_env", "winding_env.envs.weights", "winding_env.kpi", "winding_env.parallel"),
    # the command-line front ends sit on top of everything
    "agents.cli": ("agents", "winding_env", "winding_env.*"),
}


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


def test_the_repository_refers_to_nothing_outside_it():
    """No text in the repository points into a directory beside it (a clone has only the repository)."""
    offenders = []
    for path in ROOT.rglob("*"):
        if any(part.startswith(".") for part in path.relative_to(ROOT).parts) or not path.is_file():
            continue
        if path == Path(__file__).resolve():  # this test names what it looks for
            continue
        if path.suffix not in {".py", ".md", ".toml", ".txt", ".cfg", ".yaml", ".yml"} and path.name != "Makefile":
            continue
        text = path.read_text(errors="replace")
        if "../shared" in text or "steering repository" in text:
            offenders.append(str(path.relative_to(ROOT)))
    assert not offenders, f"files referring outside the repository: {offenders}"


def test_readme_layout_lists_the_package_tree():
    """Every module and sub-package of winding_env/ is in the README's Layout block, and nothing else is."""
    readme = (ROOT / "README.md").read_text()
    block = readme.split("## Layout", 1)[1].split("```", 2)[1]
    listed, inside = set(), False
    for line in block.splitlines():
        if line.startswith("winding_env/"):
            inside = True
            continue
        if inside and line.startswith("  ") and not line.startswith("   "):
            listed.add(line.split()[0])
        elif inside and line and not line.startswith(" "):
            inside = False
    actual = {p.name + "/" if p.is_dir() else p.name for p in (ROOT / "winding_env").iterdir()
              if p.name not in ("__init__.py", "__pycache__")}
    assert listed == actual, f"README lists {sorted(listed - actual)} not in the tree; misses {sorted(actual - listed)}"
    for entry in ("agents/", "scripts/", "tests/", "docs/"):
        assert f"\n{entry}" in block, f"README layout misses {entry}"
