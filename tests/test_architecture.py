"""The package's import structure: no import cycle between any two robcompose modules, and
the layer contract of pyproject.toml ([tool.importlinter]) kept.

Imports inside functions and under ``TYPE_CHECKING`` count (grimp reads every import
statement): a lazy import is still a cycle.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

grimp = pytest.importorskip("grimp", reason="import-linter is in the [dev] extra")

ROOT = Path(__file__).resolve().parents[1]


def _cycles(graph: grimp.ImportGraph) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for root in sorted(graph.modules):
        if root in index:
            continue
        work = [(root, iter(sorted(graph.find_modules_directly_imported_by(root))))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append(
                        (child, iter(sorted(graph.find_modules_directly_imported_by(child))))
                    )
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def test_no_import_cycle_between_modules() -> None:
    cycles = _cycles(grimp.build_graph("robcompose"))
    assert cycles == [], f"import cycles: {cycles}"


def test_cycle_finder_finds_a_planted_cycle(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pkg = tmp_path / "cyclepkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from cyclepkg import b\n")
    (pkg / "b.py").write_text("import cyclepkg.a\n")
    (pkg / "c.py").write_text("import cyclepkg.b\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert _cycles(grimp.build_graph("cyclepkg")) == [["cyclepkg.a", "cyclepkg.b"]]


def test_layer_contract_is_kept() -> None:
    exe = shutil.which("lint-imports", path=str(Path(sys.executable).parent))
    assert exe is not None, "lint-imports (import-linter) is not installed beside python"
    proc = subprocess.run([exe], cwd=ROOT, capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stdout[-3000:]


def test_every_module_is_in_the_architecture_doc_with_a_summary_line() -> None:
    """docs/architecture.md lists every module of the package (the layout a new engineer
    reads first), and each module's docstring starts with the one thing it holds."""
    import ast

    doc = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    missing, undocumented = [], []
    for path in sorted((ROOT / "robcompose").rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if path.name == "__main__.py":
            continue
        if f"`{rel}`" not in doc:
            missing.append(rel)
        summary = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8")))
        if not summary or not summary.strip().split("\n")[0].strip():
            undocumented.append(rel)
    assert missing == [], f"not in docs/architecture.md: {missing}"
    assert undocumented == [], f"no summary line: {undocumented}"
