"""The documentation does not drift: every relative link in README.md and docs/ points at a
file (and heading) that exists, every ``package.module.name`` they name can be imported, every
repository path they quote exists, every reference from the code to the docs (``README.md``,
``docs/X.md``, with ``#anchor`` or a quoted section name) finds its file and heading, the
README stays two screens, and nothing refers to design text outside the repository. The
site itself is built strict by ``make test`` (``mkdocs build --strict``), which checks the
links between its pages and the docstrings of the API reference.
"""

from __future__ import annotations

import importlib
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
#: The README is two screens: what it is, install, the commands, a tour, the headline
#: results, the layout and links into docs/.
README_MAX_BYTES = 9_000
PACKAGES = ("jaxpalp", "models", "fitting", "hw")
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
CODE = re.compile(r"`([^`\n]+)`")
DOTTED = re.compile(r"\b((?:jaxpalp|models|fitting|hw)(?:\.[A-Za-z_]\w*)+)")
#: A reference from code to the docs: README(.md) or docs/X.md, then #anchor or ("Section").
DOC_REF = re.compile(r'(?<![\w/.])(README(?:\.md)?|docs/[\w-]+\.md)(?:#([\w-]+)|\s+\("([^"]+)"\))?')
CODE_DIRS = ("jaxpalp", "models", "fitting", "hw", "benchmarks", "tools")
REPO_PATH = re.compile(r"^[\w.-]+(?:/[\w.-]+)+\.(?:py|md|nc|json|toml|ipynb|csv|png)$")


def _code_text(text: str) -> list[str]:
    """Inline code spans and fenced blocks (where the docs name code)."""
    fenced = re.findall(r"```[^\n]*\n(.*?)```", text, flags=re.S)
    rest = re.sub(r"```.*?```", "", text, flags=re.S)
    return fenced + CODE.findall(rest)


def _slug(heading: str) -> str:
    s = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return s.replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)
    return {_slug(h) for h in re.findall(r"^#+\s+(.*)$", text, flags=re.M)}


def _headings(path: Path) -> list[str]:
    """The headings' text, lower case, without markup (what a quoted section name matches)."""
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)
    return [re.sub(r"[`*_]", "", h).strip().lower()
            for h in re.findall(r"^#+\s+(.*)$", text, flags=re.M)]


def dead_doc_references(text: str) -> list[str]:
    """The references to the docs in ``text`` (code: docstrings and comments) whose file,
    ``#anchor`` or ``("Section")`` (the start of a heading) does not exist."""
    bad = []
    for m in DOC_REF.finditer(text):
        name, anchor, section = m.groups()
        dest = ROOT / ("README.md" if name.startswith("README") else name)
        if not dest.is_file():
            bad.append(f"{m.group(0)}: no such file")
        elif anchor and anchor not in _anchors(dest):
            bad.append(f"{m.group(0)}: no heading #{anchor}")
        elif section:
            section = " ".join(section.split())
            if not any(h.startswith(section.lower()) for h in _headings(dest)):
                bad.append(f"{m.group(0)}: no heading {section!r}")
    return bad


def _schema_names() -> set[str]:
    """File-format schema names (``jaxpalp.run_log`` ...): names of formats, not of modules."""
    names = set()
    for pkg in PACKAGES:
        for p in (ROOT / pkg).rglob("*.py"):
            names |= set(re.findall(r'SCHEMA\w* = "((?:jaxpalp)\.[a-z_]+)"', p.read_text()))
    return names


def _resolves(dotted: str) -> bool:
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ModuleNotFoundError:
            continue
        try:
            for attr in parts[i:]:
                obj = getattr(obj, attr)
        except AttributeError:
            return False
        return True
    return False


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_exist(doc):
    bad = []
    for target in LINK.findall(doc.read_text()):
        if re.match(r"^[a-z]+:", target):  # http:, https:, mailto:
            continue
        file, _, anchor = target.partition("#")
        dest = (doc.parent / file).resolve() if file else doc
        if not dest.exists():
            bad.append(f"{target}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            bad.append(f"{target}: no heading #{anchor}")
    assert not bad, f"{doc.name}: dead links {bad}"


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_named_code_exists(doc):
    schemas = _schema_names()
    bad = set()
    for chunk in _code_text(doc.read_text()):
        for dotted in DOTTED.findall(chunk):
            if dotted not in schemas and not _resolves(dotted):
                bad.add(dotted)
        token = chunk.strip()
        if REPO_PATH.match(token) and token.split("/")[0] in {
            *PACKAGES, "tests", "benchmarks", "notebooks", "reports", "docs", ".ci",
        } and not (ROOT / token).exists():
            bad.add(token)
    assert not bad, f"{doc.name} names code or files that do not exist: {sorted(bad)}"


def test_the_checks_catch_a_dead_name_and_a_dead_link(tmp_path):
    assert _resolves("jaxpalp.belief.update")
    assert _resolves("jaxpalp.Grid.paper")
    assert not _resolves("jaxpalp.belief.no_such_function")
    assert not _resolves("fitting.trace_eval")
    doc = tmp_path / "x.md"
    doc.write_text("# Title\n[a](missing.md) [b](#title) [c](#nope)\n")
    with pytest.raises(AssertionError, match=r"missing\.md: no such file.*#nope: no heading"):
        test_relative_links_exist(doc)


def test_references_from_the_code_to_the_docs_exist():
    bad = []
    for d in CODE_DIRS:
        for p in sorted((ROOT / d).rglob("*.py")):
            bad += [f"{p.relative_to(ROOT)}: {b}" for b in dead_doc_references(p.read_text())]
    assert not bad, "dead references to the docs:\n" + "\n".join(bad)


def test_the_code_reference_check_catches_dead_ones():
    ok = 'README ("Install and the two commands"), docs/guide.md#the-core-api, docs/rig.md'
    assert dead_doc_references(ok) == []
    bad = dead_doc_references(
        'README ("What the simulator\n    simplifies"), docs/guide.md#nope, docs/none.md'
    )
    assert [b.split(": ", 1)[1] for b in bad] == [
        "no heading 'What the simulator simplifies'", "no heading #nope", "no such file"]


def test_nothing_refers_to_design_text_outside_the_repository():
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True,
                           check=True).stdout.split()
    bad = []
    for f in files:
        if f.endswith((".py", ".md", ".ipynb", ".toml", ".cfg", ".txt")) and f != "CHANGELOG.md":
            text = (ROOT / f).read_text(errors="replace")
            if re.search(r"(?<![\w/])DESIGN\.md|\.\./shared\b", text):
                bad.append(f)
    assert not bad, f"refer to design text outside the repository: {bad}"


def test_readme_is_two_screens():
    size = len((ROOT / "README.md").read_bytes())
    assert size <= README_MAX_BYTES, f"README.md is {size} bytes; expected <= {README_MAX_BYTES}"
