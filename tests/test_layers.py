"""The package's layers (README, "Repository"; docs/architecture.md): each folder imports only the layers below it,
and no two modules share a name."""

from __future__ import annotations

import ast
from collections import Counter
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "pixviz"

# layer -> the layers it may import (besides itself and the package root, which holds only the version).
ALLOWED: dict[str, set[str]] = {
    "util": set(),
    "data": {"util"},
    "synth": {"util", "data"},
    "core": {"util", "data"},
    "rerun_log": {"util", "data", "core"},
    "train": {"util", "data", "core", "rerun_log"},
    "runs": {"util", "data", "synth", "core", "rerun_log", "train"},
    "viewer": {"util", "data", "core", "rerun_log", "runs"},
    "commands": {"util", "data", "synth", "core", "rerun_log", "train", "runs", "viewer"},
    "": {"commands", "util"},  # pixviz/cli.py, __main__.py, __init__.py
}


def layer_of(module: str) -> str:
    """``pixviz.core.pnp`` -> ``core``; ``pixviz.cli`` -> ``""`` (the top)."""
    parts = module.split(".")
    return parts[1] if len(parts) > 2 else ""


def pixviz_imports(source: str, module: str) -> list[tuple[int, str]]:
    """``(line, imported module)`` for every import of pixviz in ``source``, lazy ones inside functions too."""
    package = module.rsplit(".", 1)[0]
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names if a.name.split(".")[0] == "pixviz"]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against the module's package
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            if name.split(".")[0] != "pixviz":
                continue
            if name == "pixviz" or node.module is None:  # `from pixviz import x`: x may be a module
                out += [(node.lineno, f"{name}.{a.name}") for a in node.names if a.name != "__version__"]
            else:
                out.append((node.lineno, name))
    return out


def violations(source: str, module: str) -> list[str]:
    """The imports of ``module`` that reach a layer it may not import."""
    mine = layer_of(module)
    bad = []
    for line, target in pixviz_imports(source, module):
        theirs = layer_of(target) if target.count(".") >= 1 else ""
        if target.count(".") == 1 and (PACKAGE / target.split(".")[1]).is_dir():
            theirs = target.split(".")[1]  # `import pixviz.core` or `from pixviz import core`
        if theirs != mine and theirs not in ALLOWED[mine]:
            bad.append(f"{module}:{line} imports {target} ({mine or 'top'} may not import {theirs or 'top'})")
    return bad


def modules() -> dict[str, Path]:
    return {".".join(p.relative_to(PACKAGE.parent).with_suffix("").parts): p for p in sorted(PACKAGE.rglob("*.py"))}


def test_every_module_imports_only_the_layers_below_it():
    found = [v for m, p in modules().items() for v in violations(p.read_text(), m)]
    assert not found, "\n".join(found)


def test_every_folder_is_a_known_layer():
    folders = {p.name for p in PACKAGE.iterdir() if p.is_dir() and p.name != "__pycache__"}
    assert folders == set(ALLOWED) - {""}
    for m in modules():
        assert layer_of(m) in ALLOWED, m


def test_the_checker_catches_an_upward_import():
    lazy_upward = "def f():\n    from pixviz.viewer.debugger import ViewerApp\n    return ViewerApp\n"
    assert violations(lazy_upward, "pixviz.core.pnp") == [
        "pixviz.core.pnp:2 imports pixviz.viewer.debugger (core may not import viewer)"]
    assert violations("from pixviz.train import loop\n", "pixviz.data.scene")  # from-import of a module
    assert violations("from ..runs import results\n", "pixviz.train.loop")  # relative
    assert not violations("from pixviz.util.errors import PixvizError\nimport numpy\n", "pixviz.core.pnp")
    assert not violations("from pixviz import __version__\n", "pixviz.synth.generate")


def test_module_names_do_not_collide():
    names = Counter(p.stem for p in PACKAGE.rglob("*.py") if p.stem != "__init__")
    assert [n for n, c in names.items() if c > 1] == []
    top = {p.stem for p in PACKAGE.parent.glob("*.py")}  # app.py beside the package
    assert not top & set(names)


def import_graph(sources: dict[str, str]) -> dict[str, set[str]]:
    """Module -> the pixviz modules it imports (lazy ones too; ``from pkg import mod`` as ``pkg.mod`` when it is one)."""
    graph: dict[str, set[str]] = {}
    for module, source in sources.items():
        names = {n.lineno: [a.name for a in n.names] for n in ast.walk(ast.parse(source))
                 if isinstance(n, ast.ImportFrom)}
        targets = set()
        for line, target in pixviz_imports(source, module):
            found = [f"{target}.{a}" for a in names.get(line, []) if f"{target}.{a}" in sources]
            while not found and target not in sources and "." in target:  # `from pixviz.core.pnp import solve`
                target = target.rsplit(".", 1)[0]
            targets.update(found or ([target] if target in sources else []))
        graph[module] = targets - {module}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str]:
    """One import cycle as ``[a, b, ..., a]``, or [] (depth-first search)."""
    state: dict[str, int] = {}
    path: list[str] = []

    def visit(m: str) -> list[str]:
        state[m] = 1
        path.append(m)
        for t in sorted(graph.get(m, ())):
            if state.get(t) == 1:
                return path[path.index(t):] + [t]
            if t not in state and (cycle := visit(t)):
                return cycle
        state[m] = 2
        path.pop()
        return []

    for m in sorted(graph):
        if m not in state and (cycle := visit(m)):
            return cycle
    return []


def test_no_import_cycle_between_modules():
    """Within a layer too (train.loop and train.buffer_mapping called each other's main), lazy imports counted;
    packages' ``__init__`` modules are left out (they import nothing of their own)."""
    sources = {m: p.read_text() for m, p in modules().items() if not m.endswith("__init__")}
    assert find_cycle(import_graph(sources)) == []


def test_the_cycle_finder_sees_a_made_cycle():
    made = {"pixviz.train.a": "from pixviz.train import b\n",
            "pixviz.train.b": "def f():\n    from pixviz.train.a import main\n",
            "pixviz.train.c": "from pixviz.train.a import main\n"}
    assert find_cycle(import_graph(made)) == ["pixviz.train.a", "pixviz.train.b", "pixviz.train.a"]
    assert find_cycle(import_graph({**made, "pixviz.train.b": "import numpy\n"})) == []
