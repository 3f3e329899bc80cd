"""The layers of docs/architecture.md hold: import-linter checks the contracts in .importlinter
(every import, at the top of a module or inside a function), and a violation does fail it. No
module imports itself through others, no two packages import each other, and the few imports
left inside functions say why. The moved modules' old paths still serve the public API names."""
from __future__ import annotations

import ast
import re
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def lint_imports(root: Path) -> subprocess.CompletedProcess:
    """`lint-imports` on the rvt_ros package under `root`, with the repository's contracts."""
    exe = Path(sys.executable).with_name("lint-imports")
    return subprocess.run([str(exe), "--config", str(REPO / ".importlinter"), "--no-cache"], cwd=root,
                          capture_output=True, text=True, timeout=300, env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(root)})


def test_imports_follow_the_layers():
    out = lint_imports(REPO)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "4 kept, 0 broken" in out.stdout


def test_an_upward_import_breaks_the_contract(tmp_path):
    shutil.copytree(REPO / "rvt_ros", tmp_path / "rvt_ros", ignore=shutil.ignore_patterns("__pycache__"))
    franka = tmp_path / "rvt_ros" / "core" / "franka.py"
    franka.write_text(franka.read_text() + "\n\ndef _late():\n    from rvt_ros.ros import tools  # noqa: F401\n")
    out = lint_imports(tmp_path)
    assert out.returncode != 0
    assert "rvt_ros.core.franka -> rvt_ros.ros.tools" in out.stdout, out.stdout
    assert "rvt_ros layers import only downwards BROKEN" in out.stdout  # an upward import
    assert "only the ROS layer imports rclpy BROKEN" in out.stdout  # and rclpy, through it, below the ROS layer


def test_moved_modules_keep_their_old_paths():
    from rvt_ros import schemas
    from rvt_ros.control import franka as old_franka
    from rvt_ros.core import franka, workspace
    from rvt_ros.core import schemas as core_schemas
    from rvt_ros.perception import OrthoRenderer, Workspace
    from rvt_ros.perception import workspace as old_workspace

    assert old_franka.Q_READY is franka.Q_READY and old_franka.within_limits is franka.within_limits
    assert Workspace is workspace.Workspace is old_workspace.Workspace and old_workspace.VIEWS is workspace.VIEWS
    assert schemas.parse is core_schemas.parse and schemas.SchemaError is core_schemas.SchemaError
    assert OrthoRenderer.__module__ == "rvt_ros.perception.render"


# ------------------------------------------------------------------------------------------------
# The module graph, read from the source: every import, at the top of a module or inside a function.

PACKAGE = REPO / "rvt_ros"
MAX_IMPORTS_IN_FUNCTIONS = 60


def module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def imports_of(path: Path, known: set[str]) -> list[tuple[str, ast.stmt, bool]]:
    """[(imported rvt_ros module, statement, inside a function)] of one file; `from pkg import sub`
    counts as an import of pkg.sub when that is a module."""
    tree = ast.parse(path.read_text())
    inside: set[int] = set()
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            inside.update(id(n) for n in ast.walk(fn) if isinstance(n, (ast.Import, ast.ImportFrom)))
    out = []
    for n in ast.walk(tree):
        if isinstance(n, ast.Import):
            targets = [a.name for a in n.names]
        elif isinstance(n, ast.ImportFrom) and n.module:
            targets = [f"{n.module}.{a.name}" if f"{n.module}.{a.name}" in known else n.module for a in n.names]
        else:
            continue
        for t in targets:
            if t.split(".")[0] == "rvt_ros":
                out.append((t, n, id(n) in inside))
        if not any(t.split(".")[0] == "rvt_ros" for t in targets):
            out.append(("", n, id(n) in inside))  # an outside package: only counted
    return out


def graph() -> dict[str, set[str]]:
    mods = modules()
    return {m: {t for t, _, _ in imports_of(p, set(mods)) if t and t != m} for m, p in mods.items()}


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in g.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return found


def test_no_import_cycles_between_modules():
    assert cycles(graph()) == []


def test_cycles_are_found():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_two_packages_import_each_other():
    pkgs = {module_name(p.parent / "__init__.py") for p in PACKAGE.rglob("__init__.py")}

    def package(m: str) -> str:
        return m if m in pkgs else m.rpartition(".")[0]

    edges = {(package(a), package(b)) for a, targets in graph().items() for b in targets}
    edges = {(a, b) for a, b in edges if a != b and not b.startswith(a + ".") and not a.startswith(b + ".")}
    assert sorted((a, b) for a, b in edges if (b, a) in edges and a < b) == []


def test_imports_inside_functions_are_few_and_say_why():
    """An import inside a function defers a heavy or optional dependency, and its line says which
    (`# lazy: why`); everything else is imported at the top, where the layers can see it."""
    mods = modules()
    lazy = []
    for m, p in mods.items():
        lines = p.read_text().splitlines()
        seen = set()
        for _, stmt, inside in imports_of(p, set(mods)):
            if inside and stmt.lineno not in seen:
                seen.add(stmt.lineno)
                lazy.append((f"{p.relative_to(REPO)}:{stmt.lineno}", lines[stmt.lineno - 1]))
    unexplained = [where for where, line in lazy if not re.search(r"# lazy: \S", line)]
    assert unexplained == []
    assert 0 < len(lazy) <= MAX_IMPORTS_IN_FUNCTIONS


def test_every_module_imports():
    """Every module of the package imports (a probe or a command that nothing else imports would
    otherwise break unnoticed)."""
    names = sorted(m for m in modules() if m != "rvt_ros.cli" and not m.endswith(".__main__"))  # those run a command
    code = "import importlib, sys\nfor m in sys.argv[1:]:\n    importlib.import_module(m)\n"
    out = subprocess.run([sys.executable, "-c", code, *names], capture_output=True, text=True, timeout=300, cwd=REPO)
    assert out.returncode == 0, out.stderr[-3000:]


#: A graph name written as a string: a topic of the node graph or a per-camera topic.
TOPIC_LITERAL = re.compile(r"^/(rvt|sim|cameras|executor|fusion|recorder|panda_\w+)(/[\w{}*<>]*)*$|^/(joint_states|clock)$")


def topic_literals(source: str) -> list[tuple[int, str]]:
    """(line, text) of the string constants in `source` that are graph names (docstrings aside)."""
    tree = ast.parse(source)
    docstrings = {id(node.body[0].value) for node in ast.walk(tree)
                  if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
                  and node.body and isinstance(node.body[0], ast.Expr) and isinstance(node.body[0].value, ast.Constant)}
    return [(node.lineno, node.value) for node in ast.walk(tree)
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docstrings
            and TOPIC_LITERAL.match(node.value)]


def test_topic_names_are_written_once():
    """Every topic and service name of the graph lives in core/topics.py; code names it from there."""
    found = [f"{path.relative_to(REPO)}:{line}: {text!r}" for path in sorted(PACKAGE.rglob("*.py"))
             if path != PACKAGE / "core" / "topics.py" for line, text in topic_literals(path.read_text())]
    assert not found, "topic names written outside rvt_ros/core/topics.py:\n" + "\n".join(found)


def test_topic_literals_are_found():
    source = 'def f():\n    """/rvt/status in a docstring is prose."""\n    a = "/rvt/status"\n    b = f"/cameras/{name}/pose"\n    c = "/tmp/x"\n'
    assert topic_literals(source) == [(3, "/rvt/status"), (4, "/cameras/")]
