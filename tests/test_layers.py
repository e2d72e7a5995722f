"""The package's imports run one way: utils/config < plant < data < models < codegen < control <
experiments < cli, with the job engine (`engine/`, which knows no study) on the ground beside utils. Walked with ast over every module, including imports inside functions
(a lazy import is still a dependency), so the rule holds as the code grows."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "src" / "usv_nmpc"
ORDER = {"utils": 0, "config": 0, "engine": 0.5, "plant": 1, "data": 2, "models": 3, "codegen": 4, "control": 5,
         "experiments": 6, "cli": 7}


def module_name(path: Path, root: Path = PKG) -> tuple[str, ...]:
    parts = path.relative_to(root).with_suffix("").parts
    return parts[:-1] if parts[-1] == "__init__" else parts


def is_package(mod: tuple[str, ...], root: Path = PKG) -> bool:
    return (root.joinpath(*mod) / "__init__.py").is_file()


def exists(mod: tuple[str, ...], root: Path = PKG) -> bool:
    return is_package(mod, root) or root.joinpath(*mod).with_suffix(".py").is_file() if mod else True


def layer(mod: tuple[str, ...]) -> int | None:
    """The layer of a module; the root package (__version__) sits at the bottom."""
    return ORDER.get(mod[0], None) if mod else 0


def _type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


def imports(path: Path, root: Path = PKG):
    """(line, target module, imported name or None, type_only) for every import of our own package."""
    me = module_name(path, root)
    base_pkg = me if path.name == "__init__.py" else me[:-1]
    tree = ast.parse(path.read_text(), str(path))
    type_only = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and _type_checking(node):
            type_only.update(id(n) for b in node.body for n in ast.walk(b))
    out = []
    for node in ast.walk(tree):
        tc = id(node) in type_only
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == root.name:
                    out.append((node.lineno, tuple(a.name.split(".")[1:]), None, tc))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                up = node.level - 1
                base = base_pkg[:len(base_pkg) - up] if up else base_pkg
                mod = tuple(base) + (tuple(node.module.split(".")) if node.module else ())
            elif node.module and node.module.split(".")[0] == root.name:
                mod = tuple(node.module.split(".")[1:])
            else:
                continue
            for a in node.names:
                sub = mod + (a.name,)
                if exists(sub, root):  # `from . import module`: a dependency on that module
                    out.append((node.lineno, sub, a.name, tc))
                else:
                    out.append((node.lineno, mod, a.name, tc))
    return out


def scan(root: Path = PKG):
    """(upward imports, private imports, dependency graph) of the package at `root`."""
    upward, private, graph = [], [], {}
    for f in sorted(root.rglob("*.py")):
        me = module_name(f, root)
        graph.setdefault(me, set())
        where = f"{f.relative_to(root)}"
        for line, target, name, tc in imports(f, root):
            lm, lt = layer(me), layer(target)
            if lm is not None and lt is not None and lt > lm:
                upward.append(f"{where}:{line} imports {'.'.join(target)} ({me[0]} -> {target[0]})")
            if name and name.startswith("_") and not name.startswith("__") and target != me:
                private.append(f"{where}:{line} imports private {name} from {'.'.join(target) or root.name}")
            if not tc and target != me:
                graph[me].add(target)
    return upward, private, graph


def cycles(graph: dict) -> list[list[tuple[str, ...]]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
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
                out.append(sorted(comp))

    import sys

    old = sys.getrecursionlimit()
    sys.setrecursionlimit(max(old, 10000))
    try:
        for v in list(graph):
            if v not in index:
                visit(v)
    finally:
        sys.setrecursionlimit(old)
    return out


def test_no_module_imports_a_higher_layer():
    upward, _, _ = scan()
    assert not upward, "upward imports:\n  " + "\n  ".join(upward)


def test_no_import_cycle_between_modules():
    found = cycles(scan()[2])
    assert not found, "import cycles:\n  " + "\n  ".join(" <-> ".join(".".join(m) or "usv_nmpc" for m in c)
                                                          for c in found)


def test_nothing_imports_a_private_name_from_another_module():
    _, private, _ = scan()
    assert not private, "private imports:\n  " + "\n  ".join(private)


def test_the_job_engine_knows_no_study():
    """engine/ runs any "package.module:function" job: it imports nothing of ours but utils."""
    bad = [f"{f.relative_to(PKG)}:{line} imports {'.'.join(target)}" for f in (PKG / "engine").rglob("*.py")
           for line, target, _, _ in imports(f) if target[:1] not in (("engine",), ("utils",))]
    assert not bad, "the engine imports a study layer:\n  " + "\n  ".join(bad)


def test_nothing_imports_the_cli():
    bad = [f"{f.relative_to(PKG)}:{line}" for f in PKG.rglob("*.py") if module_name(f)[:1] != ("cli",)
           for line, target, _, _ in imports(f) if target[:1] == ("cli",)]
    assert not bad, f"the cli is the top layer; imported by {bad}"


# ---- the checker itself catches each kind of violation (so the tests above can fail) ----------

@pytest.fixture
def toy(tmp_path):
    root = tmp_path / "usv_nmpc"

    def write(rel, text=""):
        f = root / rel
        f.parent.mkdir(parents=True, exist_ok=True)
        for parent in [f.parent, *f.parent.parents]:
            if parent == tmp_path:
                break
            (parent / "__init__.py").touch()
        f.write_text(text)

    return root, write


def test_checker_finds_upward_lazy_and_absolute_imports(toy):
    root, write = toy
    write("control/run.py", "def f():\n    from ..experiments.position import fly\n")
    write("models/m.py", "import usv_nmpc.control.run\n")
    write("experiments/position.py", "from ..control import run\nfly = 1\n")
    up, _, _ = scan(root)
    assert any("control/run.py:2 imports experiments.position" in u for u in up)
    assert any("models/m.py:1 imports control.run" in u for u in up)
    assert not any(u.startswith("experiments") for u in up)  # downward is fine


def test_checker_finds_cycles_and_private_imports(toy):
    root, write = toy
    write("control/a.py", "from .b import x\n")
    write("control/b.py", "from . import a\nx = 1\n")
    write("control/c.py", "from .b import _hidden, __doc__\n")
    write("control/d.py", "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .e import T\n")
    write("control/e.py", "from .d import y\n")
    up, private, graph = scan(root)
    found = cycles(graph)
    assert [("control", "a"), ("control", "b")] in found
    assert not any(("control", "d") in c for c in found)  # a type-only import is no runtime cycle
    assert private == ["control/c.py:1 imports private _hidden from control.b"]
