"""Kill ``jaxpalp palpate`` (a subprocess) mid-session, ``--resume`` it, and get the
uninterrupted result.

The two subprocesses share a persistent JAX compilation cache (the test run's, from
tests/conftest.py, or a fresh one for this test): what the killed one compiles, the resumed
one loads; the uninterrupted reference session runs in a thread of this process meanwhile.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from hw.runlog import read_log
from hw.runner import run_session
from hw.simrig import SimRig
from jaxpalp import Controller
from jaxpalp.controller import DETECTION_DEFAULTS
from jaxpalp.io import load_synthetic_tables

HERE = Path(__file__).parent
SEED = 11
NODULE = ("--depth", "4", "--nodule-x", "22", "--nodule-y", "58")


def _sweeps_on_disk(log: Path) -> int:
    p = log / "records.jsonl"
    if not p.exists():
        return 0
    return sum(
        b'"type":"sweep"' in ln
        for ln in p.read_bytes().splitlines(keepends=True)
        if ln.endswith(b"\n")
    )


def _palpate(cache: Path, *args: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "jaxpalp.cli", "palpate", *args]
    env = dict(os.environ, PYTHONPATH=str(HERE.parent),
               JAX_COMPILATION_CACHE_DIR=os.environ.get("JAX_COMPILATION_CACHE_DIR", str(cache)),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
               JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="-1")
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _uninterrupted(log: Path):
    grid, tables, _ = load_synthetic_tables()  # what --sim-model table composes
    # palpate's default rules (the table has no site effect; the zero is the sweep's start)
    ctrl = Controller(grid, tables["lateral"], tables["longitudinal"], rule="eig",
                      **DETECTION_DEFAULTS)
    rig = SimRig(4.0, (22.0, 58.0), seed=SEED, model="table", grid=grid, tables=tables)
    return run_session(rig, ctrl, log, seed=SEED, progress=False)


def test_kill_mid_session_then_resume_gives_the_uninterrupted_result(tmp_path):
    """The CLI path a rig user takes: the options stored in the log bring the same rig,
    tables and rule back, and the resumed session ends where the uninterrupted one did."""
    cache, log = tmp_path / "jax_cache", tmp_path / "crashed"
    with ThreadPoolExecutor(1) as pool:
        reference = pool.submit(_uninterrupted, tmp_path / "full")
        # paced at 0.05 x real time (~0.5 s a sweep): killed after two of its seven sweeps
        proc = _palpate(cache, "--rig", "sim", "--sim-model", "table", *NODULE, "--seed",
                        str(SEED), "--sim-pace", "0.05", "--log", str(log))
        try:
            deadline = time.monotonic() + 120.0
            while _sweeps_on_disk(log) < 2:
                assert proc.poll() is None, proc.communicate()[1].decode()[-2000:]
                assert time.monotonic() < deadline, "palpate did not log two sweeps in 120 s"
                time.sleep(0.02)
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(10)
        _, records, _ = read_log(log)
        n_logged = sum(r["type"] == "sweep" for r in records)
        assert not any(r["type"] == "result" for r in records)

        resumed = _palpate(cache, "--resume", "--log", str(log), "--json")
        try:
            out, err = resumed.communicate(timeout=180)
        finally:
            if resumed.poll() is None:
                resumed.kill()
                resumed.wait(10)
        full = reference.result()
    assert 2 <= n_logged < full.result["sweeps"], "the session must outlive the kill"
    assert resumed.returncode == 0, err.decode()[-2000:]
    res = json.loads(out)
    assert res["status"] == "completed"
    want = full.to_json()
    for k in ("detected", "p_nodule", "depth_mm", "max_p_depth", "x_mm", "y_mm", "sweeps",
              "p_depth"):
        assert res[k] == want[k], k
    # every sweep of the resumed log equals the uninterrupted one's observation
    _, a, _ = read_log(log)
    _, b, _ = read_log(tmp_path / "full")
    obs = [[r["observation"] for r in x if r["type"] == "sweep"] for x in (a, b)]
    assert obs[0] == obs[1]
    assert [r["type"] for r in a].count("resume") == 1
