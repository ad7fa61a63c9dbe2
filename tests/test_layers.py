"""The layers of edison, read from the source: the core imports nothing above it (not even inside a
function), no modules import each other in a circle, and the package and ``edison --help`` load
without torch."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import edison

SRC = Path(edison.__file__).resolve().parent


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(SRC.rglob("*.py")):
        parts = list(path.relative_to(SRC.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _statements(tree: ast.Module, inside_functions: bool):
    """The import statements of a module: those run when it is imported (module level, and in
    classes, ``if``, ``try`` and ``with`` blocks there), or, ``inside_functions``, all of them."""
    todo = list(tree.body)
    while todo:
        node = todo.pop()
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)) and not inside_functions:
            continue
        else:
            todo.extend(ast.iter_child_nodes(node))


def imports(module: str, inside_functions: bool) -> set[str]:
    """The edison modules ``module`` imports (``from package import submodule`` counts as the
    submodule)."""
    path = MODULES[module]
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in _statements(ast.parse(path.read_text(), str(path)), inside_functions):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            base = node.module or ""
            if node.level:
                anchor = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                base = f"{anchor}.{base}" if base else anchor
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
        found |= {n for n in names if n == "edison" or n.startswith("edison.")}
    return found


def test_the_source_is_read_whole():
    assert {"edison", "edison.cli", "edison.core.trainer", "edison.core.workers", "edison.distributed"} <= set(MODULES)
    assert "edison.core.task" in imports("edison.core.trainer", inside_functions=False)
    assert "edison.core.jsonfile" in imports("edison.core.task", inside_functions=True)  # a function's import
    assert "edison.core.jsonfile" not in imports("edison.core.task", inside_functions=False)


def test_the_core_imports_nothing_above_it():
    """edison.core.* imports edison.core.* only: not the config, the tasks, the models, the
    distributed backend, the reports or the commands."""
    bad = sorted(f"{m} imports {t}" for m in MODULES if m.startswith("edison.core")
                 for t in imports(m, inside_functions=True) if not t.startswith("edison.core"))
    assert not bad, "the core imports modules above it:\n" + "\n".join(bad)


def find_cycles(graph: dict[str, list[str]]) -> list[str]:
    """Circles in a graph of imports, each as ``a -> b -> ... -> a`` (one per back edge of a
    depth-first search, so at least one for every circle there is)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []
    cycles = []

    def visit(m: str) -> None:
        state[m] = 1
        path.append(m)
        for t in graph.get(m, []):
            if state.get(t) == 1:
                cycles.append(" -> ".join(path[path.index(t):] + [t]))
            elif t not in state:
                visit(t)
        path.pop()
        state[m] = 2

    for m in graph:
        if m not in state:
            visit(m)
    return cycles


def test_cycles_are_found():
    assert find_cycles({"a": ["b"], "b": ["c"], "c": []}) == []
    assert find_cycles({"a": ["b"], "b": ["c"], "c": ["a"], "d": ["a"]}) == ["a -> b -> c -> a"]


def test_no_modules_import_each_other_in_a_circle():
    graph = {m: sorted(imports(m, inside_functions=False) & set(MODULES) - {m}) for m in MODULES}
    cycles = find_cycles(graph)
    assert not cycles, "import cycles at module level:\n" + "\n".join(cycles)


def test_the_package_and_the_help_load_without_torch():
    code = ("import sys, edison, edison.cli\n"
            "try:\n"
            "    edison.cli.main(['--help'])\n"
            "except SystemExit as e:\n"
            "    assert e.code == 0, e.code\n"
            "heavy = [m for m in ('torch', 'pydantic', 'matplotlib', 'ray', 'mujoco') if m in sys.modules]\n"
            "assert not heavy, heavy\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "usage: edison" in r.stdout and "train" in r.stdout
