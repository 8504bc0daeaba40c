"""Build hooks of the documentation site (``mkdocs.yml``: ``hooks``).

Two things the site is built from rather than written by hand:

* **The API reference.** One page per package of ``jaxpalp``, ``models``, ``fitting`` and
  ``hw`` (a directory with an ``__init__.py``), listing the package and each of its public
  modules (a name without a leading underscore) as a mkdocstrings ``:::`` block. The list
  is read from the source tree at build time, so a module that moves or is renamed moves
  in the reference with it; the pages are added to the nav under "API reference".
* **The results page's tables.** ``<!-- include PATH [shift=N] -->`` on a line of its own
  is replaced by the file at PATH (relative to the repository root) without its leading
  title (the section that includes it has one), its headings moved N levels down
  (default 1) and its images served from the site;
  ``<!-- bench-table PATH -->`` renders the rows of ``benchmarks/run_all.py --record``
  (``benchmarks/recorded.json``) as a table; ``<!-- script-table SCRIPT:FUNC JSON -->``
  renders the JSON a script wrote with that script's own table function (e.g.
  ``benchmarks/scaling.py:markdown``). A missing file fails the build.
"""

from __future__ import annotations

import importlib.util
import json
import logging
import re
from pathlib import Path

from mkdocs.exceptions import PluginError
from mkdocs.structure.files import File

log = logging.getLogger("mkdocs.hooks.site")

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("jaxpalp", "models", "fitting", "hw")
#: Packages documented on their own pages elsewhere (the command line: docs/cli.md).
SKIP = {"jaxpalp.cli"}
INCLUDE = re.compile(r"^<!--\s*include\s+(\S+)(?:\s+shift=(\d))?\s*-->[ \t]*$", re.M)
BENCH = re.compile(r"^<!--\s*bench-table\s+(\S+)\s*-->[ \t]*$", re.M)
SCRIPT = re.compile(r"^<!--\s*script-table\s+(\S+):(\w+)\s+(\S+)\s*-->[ \t]*$", re.M)
IMAGE = re.compile(r"!\[([^\]]*)\]\(([^)\s:]+)\)")


def _packages() -> list[tuple[str, list[str]]]:
    """(package, [its public modules]) for every package, in source order of names."""
    out = []
    for top in PACKAGES:
        for init in sorted((ROOT / top).rglob("__init__.py")):
            pkg_dir = init.parent
            name = ".".join(pkg_dir.relative_to(ROOT).parts)
            parts = name.split(".")
            if any(p.startswith("_") for p in parts) or any(
                name == s or name.startswith(s + ".") for s in SKIP
            ):
                continue
            mods = sorted(
                f"{name}.{p.stem}" for p in pkg_dir.glob("*.py")
                if not p.stem.startswith("_")
            )
            out.append((name, mods))
    return out


def _api_page(package: str, modules: list[str]) -> str:
    lines = [f"# `{package}`", "", f"::: {package}", "    options:",
             "      members: false", "      show_root_heading: false", ""]
    for mod in modules:
        lines += [f"::: {mod}", ""]
    return "\n".join(lines)


def on_config(config):
    nav = config["nav"]
    api = [{name: f"api/{name}.md"} for name, _ in _packages()]
    for entry in nav:
        if isinstance(entry, dict) and "API reference" in entry:
            entry["API reference"] = [*entry["API reference"], *api]
            break
    else:
        raise PluginError("mkdocs.yml: the nav has no 'API reference' section")
    return config


def _included_images() -> set[Path]:
    """The images of every included file, which the site serves under files/."""
    out = set()
    for doc in (ROOT / "docs").rglob("*.md"):
        for m in INCLUDE.finditer(doc.read_text()):
            path = ROOT / m.group(1)
            if path.is_file():
                for im in IMAGE.finditer(path.read_text()):
                    out.add((path.parent / im.group(2)).resolve())
    return out


def on_files(files, config):
    for name, mods in _packages():
        files.append(File.generated(config, f"api/{name}.md", content=_api_page(name, mods)))
    for src in sorted(_included_images()):
        if src.is_file():
            rel = src.relative_to(ROOT)
            files.append(File.generated(config, f"files/{rel}", abs_src_path=str(src)))
    return files


def _shift(text: str, n: int) -> str:
    out, fenced = [], False
    for line in text.splitlines():
        if line.startswith("```"):
            fenced = not fenced
        if not fenced and re.match(r"^#{1,6}\s", line):
            line = "#" * n + line
        out.append(line)
    return "\n".join(out)


def _bench_table(path: Path) -> str:
    data = json.loads(path.read_text())
    head = ("| benchmark | jaxpalp | reference | ratio | target | date | load (1 min) |\n"
            "|---|---|---|---|---|---|---|")
    rows = []
    for r in data["rows"].values():
        unit = r.get("unit", "")

        def fmt(v, unit=unit):
            if v is None:
                return ""
            if unit == "s":
                return f"{v * 1e3:.3f} ms" if v < 1 else f"{v:.2f} s"
            return f"{v:,.0f} {unit}"

        ref = fmt(r.get("reference"))
        if r.get("reference_impl"):
            ref += f" ({r['reference_impl']})"
        ratio = r.get("ratio")
        load = r.get("run_load_average_1min")
        rows.append(f"| {r['name']} | {fmt(r.get('jaxpalp'))} | {ref} | "
                    f"{'' if ratio is None else f'{ratio:.2f}x'} | {r.get('target', '')} | "
                    f"{r.get('date', data.get('date', ''))} | "
                    f"{'' if load is None else f'{load:.1f}'} |")
    rel = path.relative_to(ROOT)
    return (f"Machine: {data.get('machine', '')}; recorded {data.get('date', '')} by "
            f"`python benchmarks/run_all.py --record` (rows in `{rel}`).\n\n"
            + head + "\n" + "\n".join(rows))


def on_page_markdown(markdown, page, config, files):
    def include(m):
        rel, shift = m.group(1), int(m.group(2) or 1)
        path = ROOT / rel
        if not path.is_file():
            raise PluginError(f"{page.file.src_uri}: include {rel}: no such file")
        text = re.sub(r"\A\s*# [^\n]*\n", "", path.read_text())
        text = _shift(text, shift)

        def image(im):
            src = (path.parent / im.group(2)).resolve()
            if not src.is_file():
                raise PluginError(f"{rel}: image {im.group(2)}: no such file")
            uri = f"files/{src.relative_to(ROOT)}"
            depth = page.file.src_uri.count("/")
            return f"![{im.group(1)}]({'../' * depth}{uri})"

        return "\n" + IMAGE.sub(image, text).strip("\n") + "\n"

    def bench(m):
        path = ROOT / m.group(1)
        if not path.is_file():
            raise PluginError(f"{page.file.src_uri}: bench-table {m.group(1)}: no such file")
        return "\n" + _bench_table(path) + "\n"

    def script(m):
        src, func, data = ROOT / m.group(1), m.group(2), ROOT / m.group(3)
        for path in (src, data):
            if not path.is_file():
                raise PluginError(f"{page.file.src_uri}: script-table {path}: no such file")
        spec = importlib.util.spec_from_file_location(f"_docs_{src.stem}", src)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        res = json.loads(data.read_text())
        when = "; ".join(
            f"{part} {v['date']}, load average {v['load_average_1min'][0]:.1f}"
            for part, v in res.get("measured", {}).items())
        return (f"Machine: {res.get('machine', '')}; measured: {when} "
                f"(`{m.group(3)}`).\n\n" + getattr(mod, func)(res) + "\n")

    markdown = INCLUDE.sub(include, markdown)
    markdown = SCRIPT.sub(script, markdown)
    return BENCH.sub(bench, markdown)
