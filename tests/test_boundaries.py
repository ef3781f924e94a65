"""The planner never depends on the simulator: no package outside ``binpick.sim``, the experiments
and the CLI imports ``binpick.sim`` (so it runs unchanged on a real cell behind ``binpick.faces``)."""

import ast
from pathlib import Path

import binpick

ROOT = Path(binpick.__file__).resolve().parent
ALLOWED = {"sim", "experiments", "cli.py", "__main__.py"}  # sim-side and experiment code


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
    return out


def test_planner_packages_never_import_the_simulator():
    offenders = []
    for path in ROOT.rglob("*.py"):
        rel = path.relative_to(ROOT)
        if rel.parts[0] in ALLOWED:
            continue
        bad = {m for m in _imports(path) if m == "binpick.sim" or m.startswith("binpick.sim.")}
        if bad:
            offenders.append(f"{rel}: {sorted(bad)}")
    assert not offenders, offenders
    assert (ROOT / "picking" / "picker.py").is_file()  # the Picker is among the files checked


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _graph() -> dict[str, set[str]]:
    """``{module: binpick modules it imports}`` (at module level or inside functions alike; ``from
    a import b`` counts as importing ``a.b`` when that is a module)."""
    modules = {_module_name(p): p for p in ROOT.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        out: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                out.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module:
                out.add(node.module)
                out.update(f"{node.module}.{a.name}" for a in node.names)
        graph[name] = {m for m in out if m in modules and m != name}
    return graph


#: package -> packages it must never import (the layers: what sits below may not reach up)
FORBIDDEN = {
    "io": {"experiments", "sim", "cli", "serve"},  # config_hash lives beside the config
    "perception": {"io", "experiments", "picking", "grasping", "sim", "cli"},  # recorded frames: experiments/
    "robot": {"grasping", "picking", "perception", "experiments", "sim"},  # the hand's geometry: binpick.hand
    "grasping": {"picking", "experiments", "sim", "robot", "io"},
    "hand.py": {"grasping", "robot", "sim", "picking"},
}


def test_packages_import_only_from_below():
    offenders = []
    for path in ROOT.rglob("*.py"):
        rel = path.relative_to(ROOT)
        banned = FORBIDDEN.get(rel.parts[0], set())
        for m in _imports(path):
            parts = m.split(".")
            if parts[0] == "binpick" and len(parts) > 1 and parts[1] in banned:
                offenders.append(f"{rel}: {m}")
    assert not offenders, offenders
    # the leaks this guards against are gone, not moved
    assert not (ROOT / "perception" / "recorded.py").exists()
    assert not (ROOT / "grasping" / "hand.py").exists()


def test_no_import_cycles():
    """No two modules import each other, directly or round a loop (the simulated cell and the
    physics trial did: cell.execute imported execute, which read cell's helpers)."""
    graph = _graph()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert not cycles, cycles
    assert "binpick.sim.cell" in graph["binpick.sim.execute"]  # the checked graph sees function-level imports
