"""The import rule, checked on the source: jaxpalp <- models <- fitting; hw uses jaxpalp and
models; only the command-line package ``jaxpalp.cli`` composes them all.

Every ``import`` statement counts, also those inside functions (a lazy import still ties the
packages together).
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


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imported_modules(path: Path) -> set[str]:
    """Absolute names of every module ``path`` imports (relative imports resolved)."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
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


def test_every_package_keeps_the_import_rule():
    bad = [v for p in _sources() for v in _violations(p)]
    assert not bad, "import rule broken:\n" + "\n".join(bad)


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
