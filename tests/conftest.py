"""Test-session set-up: one XLA compilation cache shared by every process of a run.

Most of the suite's time is JAX compiling the same programs again: in each of the two
xdist workers, in every CLI subprocess and in every notebook kernel. A persistent cache
(``JAX_COMPILATION_CACHE_DIR``, read by JAX at import) lets a process read back what another
one compiled; every program is written to it, however fast it compiled
(``JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=0`` unless the caller set it). The directory
is made empty for each run (so a run is timed from a cold start, as on a fresh clone) and
removed at its end; a directory the caller set is kept.

For the same reason the run asks XLA's CPU backend for no LLVM optimisation
(``--xla_backend_optimization_level=0`` in ``XLA_FLAGS``, unless the caller set a level):
the tests run small programs a few times, so compiling dominates (measured on the 2-core
machine: the evaluation, fit, tactile and gradient tests take 27 % less CPU). The programs
compute the same operations; the benchmarks and the package run with XLA's defaults.
"""

from __future__ import annotations

import os
import shutil
import tempfile

import pytest

#: Where the rig tests bind their servers (a free loopback port).
LOOPBACK = "tcp://127.0.0.1:*"


def pytest_configure(config):
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_backend_optimization_level" not in flags:  # inherited by workers and kernels
        os.environ["XLA_FLAGS"] = f"{flags} --xla_backend_optimization_level=0".strip()
    # every program into the cache, not only those that took over a second to compile: the
    # CLI subprocesses and notebook kernels compile many small ones (measured: the rig, hw,
    # calibrate and controller tests take 25 % less CPU)
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    if "JAX_COMPILATION_CACHE_DIR" not in os.environ:  # the controller process (or no xdist)
        os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="jaxpalp-xla-")
        config._jaxpalp_cache_owner = True


def pytest_unconfigure(config):
    if getattr(config, "_jaxpalp_cache_owner", False):
        shutil.rmtree(os.environ.pop("JAX_COMPILATION_CACHE_DIR"), ignore_errors=True)


@pytest.fixture(scope="session")
def shared_tmp(tmp_path_factory):
    """A directory the xdist workers of this run share (their base temp's parent), or this
    run's own base temp without xdist (whose parent holds every earlier run's)."""
    import os

    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


@pytest.fixture(scope="module")
def ctrl():
    """Algorithm 1 on the shipped synthetic tables (the rig tests' controller)."""
    from jaxpalp import Controller
    from jaxpalp.io import load_synthetic_tables

    grid, tables, _ = load_synthetic_tables()
    return Controller(grid, tables["lateral"], tables["longitudinal"])


@pytest.fixture
def server():
    """``server(rig, **kw)``: a started reference ``RigServer`` on loopback (heartbeat
    0.05 s unless given), stopped after the test. Needs pyzmq."""
    from hw.zmq import RigServer

    servers = []

    def make(rig, **kw):
        kw.setdefault("heartbeat_s", 0.05)
        s = RigServer(rig, LOOPBACK, idle_timeout_s=30.0, **kw).start()
        servers.append(s)
        return s

    yield make
    for s in servers:
        s.stop()


@pytest.fixture(scope="session")
def survey_log(tmp_path_factory):
    """A real survey's run log (``jaxpalp survey`` on the simulated rig, a 40 x 30 mm area
    with one nodule) and the surveyor's own ``p_map()`` after each sweep, captured while it
    ran: (log dir, [map after sweep 1, 2, ...]). Read-only to the tests (one run a worker)."""
    import numpy as np

    from jaxpalp.cli import main
    from jaxpalp.lab.phantom_map import from_dict, save_map
    from jaxpalp.lab.specimen import random_specimen
    from jaxpalp.survey import Surveyor

    d = tmp_path_factory.mktemp("survey_view")
    doc = random_specimen(7, area_mm=(0.0, 40.0, 0.0, 30.0), n_nodules=1).to_dict()
    doc["nodules"][0].update(x_mm=20.0, y_mm=15.0, depth_mm=3.0)
    save_map(from_dict(doc), d / "spec.json")
    maps = []
    observe = Surveyor.observe

    def capture(self, *a, **k):
        out = observe(self, *a, **k)
        maps.append(np.asarray(self.p_map(), np.float64).copy())
        return out

    mp = pytest.MonkeyPatch()
    mp.setattr(Surveyor, "observe", capture)
    try:
        rc = main(["survey", "--phantom", str(d / "spec.json"), "--area", "0,40,0,30",
                   "--log", str(d / "log"), "--budget-s", "90", "--expected-nodules", "0.5"])
    finally:
        mp.undo()
    assert rc == 0 and len(maps) >= 2
    from hw.runlog import read_log

    phases = [r["plan"]["phase"] for r in read_log(d / "log")[1] if r["type"] == "sweep"]
    assert {"area", "localise", "depth"} <= set(phases), phases  # a depth phase is logged
    return d / "log", maps
