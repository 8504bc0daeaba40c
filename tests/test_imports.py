"""The import rules, checked on the source.

Between packages: jaxpalp <- models <- fitting; hw uses jaxpalp and models; only the
command-line package ``jaxpalp.cli`` composes them all. Inside ``jaxpalp``, layers that import
only downward: the core (maths, belief, controller, signal chain, recordings) <- the simulator
``jaxpalp.sim`` <- the lab's files ``jaxpalp.lab`` <- the evaluation studies
``jaxpalp.studies`` <- ``jaxpalp.cli``. Every ``import`` statement counts, also those inside
functions (a lazy import still ties the packages together).

Each name has one home: no module imports a name from a module (other than a package's
``__init__``, the package's public face) that only imports it from elsewhere. And the module
import graph of the project has no cycle (counting the statements that run
when a module is imported: its top level, ``if TYPE_CHECKING`` blocks included, not those
inside functions).
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("jaxpalp", "models", "fitting", "hw")
CLI = "jaxpalp.cli"

#: What each library package may not import (the command-line package is exempt).
FORBIDDEN = {
    "jaxpalp": {"models", "fitting", "hw", CLI},
    "models": {"fitting", "hw", CLI},
    "fitting": {"hw", CLI},
    "hw": {"fitting", CLI},
}


#: The layers inside ``jaxpalp``, lowest first; a module not under one of them is the core.
LAYERS = ("jaxpalp", "jaxpalp.sim", "jaxpalp.lab", "jaxpalp.studies", CLI)


def layer(module: str) -> int:
    """Rank of a ``jaxpalp`` module's layer (0: the core)."""
    rank = 0
    for i, prefix in enumerate(LAYERS):
        if module == prefix or module.startswith(prefix + "."):
            rank = i
    return rank


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _top_level(tree: ast.Module):
    """The nodes that run on import: the module's body, into ``if`` / ``try`` / ``with``
    blocks, not into function or class bodies."""
    todo = list(tree.body)
    while todo:
        node = todo.pop()
        yield node
        if isinstance(node, ast.If | ast.Try | ast.With):
            for field in ("body", "orelse", "finalbody", "handlers"):
                todo.extend(getattr(node, field, []))
        elif isinstance(node, ast.ExceptHandler):
            todo.extend(node.body)



def _from_module(node: ast.ImportFrom, package: str) -> str:
    """The absolute module of a ``from ... import`` in ``package`` (relative ones resolved)."""
    if not node.level:
        return node.module or ""
    base = package.split(".")
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))

def imported_modules(path: Path) -> set[str]:
    """Absolute names of every module ``path`` imports (relative imports resolved)."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            mod = _from_module(node, package)
            out.add(mod)
            out.update(f"{mod}.{alias.name}" for alias in node.names)
    return out


def _violations(path: Path) -> list[str]:
    name = _module_name(path)
    if name == CLI or name.startswith(CLI + "."):
        return []
    forbidden = FORBIDDEN[name.split(".")[0]]
    bad = []
    for mod in sorted(imported_modules(path)):
        for f in forbidden:
            if mod == f or mod.startswith(f + "."):
                bad.append(f"{name} imports {mod}")
    return bad


def _sources():
    return sorted(p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py"))


def _layer_violations(path: Path) -> list[str]:
    name = _module_name(path)
    if name.split(".")[0] != "jaxpalp":
        return []
    own = layer(name)
    return [f"{name} ({LAYERS[own]}) imports {mod} ({LAYERS[layer(mod)]})"
            for mod in sorted(imported_modules(path))
            if mod.split(".")[0] == "jaxpalp" and layer(mod) > own]


def import_graph(sources) -> dict[str, set[str]]:
    """Module -> the project modules it imports when it is imported. ``from pkg import
    name`` is an edge to the module ``pkg.name`` where that is one, else to ``pkg``."""
    names = {_module_name(p) for p in sources}
    graph = {}
    for path in sources:
        name = _module_name(path)
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        edges = set()
        for node in _top_level(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                edges.update(a.name for a in node.names if a.name in names)
            elif isinstance(node, ast.ImportFrom):
                mod = _from_module(node, package)
                for alias in node.names:
                    sub = f"{mod}.{alias.name}"
                    if sub in names:
                        edges.add(sub)
                    elif mod in names:
                        edges.add(mod)
        graph[name] = edges - {name}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` (its modules in order, the first repeated at the end), or
    None."""
    state: dict[str, int] = {}  # 1: on the stack, 2: done
    stack: list[str] = []

    def visit(node):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def test_every_package_keeps_the_import_rule():
    bad = [v for p in _sources() for v in _violations(p)]
    assert not bad, "import rule broken:\n" + "\n".join(bad)


def _definitions(path: Path) -> tuple[set[str], dict[str, tuple[str, str]]]:
    """(names a module defines at its top level, name -> (module, name) it imports)."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    defined, imported = set(), {}
    for node in _top_level(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            defined.add(node.name)
        elif isinstance(node, ast.Assign | ast.AnnAssign | ast.AugAssign):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            defined |= {n.id for t in targets for n in ast.walk(t) if isinstance(n, ast.Name)}
        elif isinstance(node, ast.ImportFrom):
            mod = _from_module(node, package)
            for alias in node.names:
                imported[alias.asname or alias.name] = (mod, alias.name)
    return defined, imported


def borrowed_names(sources, importers) -> list[str]:
    """``from M import X`` in ``importers`` where M (a module of ``sources``, not a
    package) does not define X but imports it: X is to be imported from its home."""
    modules = {_module_name(p): p for p in sources}
    info = {m: _definitions(p) for m, p in modules.items() if p.name != "__init__.py"}
    bad = []
    for path in importers:
        name = _module_name(path) if path.is_relative_to(ROOT) else path.stem
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if not isinstance(node, ast.ImportFrom):
                continue
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod not in info:
                continue
            defined, imported = info[mod]
            for alias in node.names:
                if alias.name not in defined and alias.name in imported:
                    home = imported[alias.name][0]
                    bad.append(f"{name}: {alias.name} from {mod} (defined in {home})")
    return bad


def test_each_name_is_imported_from_its_home():
    sources = _sources()
    importers = sources + sorted(
        p for d in ("tests", "benchmarks", "tools") for p in (ROOT / d).glob("*.py"))
    bad = borrowed_names(sources, importers)
    assert not bad, "names imported through another module:\n" + "\n".join(bad)


def test_the_home_check_sees_a_borrowed_name(tmp_path, monkeypatch):
    pkg = tmp_path / "jaxpalp" / "sub"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("from .a import A\n")
    (pkg / "a.py").write_text("class A:\n    pass\n")
    (pkg / "b.py").write_text("from .a import A\n")
    (pkg / "c.py").write_text("from .b import A\nfrom . import A as AA\nfrom .a import A as B\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    files = sorted(pkg.glob("*.py"))
    assert borrowed_names(files, files) == ["jaxpalp.sub.c: A from jaxpalp.sub.b (defined in "
                                            "jaxpalp.sub.a)"]


def test_jaxpalp_layers_import_only_downward():
    bad = [v for p in _sources() for v in _layer_violations(p)]
    assert not bad, "layer rule broken:\n" + "\n".join(bad)


def test_the_module_import_graph_has_no_cycle():
    sources = _sources() + sorted((ROOT / "benchmarks").glob("*.py"))
    cycle = find_cycle(import_graph(sources))
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


@pytest.mark.parametrize(
    "files, expected",
    [
        ({"a.py": "from . import b\n", "b.py": "from .a import x\n"}, ["a", "b"]),
        ({"a.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .b import B\n",
          "b.py": "from .a import A\n"}, ["a", "b"]),
        ({"a.py": "import jaxpalp.sub.b\n", "b.py": "from jaxpalp.sub import a\n"}, ["a", "b"]),
        ({"a.py": "def f():\n    from .b import B\n", "b.py": "from .a import A\n"}, None),
        ({"__init__.py": "from .a import A\n", "a.py": "from . import b\n", "b.py": "X = 1\n"},
         None),
    ],
)
def test_the_cycle_check_sees_top_level_cycles_only(tmp_path, monkeypatch, files, expected):
    pkg = tmp_path / "jaxpalp" / "sub"
    pkg.mkdir(parents=True)
    for name, text in files.items():
        (pkg / name).write_text(text)
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    cycle = find_cycle(import_graph(sorted(pkg.glob("*.py"))))
    if expected is None:
        assert cycle is None
    else:
        assert cycle is not None
        assert sorted({m.rpartition(".")[2] for m in cycle}) == expected


def test_the_layer_check_sees_an_upward_import(tmp_path, monkeypatch):
    pkg = tmp_path / "jaxpalp" / "sim"
    pkg.mkdir(parents=True)
    (pkg / "x.py").write_text("def f():\n    from ..studies import episodes\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    assert _layer_violations(pkg / "x.py") == [
        "jaxpalp.sim.x (jaxpalp.sim) imports jaxpalp.studies (jaxpalp.studies)",
        "jaxpalp.sim.x (jaxpalp.sim) imports jaxpalp.studies.episodes (jaxpalp.studies)",
    ]


def test_the_command_line_package_exists_and_is_the_composition_root():
    cli = ROOT / "jaxpalp" / "cli"
    assert (cli / "__init__.py").is_file()
    reached = set()
    for p in cli.rglob("*.py"):
        reached |= {m.split(".")[0] for m in imported_modules(p)}
    assert {"models", "fitting", "hw"} <= reached


def test_no_argparse_outside_the_command_line_package():
    offenders = [
        _module_name(p) for p in _sources()
        if "argparse" in imported_modules(p) and not _module_name(p).startswith(CLI)
    ]
    assert not offenders, f"command-line code outside jaxpalp.cli: {offenders}"


@pytest.mark.parametrize(
    "source, expected",
    [
        ("from models import fit_kde\n", "jaxpalp.x imports models"),
        ("def f():\n    import fitting.svi\n", "jaxpalp.x imports fitting.svi"),
        ("from ..cli import main\n", None),  # relative, resolved below
    ],
)
def test_the_checker_sees_lazy_and_relative_imports(tmp_path, monkeypatch, source, expected):
    pkg = tmp_path / "jaxpalp" / "sub"
    pkg.mkdir(parents=True)
    (pkg / "x.py").write_text(source)
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    found = _violations(pkg / "x.py")
    if expected is None:  # jaxpalp.sub.x -> from ..cli = jaxpalp.cli
        assert any("imports jaxpalp.cli" in v for v in found)
    else:
        assert any(v.startswith(expected.replace("jaxpalp.x", "jaxpalp.sub.x")) for v in found)
