"""Subprocess driver of the crash/resume test: one SimRig session into a run log.

Usage: python hw_crash_driver.py LOG_DIR SEED PACE [--resume]
Prints the final result as one JSON line.
"""

from __future__ import annotations

import json
import sys

from hw_reference import scipy_features

from hw.runner import resume, run_session
from hw.simrig import SimRig
from jaxpalp import Controller
from jaxpalp.io import load_synthetic_tables


def main() -> None:
    log, seed, pace = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    grid, tables, _ = load_synthetic_tables()
    ctrl = Controller(grid, tables["lateral"], tables["longitudinal"])
    rig = SimRig(4.0, (22.0, 58.0), seed=seed, pace=pace, model="table")
    if "--resume" in sys.argv:
        res = resume(log, rig, ctrl, process=scipy_features, progress=False)
    else:
        res = run_session(rig, ctrl, log, seed=seed, process=scipy_features, progress=False)
    print(json.dumps(res.result))


if __name__ == "__main__":
    main()
