"""Make the screenshots of the live view: ``python tools/view_screenshot.py OUT.png
[--survey]``.

Runs a palpation on the simulated rig (table model, the signal pipeline) into a temporary
run log (``--survey``: ``jaxpalp survey`` of a simulated specimen with two nodules, the
physics model), serves it with :class:`hw.view.ViewServer` and saves the page as headless
Chromium renders it (the system's ``chromium``, driven by playwright; nothing is
downloaded). Needs the dev extra (playwright) and chromium.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", help="PNG to write")
    p.add_argument("--depth", type=float, default=4.0, help="simulated nodule depth (mm)")
    p.add_argument("--seed", type=int, default=5)
    p.add_argument("--survey", action="store_true",
                   help="a survey's page (its P(nodule) map) instead of a palpation's")
    args = p.parse_args(argv)
    chromium = shutil.which("chromium")
    if chromium is None:
        raise SystemExit("chromium is not installed (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    from hw.runner import run_session
    from hw.simrig import SimRig
    from hw.view import ViewServer
    from jaxpalp import Controller
    from jaxpalp.io import load_synthetic_tables

    grid, tables, _ = load_synthetic_tables()
    ctrl = Controller(grid, tables["lateral"], tables["longitudinal"])
    out = Path(args.out).resolve()
    with tempfile.TemporaryDirectory() as tmp:
        os.chdir(tmp)  # the page shows the log's path as given: a short relative one
        make_surveyor = None
        if args.survey:
            log = Path("survey")
            make_surveyor = _survey(log, args.seed)
        else:
            log = Path("session")
            run_session(SimRig(args.depth, (20.0, 60.0), seed=args.seed, model="table"),
                        ctrl, log, seed=args.seed, progress=False)
        with ViewServer(log, 0, make_surveyor=make_surveyor) as srv, sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium)
            page = browser.new_page(viewport={"width": 1300, "height": 900})
            page.goto(srv.url)
            page.wait_for_selector('#status[data-state="completed"]')
            page.wait_for_selector("#pmap rect[data-p]" if args.survey else "#signal path",
                                   timeout=120_000)
            page.wait_for_timeout(300)
            page.screenshot(path=str(out), full_page=True)
            browser.close()
    print(f"wrote {out}")
    return 0


def _survey(log: Path, seed: int):
    """Survey a simulated 60 x 50 mm specimen with two nodules into ``log``; the
    surveyor factory of its header."""
    from jaxpalp.cli import main
    from jaxpalp.cli.survey import surveyor_of_header
    from jaxpalp.lab.phantom_map import from_dict, save_map
    from jaxpalp.lab.specimen import random_specimen

    doc = random_specimen(seed, area_mm=(0.0, 60.0, 0.0, 50.0), n_nodules=2).to_dict()
    save_map(from_dict(doc), "specimen.json")
    rc = main(["survey", "--phantom", "specimen.json", "--area", "0,60,0,50", "--log",
               str(log), "--budget-s", "240"])
    if rc != 0:
        raise SystemExit(f"the survey ended with exit code {rc}")
    return surveyor_of_header


if __name__ == "__main__":
    raise SystemExit(main())
