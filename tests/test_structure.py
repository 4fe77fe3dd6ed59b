"""The package's structure: no module imports another in a circle, and no module grows past ~500
lines without a reason written at its top.

Imports are read from the source with ``ast``: module-level imports only (an import inside a
function runs when it is called, and ``if TYPE_CHECKING:`` blocks never run).
"""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx
import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "cobt"


def _module(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _runtime_imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    this = _module(path)
    package = this if path.name == "__init__.py" else this.rpartition(".")[0]
    found: set[str] = set()
    for node in tree.body:
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            continue
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            found.add(base)
            found |= {f"{base}.{a.name}" for a in node.names}
    return {m for m in found if m.split(".")[0] == "cobt"}


def test_no_module_imports_another_in_a_circle():
    modules = {_module(p): p for p in PACKAGE.rglob("*.py")}
    graph = nx.DiGraph()
    for name, path in modules.items():
        graph.add_node(name)
        for target in _runtime_imports(path):
            if target in modules and target != name and not name.startswith(target + "."):
                graph.add_edge(name, target)
    cycles = list(nx.simple_cycles(graph))
    assert not cycles, "import circles: " + "; ".join(" -> ".join(c + c[:1]) for c in cycles[:5])


def test_a_long_module_says_why_at_its_top():
    for path in PACKAGE.rglob("*.py"):
        lines = path.read_text(encoding="utf-8").count("\n")
        if lines > 520:
            doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or ""
            assert "Long because" in doc, f"{path.relative_to(PACKAGE.parent)}: {lines} lines"


# Distributions the package uses without importing them by name, and why.
USED_INDIRECTLY = {
    "daqp": "the QP solver mink.solve_ik is told to use by name (cobt/sim/robot.py)",
    "imageio-ffmpeg": "imageio's MP4 writer (cobt/sim/render.py, --render FILE.mp4)",
    "pytransform3d": "movement_primitives' Cartesian DMP imports it without declaring it",
}
IMPORT_NAMES = {
    "eclipse-zenoh": "zenoh",
    "py-trees": "py_trees",
    "ruamel.yaml": "ruamel",
    "movement-primitives": "movement_primitives",
}


def test_every_declared_dependency_is_used_and_every_import_is_declared():
    import re
    import sys

    tomllib = pytest.importorskip("tomllib")  # Python 3.11+

    project = tomllib.loads((PACKAGE.parent / "pyproject.toml").read_text())["project"]
    declared = {re.split(r"[<>=!;\[ ]", d, maxsplit=1)[0] for d in project["dependencies"]}
    imported: set[str] = set()
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                imported |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                imported.add(node.module.split(".")[0])
    third_party = imported - set(sys.stdlib_module_names) - {"cobt"}
    names = {IMPORT_NAMES.get(d, d.replace("-", "_")): d for d in declared}
    unused = sorted(d for n, d in names.items() if n not in imported and d not in USED_INDIRECTLY)
    missing = sorted(third_party - set(names))
    assert not unused, f"declared but never imported: {unused}"
    assert not missing, f"imported but not declared: {missing}"
