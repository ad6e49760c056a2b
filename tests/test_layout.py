"""The package's structure: no import circle (late imports included), short functions, faces that hand on the
implementations (not copies), and a command line that starts without torch."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "qfaap"
MAX_FUNCTION_LINES = 80


def _module_name(path: Path, package: Path) -> str:
    parts = (package.name, *path.relative_to(package).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(package: Path = PACKAGE) -> dict[str, set[str]]:
    """module -> the package's modules it imports anywhere in its body (top-level and inside functions)."""
    modules = {_module_name(p, package): p for p in package.rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for mod, path in modules.items():
        pkg = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text())):
            targets: list[str] = []
            if isinstance(node, ast.ImportFrom):
                base = pkg.split(".")[:len(pkg.split(".")) - node.level + 1] if node.level else []
                src = ".".join(base + ([node.module] if node.module else [])) if node.level else node.module or ""
                subs = [f"{src}.{a.name}" for a in node.names if f"{src}.{a.name}" in modules]
                targets += subs if len(subs) == len(node.names) else subs + [src]
            elif isinstance(node, ast.Import):
                targets += [a.name for a in node.names]
            for t in targets:
                while t and t not in modules:
                    t = t.rpartition(".")[0]
                if t and t != mod:
                    graph[mod].add(t)
    return graph


def import_circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    circles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for v in graph:
        if v not in index:
            visit(v)
    return circles


def test_the_circle_finder_sees_a_late_import_circle(tmp_path):
    pkg = tmp_path / "qfaap"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from .b import x\n")
    (pkg / "b.py").write_text("def x():\n    from .a import y\n")
    (pkg / "c.py").write_text("from . import a\n")
    graph = import_graph(pkg)
    assert graph["qfaap.c"] == {"qfaap.a"}     # `from . import a` is the module a, not the package
    assert import_circles(graph) == [["qfaap.a", "qfaap.b"]]


def test_no_import_circle_among_the_modules():
    assert import_circles(import_graph()) == []


#: the floors of the house: a module imports only from lower floors or its own package (the foundations, floor
#: 0, also from each other)
LAYERS = [
    ("qfaap.errors", "qfaap.fileio", "qfaap._faces", "qfaap.records", "qfaap.grasp", "qfaap.quality", "qfaap.config",
     "qfaap.runs", "qfaap.plots", "qfaap.runtime", "qfaap.shipped.registry"),
    ("qfaap.data", "qfaap.models", "qfaap.metrics"),
    ("qfaap.training", "qfaap.attack", "qfaap.sim"),
    ("qfaap.policy",),
    ("qfaap.trials",),
    ("qfaap.shipped",),
    ("qfaap.quickstart", "qfaap.aqp", "qfaap.pqgd", "qfaap.evaluate"),
    ("qfaap.cli",),
    ("qfaap.__main__",),
]


def _floor(module: str) -> tuple[int, str]:
    """(floor, room) of a module: the most specific entry of :data:`LAYERS` that names it or a package above it."""
    best = None
    for floor, names in enumerate(LAYERS):
        for name in names:
            if (module == name or module.startswith(name + ".")) and (best is None or len(name) > len(best[1])):
                best = (floor, name)
    assert best is not None, f"{module} stands on no floor of LAYERS"
    return best


def test_imports_run_down_the_floors():
    upward = []
    for mod, targets in import_graph().items():
        if mod == "qfaap":
            continue
        floor, room = _floor(mod)
        for t in targets - {"qfaap"}:    # the package itself: __version__
            t_floor, t_room = _floor(t)
            if t_room != room and (t_floor > floor or (t_floor == floor and floor > 0)):
                upward.append(f"{mod} (floor {floor}) imports {t} (floor {t_floor})")
    assert upward == []


def test_no_function_is_longer_than_80_lines():
    long = []
    for root in (PACKAGE, REPO / "scripts"):
        for path in root.rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    lines = node.end_lineno - node.lineno + 1
                    if lines > MAX_FUNCTION_LINES:
                        long.append(f"{path.relative_to(REPO)}:{node.lineno} {node.name} ({lines} lines)")
    assert long == []


@pytest.mark.parametrize("face, name, home", [
    ("qfaap.aqp", "optimize_aqp", "qfaap.attack.optimize"),
    ("qfaap.aqp", "AQPConfig", "qfaap.attack.config"),
    ("qfaap.aqp", "paste_in_mask", "qfaap.attack.patch"),
    ("qfaap.aqp", "load_patch", "qfaap.attack.patch"),
    ("qfaap.pqgd", "pqgd", "qfaap.attack.pqgd"),
    ("qfaap.evaluate", "evaluate", "qfaap.attack.evaluate"),
    ("qfaap.policy", "load_policy", "qfaap.policy.grasp_policy"),
    ("qfaap.policy", "PolicyConfig", "qfaap.policy.config"),
    ("qfaap.shipped", "shipped_model", "qfaap.shipped.registry"),
    ("qfaap.training", "train", "qfaap.training.loop"),
    ("qfaap.models", "create_model", "qfaap.models._registry"),
])
def test_each_face_hands_on_the_implementation_not_a_copy(face, name, home):
    import importlib

    assert getattr(importlib.import_module(face), name) is getattr(importlib.import_module(home), name)


def test_a_lazy_face_names_what_it_lacks():
    import qfaap.policy

    with pytest.raises(AttributeError, match="qfaap.policy.*no_such_name"):
        qfaap.policy.no_such_name   # noqa: B018
    assert "load_policy" in dir(qfaap.policy)


def test_the_command_line_starts_without_torch():
    probe = ("import sys\nfrom qfaap.cli import build_parser\nbuild_parser()\n"
             "heavy = sorted(m for m in ('torch', 'pybullet', 'cv2') if m in sys.modules)\n"
             "assert not heavy, heavy")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
