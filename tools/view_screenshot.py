"""Make the README's screenshot of the live view: ``python tools/view_screenshot.py OUT.png``.

Runs a palpation on the simulated rig (table model, the signal pipeline) into a temporary
run log, serves it with :class:`hw.view.ViewServer` and saves the page as headless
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
        log = Path("session")
        run_session(SimRig(args.depth, (20.0, 60.0), seed=args.seed, model="table"), ctrl,
                    log, seed=args.seed, progress=False)
        with ViewServer(log, 0) as srv, sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=chromium)
            page = browser.new_page(viewport={"width": 1300, "height": 900})
            page.goto(srv.url)
            page.wait_for_selector('#status[data-state="completed"]')
            page.wait_for_selector("#signal path", timeout=120_000)
            page.wait_for_timeout(300)
            page.screenshot(path=str(out), full_page=True)
            browser.close()
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
