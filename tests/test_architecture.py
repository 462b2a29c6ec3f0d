"""The package's imports point one way (docs/architecture.md).

The graph is read from the source with `ast` (module-level and function-level
imports alike, so a lazy import cannot hide an upward edge). Two rules:

* no cycle anywhere in `jaxfield` (the root package, the public door, is left
  out: it imports everything and is imported by the extensions' public-API users);
* every core module imports only modules of its own layer or below.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "jaxfield"

#: the core's layers, lowest first: a module may import its own layer or lower ones
LAYERS = (
    ("base", ("_errors", "_compact", "_shard", "_cache")),
    ("geometry", ("_geometry",)),
    ("plan", ("_plan",)),
    ("packing", ("_field", "_field.types", "_field.pack")),
    ("parameters", ("_field.params", "_field.assemble")),
    ("evaluation", ("_field.kernel", "_field.locate", "_field.evaluate", "_field.io")),
    ("rollout", ("_rollout",)),
    ("checks", ("_checks",)),
    ("pipeline", ("_build",)),
    ("tuning and dynamics", ("_tune", "losses", "_dynamic")),
    ("extensions", ("cad", "nonholonomic")),
    ("user interface", ("plot", "cli", "__main__", "distributed")),
)


def _modules(root: Path = ROOT) -> dict[str, Path]:
    out = {}
    for path in root.rglob("*.py"):
        parts = list(path.relative_to(root.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def import_graph(root: Path = ROOT) -> dict[str, set[str]]:
    """module -> the jaxfield modules it imports (any import statement, any depth)."""
    mods = _modules(root)
    graph = {}
    for name, path in mods.items():
        package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                targets = [target] + [f"{target}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                continue
            deps |= {t for t in targets if t in mods}
        graph[name] = deps - {name}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of `graph` as a list of modules (first == last), or None."""
    state = {}
    stack = []

    def visit(v):
        state[v] = 1
        stack.append(v)
        for w in sorted(graph.get(v, ())):
            if state.get(w) == 1:
                return stack[stack.index(w):] + [w]
            if w not in state:
                found = visit(w)
                if found:
                    return found
        stack.pop()
        state[v] = 2
        return None

    for v in sorted(graph):
        if v not in state:
            found = visit(v)
            if found:
                return found
    return None


def layer_of(module: str) -> int | None:
    """The layer of the longest prefix in LAYERS that names `module` or a package above it."""
    rel = module.split(".", 1)[1] if "." in module else ""
    best, found = -1, None
    for k, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            if (rel == p or rel.startswith(p + ".")) and len(p) > best:
                best, found = len(p), k
    return found


def upward_imports(graph: dict[str, set[str]]) -> list[tuple[str, str]]:
    bad = []
    for mod, deps in graph.items():
        lm = layer_of(mod)
        if lm is None:
            continue
        for dep in deps:
            ld = layer_of(dep)
            if ld is not None and ld > lm:
                bad.append((mod, dep))
    return sorted(bad)


@pytest.fixture(scope="module")
def graph():
    g = import_graph()
    g.pop("jaxfield")  # the public door imports every layer
    return g


def test_every_module_has_a_layer(graph):
    missing = sorted(m for m in graph if layer_of(m) is None)
    assert not missing, f"modules outside every layer of LAYERS: {missing}"


def test_no_import_cycle(graph):
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_imports_point_down(graph):
    bad = upward_imports(graph)
    assert not bad, "upward imports (see docs/architecture.md): " + ", ".join(
        f"{a} ({LAYERS[layer_of(a)][0]}) -> {b} ({LAYERS[layer_of(b)][0]})" for a, b in bad)


def test_the_checks_catch_a_cycle_and_an_upward_import(tmp_path):
    """The checker itself bites: a copy of the package with one added back edge
    (the kernel importing the rollout, as `Field.with_faces` once reached up into
    `_dynamic`) shows both a cycle and an upward import."""
    import shutil

    pkg = tmp_path / "jaxfield"
    shutil.copytree(ROOT, pkg, ignore=shutil.ignore_patterns("__pycache__", "data"))
    kernel = pkg / "_field" / "kernel.py"
    kernel.write_text(kernel.read_text() + "\n\ndef _back():\n    from .._rollout import rollout\n")
    g = import_graph(pkg)
    g.pop("jaxfield")
    assert find_cycle(g) is not None
    assert ("jaxfield._field.kernel", "jaxfield._rollout") in upward_imports(g)
