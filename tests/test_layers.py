"""The tree shows the flow: no import cycle between modules, and the core knows no builtin.

The graph is read from the source (``ast``), not from ``sys.modules``: an edge is an import a
module makes when it is imported (at module level, including ``try`` blocks and the like; not
inside a function, which is how a module imports what it needs only at run time, and not under
``if TYPE_CHECKING:``, which only the type checker follows).
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"spm": ROOT / "spm", "spm_builtins.backends": ROOT / "backends", "spm_builtins.subtasks": ROOT / "subtasks", "spm_builtins.primitives": ROOT / "primitives"}
"""Import name -> folder in the repository (pyproject.toml's package-dir mapping)."""


def module_files() -> dict[str, Path]:
    """Every module of the distribution, by its import name."""
    out = {}
    for prefix, folder in PACKAGES.items():
        for path in folder.rglob("*.py"):
            parts = list(path.relative_to(folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join([prefix, *parts])] = path
    return out


def _module_level(body: list[ast.stmt]):
    """The statements run when the module is imported (descending into if/try/with, not into
    functions or classes' methods, and skipping ``if TYPE_CHECKING:``)."""
    for node in body:
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            yield from _module_level(node.orelse)
            continue
        yield node
        for field in ("body", "orelse", "finalbody", "handlers"):
            if isinstance(node, (ast.If, ast.Try, ast.With, ast.ClassDef, ast.ExceptHandler)) and hasattr(node, field):
                yield from _module_level(getattr(node, field))


def imports_of(name: str, path: Path, known: set[str]) -> set[str]:
    """The modules of ``known`` that ``name`` imports when it is imported."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in _module_level(ast.parse(path.read_text()).body):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1] + ([base] if base else []))
            targets = [base] + [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:  # "import a.b.c" imports a, a.b and a.b.c
                target = target.rpartition(".")[0]
            if target and not (name + ".").startswith(target + "."):  # a package's own modules import it freely
                found.add(target)
                parent = target.rpartition(".")[0]
                while parent:  # importing a.b.c runs a/__init__ and a/b/__init__ first (unless
                    if parent in known and not (name + ".").startswith(parent + "."):  # the importer is inside)
                        found.add(parent)
                    parent = parent.rpartition(".")[0]
    return found


def import_graph() -> dict[str, set[str]]:
    files = module_files()
    return {name: imports_of(name, path, set(files)) for name, path in files.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_the_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_the_graph_sees_imports_of_every_form(tmp_path):
    pkg = tmp_path / "p"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from . import b\nfrom p.c import thing\nimport typing\nif typing.TYPE_CHECKING:\n    import p.d\ndef f():\n    import p.d\n")
    (tmp_path / "q.py").write_text("import p.c\n")
    known = {"p", "p.a", "p.b", "p.c", "p.d", "q"}
    assert imports_of("p.a", pkg / "a.py", known) == {"p.b", "p.c"}, "p's own modules import p freely; TYPE_CHECKING and functions do not count"
    assert imports_of("q", tmp_path / "q.py", known) == {"p", "p.c"}, "importing p.c from outside runs p/__init__ first"


def test_no_module_imports_itself_back_through_others():
    found = cycles(import_graph())
    assert not found, "import cycles (make one side import at run time, or move the shared part down):\n" + "\n".join(" <-> ".join(c) for c in found)


def test_the_core_imports_no_builtin_and_the_builtins_not_each_other():
    graph = import_graph()
    for name, deps in graph.items():
        if name.startswith("spm.") or name == "spm":
            assert not [d for d in deps if d.startswith("spm_builtins")], f"{name} (the core) imports a builtin"
    for family in ("spm_builtins.subtasks", "spm_builtins.primitives"):
        for name, deps in graph.items():
            if name.startswith(family):
                assert not [d for d in deps if d.startswith("spm_builtins.backends")], f"{name} imports a backend"


def test_the_flow_runs_one_way_through_the_core():
    """load -> model -> plan -> run: an earlier stage never imports a later one."""
    order = ["spm.load", "spm.model", "spm.plan", "spm.run"]
    graph = import_graph()
    for name, deps in graph.items():
        stage = next((i for i, s in enumerate(order) if name == s or name.startswith(s + ".")), None)
        if stage is None:
            continue
        later = [d for d in deps if any(d == s or d.startswith(s + ".") for s in order[stage + 1:])]
        assert not later, f"{name} ({order[stage]}) imports the later stage {later}"
