"""A griffe extension for the project's docstrings, applied before they are parsed.

* Google ``Args:`` entries that name several parameters at once (``x, y: the nodule's
  position (mm).``), which Google-style parsers take for one name, become one entry per
  name, each with the whole description, so that every name is still checked against the
  signature (a name the signature lacks stays a build warning).
* Sphinx cross-reference roles (``:func:`name```, ``:class:``, ``:mod:``, ...), which
  Markdown would print as they are, become inline code.
"""

from __future__ import annotations

import re

import griffe

SECTION = re.compile(r"^(\s*)(Args|Arguments|Parameters|Keyword Args|Other Parameters):\s*$")
ROLE = re.compile(r":(?:py:)?(?:func|class|mod|meth|attr|data|obj|exc|const):`~?([^`]+)`")
ENTRY = re.compile(r"^(\s+)(\*{0,2}\w+(?:\s*,\s*\*{0,2}\w+)+)(\s*(?:\([^)]*\))?\s*:.*)$")


def split_entries(text: str) -> str:
    """``a, b: desc`` entries of the parameter sections as ``a: desc`` and ``b: desc``."""
    lines = text.splitlines()
    out: list[str] = []
    i = 0
    while i < len(lines):
        line = lines[i]
        out.append(line)
        i += 1
        m = SECTION.match(line)
        if not m:
            continue
        base = len(m.group(1))
        while i < len(lines):
            line = lines[i]
            if line.strip() and len(line) - len(line.lstrip()) <= base:
                break  # the section ends
            e = ENTRY.match(line)
            if not e:
                out.append(line)
                i += 1
                continue
            indent = len(e.group(1))
            body = [e.group(3)]
            i += 1
            while i < len(lines) and (not lines[i].strip()
                                      or len(lines[i]) - len(lines[i].lstrip()) > indent):
                body.append(lines[i])
                i += 1
            blank = 0
            while body and not body[-1].strip():
                body.pop()
                blank += 1
            for name in re.split(r"\s*,\s*", e.group(2)):
                out.append(e.group(1) + name + body[0])
                out.extend(body[1:])
            out.extend([""] * blank)
    return "\n".join(out)


class SplitParameterNames(griffe.Extension):
    """Rewrites multi-name parameter entries before the docstrings are parsed."""

    def on_object(self, *, obj, loader, **kwargs) -> None:
        if obj.docstring is not None:
            text = ROLE.sub(r"`\1`", obj.docstring.value)
            obj.docstring.value = split_entries(text) if "," in text else text

    def on_module(self, *, mod, loader, **kwargs) -> None:
        self.on_object(obj=mod, loader=loader)

    def on_package(self, *, pkg, loader, **kwargs) -> None:
        self.on_object(obj=pkg, loader=loader)
