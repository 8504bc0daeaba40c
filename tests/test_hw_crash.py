"""Kill the runner (a subprocess) mid-session, resume, and get the uninterrupted result."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from hw_reference import scipy_features

from hw.runlog import read_log
from hw.runner import resume, run_session
from hw.simrig import SimRig
from jaxpalp import Controller
from jaxpalp.io import load_synthetic_tables

HERE = Path(__file__).parent
SEED = 11


def _sweeps_on_disk(log: Path) -> int:
    p = log / "records.jsonl"
    if not p.exists():
        return 0
    return sum(
        b'"type":"sweep"' in ln
        for ln in p.read_bytes().splitlines(keepends=True)
        if ln.endswith(b"\n")
    )


def test_kill_mid_session_then_resume_gives_the_uninterrupted_result(tmp_path):
    grid, tables, _ = load_synthetic_tables()
    ctrl = Controller(grid, tables["lateral"], tables["longitudinal"])
    full = run_session(
        SimRig(4.0, (22.0, 58.0), seed=SEED, model="table"),
        ctrl,
        tmp_path / "full",
        seed=SEED,
        process=scipy_features,
        progress=False,
    )
    assert full.result["sweeps"] >= 4, "the session must outlive the kill"

    log = tmp_path / "crashed"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(HERE), str(HERE.parent)]))
    proc = subprocess.Popen(
        [sys.executable, str(HERE / "hw_crash_driver.py"), str(log), str(SEED), "0.1"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        deadline = time.monotonic() + 120.0
        while _sweeps_on_disk(log) < 2:
            assert proc.poll() is None, proc.communicate()[1].decode()[-2000:]
            assert time.monotonic() < deadline, "the runner did not log two sweeps in 120 s"
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    _, records, _ = read_log(log)
    n_logged = sum(r["type"] == "sweep" for r in records)
    assert 2 <= n_logged < full.result["sweeps"]
    assert not any(r["type"] == "result" for r in records)

    res = resume(
        log,
        SimRig(4.0, (22.0, 58.0), seed=SEED, model="table"),
        ctrl,
        process=scipy_features,
        progress=False,
    )
    assert res.result == full.result
    np.testing.assert_array_equal(
        np.asarray(res.state.belief.log_p_depth), np.asarray(full.state.belief.log_p_depth)
    )
    # every sweep of the resumed log equals the uninterrupted one's observation
    _, a, _ = read_log(log)
    _, b, _ = read_log(tmp_path / "full")
    obs = [[r["observation"] for r in x if r["type"] == "sweep"] for x in (a, b)]
    assert obs[0] == obs[1]
    assert json.dumps(res.result)  # JSON-able
