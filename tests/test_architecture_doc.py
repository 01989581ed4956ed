"""docs/architecture.md against the source: its module map lists every Python module of `sim/`,
`predictor/` and `metrics/` and nothing else, every module path the page names exists, and every
solid arrow of its mermaid diagram is an import between the two rooms it joins (dotted arrows are
files, child processes or lookups by name, and are not checked). The import graph is the one
`tests/test_layers.py` builds with `ast`, lazy imports included; no module is imported here."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from tests.test_layers import PACKAGES, ROOT, _graph

DOC = ROOT / "docs" / "architecture.md"
PATH_RE = re.compile(r"`((?:sim|predictor|metrics)/[\w/]*\w\.py)`")
NODE_RE = re.compile(r'^\s*(\w+)\[+\(?"([\w.]+)')
EDGE_RE = re.compile(r"^\s*(\w+)\s*(-->|-\.->)\s*(?:\|[^|]*\|\s*)?(\w+)\s*$")


def _section(text: str, heading: str) -> str:
    """The body of the `## heading` section of a markdown page (up to the next `## `)."""
    start = text.index(f"\n## {heading}\n")
    end = text.find("\n## ", start + 1)
    return text[start:end if end >= 0 else None]


def _source_modules() -> set[str]:
    return {p.relative_to(ROOT).as_posix() for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")}


def check_module_map(text: str, modules: set[str]) -> list[str]:
    """Problems of a page's module map: modules it misses, module paths the page names anywhere
    that do not exist, entries listed twice."""
    listed = PATH_RE.findall(_section(text, "Module map"))
    named = set(PATH_RE.findall(text))
    return ([f"missing from the module map: {m}" for m in sorted(modules - set(listed))]
            + [f"named but not in the source: {m}" for m in sorted(named - modules)]
            + [f"listed twice in the module map: {m}" for m in sorted(set(listed))
               if listed.count(m) > 1])


def _diagram(text: str) -> tuple[dict[str, str], list[tuple[str, str, str]]]:
    """Nodes (id -> the dotted name its label starts with) and edges (src, arrow, dst) of the
    page's first mermaid block."""
    block = text.split("```mermaid\n", 1)[1].split("```", 1)[0]
    nodes, edges = {}, []
    for line in block.splitlines():
        if m := EDGE_RE.match(line):
            edges.append((m[1], m[2], m[3]))
        elif m := NODE_RE.match(line):
            nodes[m[1]] = m[2]
    return nodes, edges


def _imports_between(src: str, dst: str, graph: dict[str, set[str]]) -> bool:
    """True when a module of room `dst` imports a module of room `src` (rooms as dotted names:
    a package and everything under it, or one module)."""
    def inside(m, room):
        return m == room or m.startswith(room + ".")
    return any(inside(t, src) for m, ts in graph.items() if inside(m, dst) for t in ts)


def check_diagram(text: str, graph: dict[str, set[str]]) -> list[str]:
    """Problems of the diagram: a solid arrow that is not an import, or that touches a node that
    is not a module or package of the source."""
    nodes, edges = _diagram(text)
    bad = [f"arrow from or to an undefined node: {a} {arrow} {b}" for a, arrow, b in edges
           if a not in nodes or b not in nodes]
    for a, arrow, b in edges:
        if arrow != "-->" or a not in nodes or b not in nodes:
            continue
        src, dst = nodes[a], nodes[b]
        if src not in graph or dst not in graph:
            bad.append(f"solid arrow {src} --> {dst}: not a module or package of the source")
        elif not _imports_between(src, dst, graph):
            bad.append(f"solid arrow {src} --> {dst}: {dst} does not import {src}")
    return bad


def test_module_map_lists_every_module_and_nothing_else():
    problems = check_module_map(DOC.read_text(), _source_modules())
    assert not problems, "docs/architecture.md:\n" + "\n".join(problems)


def test_every_solid_arrow_of_the_diagram_is_an_import():
    text = DOC.read_text()
    nodes, edges = _diagram(text)
    assert len(edges) > 20 and len(nodes) > 20  # the diagram was found and parsed
    problems = check_diagram(text, _graph())
    assert not problems, "docs/architecture.md:\n" + "\n".join(problems)


TOY_PAGE = """# Toy

Named elsewhere: `sim/types.py`.

```mermaid
flowchart TD
  types["sim.types<br/>shared types"]
  geo["sim.geometry"]
  file[("shards")]
  geo --> types
  types -.->|by name| geo
  file -.-> types
```

## Module map

| `sim/geometry.py` | frames |
| `sim/types.py` | types |

## After
"""


def test_the_checks_can_fail():
    """On a toy page that passes: a renamed entry, a module left out, a doubled entry, an arrow no
    import backs and an arrow to an undefined node are each reported."""
    modules, graph = {"sim/geometry.py", "sim/types.py"}, _graph()
    assert check_module_map(TOY_PAGE, modules) == [] and check_diagram(TOY_PAGE, graph) == []
    renamed = TOY_PAGE.replace("| `sim/types.py` |", "| `sim/typez.py` |")
    assert check_module_map(renamed, modules) == ["missing from the module map: sim/types.py",
                                                  "named but not in the source: sim/typez.py"]
    assert check_module_map(TOY_PAGE, modules | {"sim/new.py"}) == [
        "missing from the module map: sim/new.py"]
    doubled = TOY_PAGE.replace("## After", "| `sim/types.py` | again |\n\n## After")
    assert check_module_map(doubled, modules) == [
        "listed twice in the module map: sim/types.py"]
    wrong = TOY_PAGE.replace("  geo --> types\n", "  types --> geo\n  types --> ghost\n")
    assert check_diagram(wrong, graph) == [
        "arrow from or to an undefined node: types --> ghost",
        "solid arrow sim.types --> sim.geometry: sim.geometry does not import sim.types"]
    from_file = TOY_PAGE.replace("  file -.-> types", "  file --> types")
    assert check_diagram(from_file, graph) == [
        "solid arrow shards --> sim.types: not a module or package of the source"]


def _all_names(path: Path) -> list[str]:
    tree = ast.parse(path.read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "__all__"
                                                for t in node.targets):
            return list(ast.literal_eval(node.value))
    raise AssertionError(f"{path} has no __all__")


@pytest.mark.parametrize("pkg", ["metrics"])
def test_package_all_names_its_rooms_and_commands(pkg):
    """`metrics.__all__` names exactly its rooms and top-level modules (so `from metrics import
    *` imports what exists), checked without importing them."""
    root = ROOT / pkg
    have = {p.stem for p in root.glob("*.py") if p.stem != "__init__"}
    have |= {p.parent.name for p in root.glob("*/__init__.py")}
    assert sorted(_all_names(root / "__init__.py")) == sorted(have)
