"""The architecture rules of docs/architecture.md, checked on the source: layers `sim` <-
`predictor` <- `metrics` (nothing imports upward), the rooms inside `sim` and `metrics` in their
order too, no import cycle between modules (imports inside functions count too: a lazy import still
loads the module), at most 8 top-level modules in `sim` and `metrics` besides their rooms, and no
module over 400 lines outside a reviewed list of at most three, each with its reason."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("sim", "predictor", "metrics")
LAYER = {"sim": 0, "predictor": 1, "metrics": 2}
MAX_LINES = 400
MAX_TOP_MODULES = 8
# Rooms inside a package, lowest first: a room imports only from rooms at its level or below.
ROOM_LEVEL = {
    "sim": {"common": 0, "geometry": 1, "types": 2, "hdmap": 3, "tracking": 4, "scenario": 5,
            "world": 6, "dataset": 7, "plan": 8, "closed_loop": 8, "rerun": 8, "generate": 9, "demand": 9,
            "import_tracks": 9},
    "metrics": {"scoring": 0, "closed_loop": 1, "figure6": 1, "evaluate": 1, "study": 2,
                "batch": 2, "replay": 2, "architecture": 2, "tracker_consistency": 2,
                "pedestrian_models": 2, "realism": 2, "compare_offline": 2, "demo": 3},
}
# The reviewed exceptions to MAX_LINES (at most three), each with its reason.
LONG_MODULES = {
    "sim.types": "every type the layers share, each with its fields' shapes, units and validate(), "
                 "and the one predict_modes adapter: split, the types would import each other",
}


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


def _room(module: str) -> tuple[str, str] | None:
    """(package, room) of a module inside sim or metrics; None for the package itself."""
    parts = module.split(".")
    return (parts[0], parts[1]) if len(parts) > 1 and parts[0] in ROOM_LEVEL else None


def test_rooms_import_in_order():
    bad = []
    for m, ts in _graph().items():
        src = _room(m)
        for t in ts:
            dst = _room(t)
            if not src or not dst or src[0] != dst[0] or src == dst:
                continue
            levels = ROOM_LEVEL[src[0]]
            if src[1] not in levels or dst[1] not in levels:
                bad.append(f"{m} or {t}: room missing from ROOM_LEVEL")
            elif levels[dst[1]] > levels[src[1]]:
                bad.append(f"{m} imports {t} (a higher room)")
    assert not bad, "\n".join(bad)


def test_room_level_names_the_rooms_that_exist():
    """ROOM_LEVEL lists every room (subpackage or top-level module) of sim and metrics, and no
    room that is gone (a stale entry would let a new module of that name in unordered)."""
    for pkg, levels in ROOM_LEVEL.items():
        rooms = {p.stem for p in (ROOT / pkg).glob("*.py") if p.stem != "__init__"}
        rooms |= {p.parent.name for p in (ROOT / pkg).glob("*/__init__.py")}
        assert set(levels) == rooms, (f"{pkg}: stale {sorted(set(levels) - rooms)}, "
                                      f"missing {sorted(rooms - set(levels))}")


def test_few_top_level_modules():
    for pkg in ROOM_LEVEL:
        top = sorted(p.stem for p in (ROOT / pkg).glob("*.py") if p.stem != "__init__")
        assert len(top) <= MAX_TOP_MODULES, f"{pkg}/ has {len(top)} top-level modules: {top}"


def test_no_long_modules_outside_the_reviewed_list():
    assert len(LONG_MODULES) <= 3
    long = [f"{path.relative_to(ROOT)} ({path.read_text().count(chr(10))} lines)"
            for m, path in _modules().items()
            if path.read_text().count("\n") > MAX_LINES and m not in LONG_MODULES]
    assert not long, "modules over 400 lines: " + ", ".join(long)


def test_layer_test_sees_an_upward_import(tmp_path):
    """The checker itself: an upward import in a module is found."""
    mods = {"sim.x": tmp_path / "x.py", "metrics.y": tmp_path / "y.py"}
    mods["sim.x"].write_text("def f():\n    from metrics.y import g\n")
    assert _imports(mods["sim.x"], "sim.x", mods) == {"metrics.y"}
