"""``jaxpalp palpate`` on the SimRig and through ``jaxpalp rig-server``; ReplayRig."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from hw_reference import scipy_features

from hw.replay import ReplayRig
from hw.runlog import read_log
from hw.runner import run_session
from hw.simrig import SimRig
from jaxpalp import Controller
from jaxpalp.io import load_synthetic_tables

ROOT = Path(__file__).parent.parent


def test_replay_reruns_a_session_and_checks_another_policy(tmp_path):
    grid, tables, _ = load_synthetic_tables()
    ctrl = Controller(grid, tables["lateral"], tables["longitudinal"])
    first = run_session(
        SimRig(6.0, seed=2, model="table"),
        ctrl,
        tmp_path / "a",
        process=scipy_features,
        progress=False,
    )
    again = run_session(
        ReplayRig(tmp_path / "a"), ctrl, tmp_path / "b", process=scipy_features, progress=False
    )
    assert again.result == first.result and first.result["sweeps"] >= 2
    fixed = Controller(
        grid, tables["lateral"], tables["longitudinal"], rule="fixed", fixed_stiffness=0.94
    )
    with pytest.raises(ValueError, match="command.stiffness_nm_per_rad: expected .* as logged"):
        run_session(
            ReplayRig(tmp_path / "a"), fixed, tmp_path / "c", process=scipy_features, progress=False
        )
    loose = ReplayRig(tmp_path / "a", strict=False)
    run_session(loose, fixed, tmp_path / "d", process=scipy_features, progress=False)
    assert loose.divergences and "stiffness_nm_per_rad" in loose.divergences[0]


def test_palpate_sim_and_zmq_against_rig_server(tmp_path, capsys):
    """The same phantom and seed in process and through ``rig-server``: the same session.

    The server is the CLI's (``jaxpalp.cli.rig_server.make_server`` of the parsed
    options), served from a thread of this process so that it shares the simulated rig's
    compiled programs with the in-process session; ``python -m jaxpalp.cli rig-server``
    is started once as a subprocess to check the command itself announces its endpoint.
    """
    pytest.importorskip("jaxpalp.signal")
    from jaxpalp.cli import build_parser, main
    from jaxpalp.cli.rig_server import make_server

    proc = subprocess.Popen(
        [sys.executable, "-m", "jaxpalp.cli", "rig-server", "--sim-model", "table",
         "--endpoint", "tcp://127.0.0.1:*", "--idle-timeout", "30"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        line = proc.stdout.readline()
    finally:
        proc.terminate()
        proc.wait(10)
    assert line.startswith("jaxpalp rig-server: serving a table SimRig on tcp://127.0.0.1:"), \
        proc.stderr.read()

    phantom = ["--sim-model", "table", "--depth", "2", "--seed", "1"]
    assert main(["palpate", "--rig", "sim", *phantom, "--log", str(tmp_path / "sim")]) == 0
    _, records, _ = read_log(tmp_path / "sim")
    assert records[-1]["type"] == "result" and records[-1]["sweeps"] >= 1

    argv = ["rig-server", *phantom, "--endpoint", "tcp://127.0.0.1:*"]
    server, banner = make_server(build_parser(argv).parse_args(argv))
    assert banner == f"jaxpalp rig-server: serving a table SimRig on {server.endpoint}"
    capsys.readouterr()
    with server:
        rc = main(["palpate", "--rig", f"zmq:{server.endpoint}", "--sim-model", "table",
                   "--seed", "1", "--log", str(tmp_path / "zmq"), "--json"])
    out = capsys.readouterr()
    assert rc == 0, out.err[-3000:]
    doc = json.loads(out.out)
    for k in ("detected", "p_nodule", "depth_mm", "x_mm", "y_mm", "sweeps"):
        assert k in doc
    _, zrec, _ = read_log(tmp_path / "zmq")
    # the same phantom and seed over the wire and in process: the same session
    assert zrec[-1]["sweeps"] == records[-1]["sweeps"] == doc["sweeps"]
    assert zrec[-1]["p_nodule"] == records[-1]["p_nodule"] == doc["p_nodule"]


def test_palpate_rejects_a_bad_rig_spec(tmp_path, capsys):
    from jaxpalp.cli import main

    assert main(["palpate", "--rig", "serial:/dev/tty0", "--log", str(tmp_path / "x")]) == 2
    assert "--rig: expected sim, replay:PATH, zmq:ENDPOINT or ros2:NAMESPACE, got 'serial:" in \
        capsys.readouterr().err


@pytest.mark.parametrize("raised, rc, said", [
    (None, None, ""),
    ("rig", 1, "jaxpalp palpate: rig error: no answer (log kept in L)"),
    ("busy", 1, "jaxpalp palpate: L is open"),
    ("interrupt", 130, "interrupted; the rig was told to stop, log kept in L (--resume"),
])
def test_run_on_rig_says_why_closes_the_rig_and_stops_the_servers(raised, rc, said, capsys):
    from hw.errors import RigError
    from hw.runlog import RunLogBusy
    from jaxpalp.cli._rig import run_on_rig

    class Closing:
        closed = stopped = 0

        def close(self):
            Closing.closed += 1

        def stop(self):
            Closing.stopped += 1

    def job():
        if raised == "rig":
            raise RigError("no answer")
        if raised == "busy":
            raise RunLogBusy("L is open in another process")
        if raised == "interrupt":
            raise KeyboardInterrupt
        return "result"

    res, code = run_on_rig("palpate", "L", Closing(), job, (Closing(), None))
    assert (res, code) == (("result", None) if raised is None else (None, rc))
    assert said in capsys.readouterr().err
    assert (Closing.closed, Closing.stopped) == (1, 1)
