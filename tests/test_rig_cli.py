"""The rig link's deployment checks in the CLI: a non-loopback ``rig-server`` needs
CurveZMQ and a client allow-list (or ``--insecure``), key files are 0600, and
``palpate --resume`` makes limits stricter, never looser."""

from __future__ import annotations

import argparse
import json
import os

import pytest

from jaxpalp.cli import main
from jaxpalp.cli.rig_server import check_exposure, is_loopback


@pytest.mark.parametrize("endpoint,loopback", [
    ("tcp://127.0.0.1:5555", True), ("tcp://127.3.4.5:*", True), ("tcp://[::1]:5555", True),
    ("tcp://localhost:5555", True), ("ipc:///run/rig.sock", True), ("inproc://rig", True),
    ("tcp://0.0.0.0:5555", False), ("tcp://*:5555", False), ("tcp://192.168.1.20:5555", False),
    ("tcp://eth0:5555", False), ("tcp://rig.lab:5555", False), ("udp://127.0.0.1:1", False),
])
def test_is_loopback(endpoint, loopback):
    assert is_loopback(endpoint) is loopback


def test_non_loopback_needs_curve_and_an_allow_list_or_insecure(capsys):
    def args(**kw):
        base = {"endpoint": "tcp://0.0.0.0:5555", "curve_keyfile": None, "curve_clients": None,
                "insecure": False}
        return argparse.Namespace(**{**base, **kw})

    for kw in ({}, {"curve_keyfile": "k.json"}):
        with pytest.raises(ValueError, match="--endpoint: tcp://0.0.0.0:5555 is reachable from "
                                             "other hosts; expected --curve-keyfile and "
                                             "--curve-clients"):
            check_exposure(args(**kw))
    check_exposure(args(curve_keyfile="k.json", curve_clients="c.txt"))
    check_exposure(args(endpoint="tcp://127.0.0.1:5555"))
    assert capsys.readouterr().err == ""
    check_exposure(args(insecure=True))
    assert "WARNING: serving tcp://0.0.0.0:5555 without CurveZMQ" in capsys.readouterr().err
    assert main(["rig-server", "--endpoint", "tcp://*:5555"]) == 2
    assert "is reachable from other hosts" in capsys.readouterr().err


def test_key_files_must_be_owner_only(tmp_path, capsys):
    pytest.importorskip("zmq")
    key = tmp_path / "k.json"
    key.write_text(json.dumps({"public": "x" * 40, "secret": "y" * 40}))
    os.chmod(key, 0o644)
    argv = ["rig-server", "--curve-keyfile", str(key), "--idle-timeout", "0.01"]
    assert main(argv) == 2
    assert "--curve-keyfile: expected mode 0600 (owner only)" in capsys.readouterr().err
    created = tmp_path / "new.json"
    from jaxpalp.cli._rig import curve_keys

    public, _ = curve_keys(str(created))
    assert os.stat(created).st_mode & 0o777 == 0o600 and curve_keys(str(created))[0] == public


def test_palpate_resume_limits_stricter_never_looser(tmp_path, capsys):
    """A session logged as ``palpate`` logs it (its options in the header; features by
    the reference extractor), killed at its first append, then ``--resume``: the limits
    are refused before anything is replayed or moves."""
    from hw_reference import scipy_features

    from hw.faults import Crash, write_faults
    from hw.runner import run_session
    from hw.simrig import SimRig
    from jaxpalp import Controller
    from jaxpalp.cli.palpate import STORED_OPTIONS
    from jaxpalp.io import load_synthetic_tables

    grid, tables, _ = load_synthetic_tables()  # what --sim-model table composes
    options = dict.fromkeys(STORED_OPTIONS)
    options.update(rig="sim", depth=2.0, no_nodule=False, nodule_x=20.0, nodule_y=60.0, seed=3,
                   sim_model="table", sim_pace=0.0, rule="min_variance", timeout=5.0)
    log = tmp_path / "log"
    with write_faults(0, "after"), pytest.raises(Crash):
        run_session(SimRig(2.0, seed=3, model="table"), Controller(
            grid, tables["lateral"], tables["longitudinal"]), log, seed=3,
            process=scipy_features, progress=False, options=options)
    assert main(["palpate", "--resume", "--log", str(log), "--max-force", "20"]) == 2
    assert "safety.max_force_n: expected <= 15.0, got 20.0" in capsys.readouterr().err
    assert main(["palpate", "--resume", "--log", str(log), "--watchdog", "11"]) == 2
    assert "safety.watchdog_s: expected <= 10.0, got 11.0" in capsys.readouterr().err
