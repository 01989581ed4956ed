"""The architecture rules of docs/architecture.md, checked on the source: layers `sim` <-
`predictor` <- `metrics` (nothing imports upward), no import cycle between modules (imports
inside functions count too: a lazy import still loads the module), and no module over ~400
lines unless its docstring says why (a line starting with "Length:")."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("sim", "predictor", "metrics")
LAYER = {"sim": 0, "predictor": 1, "metrics": 2}
MAX_LINES = 400


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def _resolve(name: str, modules: dict) -> str | None:
    """The project module an import of `name` loads (a package, a module, or the module
    holding an imported name), or None for third-party imports."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def _runtime_nodes(tree: ast.AST):
    """Every node except those under `if TYPE_CHECKING:` (never imported at run time)."""
    stack = [tree]
    while stack:
        node = stack.pop()
        yield node
        if isinstance(node, ast.If) and getattr(node.test, "id", None) == "TYPE_CHECKING":
            stack.extend(node.orelse)
            continue
        stack.extend(ast.iter_child_nodes(node))


def _imports(path: Path, module: str, modules: dict) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    is_pkg = path.name == "__init__.py"
    out = set()
    for node in _runtime_nodes(tree):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = module.split(".") if is_pkg else module.split(".")[:-1]
                pkg = pkg[:len(pkg) - node.level + 1]
                base = ".".join(pkg + ([base] if base else []))
            names = [f"{base}.{a.name}" for a in node.names] + [base]
        for n in names:
            target = _resolve(n, modules)
            if target and target != module:
                out.add(target)
    return out


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {m: _imports(p, m, modules) for m, p in modules.items()}


def test_no_upward_imports():
    bad = [f"{m} imports {t}" for m, ts in _graph().items() for t in ts
           if LAYER[t.split(".")[0]] > LAYER[m.split(".")[0]]]
    assert not bad, "\n".join(bad)


def _is_parent(a: str, b: str) -> bool:
    return b.startswith(a + ".")


def test_no_import_cycles():
    graph = _graph()
    # A package __init__ re-exporting its submodules is not a cycle with them.
    graph = {m: {t for t in ts if not _is_parent(m, t) and not _is_parent(t, m)}
             for m, ts in graph.items()}
    state: dict[str, int] = {}
    cycles = []

    def visit(m, stack):
        state[m] = 1
        stack.append(m)
        for t in sorted(graph.get(m, ())):
            if state.get(t) == 1:
                cycles.append(" -> ".join(stack[stack.index(t):] + [t]))
            elif not state.get(t):
                visit(t, stack)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if not state.get(m):
            visit(m, [])
    assert not cycles, "\n".join(cycles)


def test_long_modules_say_why():
    long = []
    for m, path in _modules().items():
        text = path.read_text()
        if text.count("\n") > MAX_LINES:
            doc = ast.get_docstring(ast.parse(text)) or ""
            if not any(line.startswith("Length:") for line in doc.splitlines()):
                long.append(f"{path.relative_to(ROOT)} ({text.count(chr(10))} lines)")
    assert not long, "modules over 400 lines without a 'Length:' note: " + ", ".join(long)


def test_layer_test_sees_an_upward_import(tmp_path):
    """The checker itself: an upward import in a module is found."""
    mods = {"sim.x": tmp_path / "x.py", "metrics.y": tmp_path / "y.py"}
    mods["sim.x"].write_text("def f():\n    from metrics.y import g\n")
    assert _imports(mods["sim.x"], "sim.x", mods) == {"metrics.y"}
