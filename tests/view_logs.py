"""Run logs for the live view and MCAP tests, made once per test run and shared.

A completed session and one aborted by the force limit (the real runner on the SimRig,
table model, the scipy reference features: no signal-pipeline compile) and a partial
calibration (4 sweeps of a 20-sweep plan). The two test modules and both xdist workers
read the same directories: the first to come makes them under an ``flock``, the others
wait for it (the pytest-xdist recipe for a fixture run once). Tests that change a log
copy it first.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

from hw_reference import scipy_features

#: The names of the shared logs.
NAMES = ("done", "aborted", "cal")


class CalFeatures:
    """The fields ``hw.calibrate.sweep_features`` reads, from the scipy reference."""

    def __init__(self, rec):
        f = scipy_features(rec)
        self.prominence, self.t_peak, self.x_n, self.y_n = f.prominence, f.t_peak, f.x_n, f.y_n
        self.peak_at_edge, self.n_saturated, self.nan_interpolated = False, 0, False


def calibration_plan():
    from jaxpalp.lab.calibration_design import make_plan
    from jaxpalp.lab.phantom_map import default_map

    return make_plan(default_map(), "sites:1,1", stiffnesses=[0.68, 0.87], seed=3)


def _make(d: Path) -> None:
    from hw.calibrate import run_calibration
    from hw.runner import run_session
    from hw.safety import SafetyLimits
    from hw.simrig import SimRig
    from jaxpalp import Controller
    from jaxpalp.io import load_synthetic_tables
    from jaxpalp.lab.phantom_map import default_map, to_sim_phantom

    grid, tables, _ = load_synthetic_tables()
    ctrl = Controller(grid, tables["lateral"], tables["longitudinal"])
    done = run_session(SimRig(4.0, (20.0, 60.0), seed=5, model="table"), ctrl, d / "done",
                       process=scipy_features, progress=False, seed=5)
    assert done.status == "completed" and len(done.rows) >= 4
    aborted = run_session(SimRig(4.0, (20.0, 60.0), seed=5, model="table",
                                 safety=SafetyLimits(max_force_n=3.0)),
                          ctrl, d / "aborted", process=scipy_features, progress=False, seed=5)
    assert aborted.status == "aborted"
    m = default_map()
    run = run_calibration(SimRig(seed=1, model="table", phantom=to_sim_phantom(m)),
                          calibration_plan(), d / "cal", phantom=m, process=CalFeatures,
                          progress=False, stop_after=4)
    assert run.status == "stopped" and run.done == 4


def shared_logs(tmp_path_factory) -> dict[str, Path]:
    """{"done", "aborted", "cal"}: the shared logs' directories (made on first use)."""
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # shared by the workers of this run
    d = root / "view-logs"
    with open(root / "view-logs.lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        if not (d / "ready").exists():
            d.mkdir(exist_ok=True)
            _make(d)
            (d / "ready").touch()
    return {name: d / name for name in NAMES}
