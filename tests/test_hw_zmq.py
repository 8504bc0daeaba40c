"""The ZeroMQ rig end to end on loopback: reference server, client, faults, the log."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
from hw_reference import scipy_features

from hw.errors import RigError, RigProtocolError, RigTimeout
from hw.rig import SweepCommand
from hw.runlog import read_log
from hw.runner import run_session
from hw.safety import SafetyAbort, SafetyLimits
from hw.simrig import SimRig
from hw.zmq.protocol import (
    WireError,
    decode,
    encode,
    recording_from_payload,
    recording_payload,
)

zmq = pytest.importorskip("zmq", reason="pyzmq (the 'rig' extra) is not installed")
from hw.zmq import RigServer, ZmqRig  # noqa: E402 - needs pyzmq

LOOPBACK = "tcp://127.0.0.1:*"


def test_session_over_loopback_matches_the_direct_rig(ctrl, server, tmp_path):
    srv = server(SimRig(2.0, (20.0, 60.0), seed=7, model="table"))
    with ZmqRig(srv.endpoint, timeout_s=5.0) as rig:
        assert rig.remote["kind"] == "sim" and rig.heartbeat() < 5.0
        net = run_session(rig, ctrl, tmp_path / "net", process=scipy_features, progress=False)
        assert rig.status().sweeps == net.result["sweeps"]
    direct = run_session(SimRig(2.0, (20.0, 60.0), seed=7, model="table"), ctrl,
                         tmp_path / "direct", process=scipy_features, progress=False)
    assert net.status == "completed" and net.result == direct.result
    _, records, _ = read_log(tmp_path / "net")
    assert records[0]["type"] == "sweep" and records[-1]["type"] == "result"


def test_recording_survives_the_wire_exactly():
    rig = SimRig(4.0, seed=1, model="table")
    rig.set_stiffness(0.68)
    rec = rig.sweep(SweepCommand(0, "lateral", 0.68, (31.9, 0.0), 120.0, 30.0, 25.0))
    meta, arrays = recording_payload(rec)
    header, back = decode(encode("sweep_data", 3, arrays, recording=meta))
    assert recording_from_payload(header["recording"], back) == rec


def test_wire_rejects_garbage_and_other_versions():
    with pytest.raises(WireError, match="header: expected a UTF-8 JSON object"):
        decode([b"\xff\x00garbage"])
    bad = json.loads(encode("status", 1)[0])
    bad["version"] = 2
    with pytest.raises(WireError, match="header.version: expected 1, got 2"):
        decode([json.dumps(bad).encode()])
    frames = encode("sweep_data", 1, {"force": np.zeros(4)})
    with pytest.raises(WireError, match=r"arrays\['force'\]: expected 32 bytes"):
        decode([frames[0], frames[1][:-8]])
    with pytest.raises(WireError, match="expected 1 array frames"):
        decode(frames[:1])


def _fake_server(behaviour, stop, stops=None):
    """A ROUTER that answers hello, heartbeats and stop properly (the reasons of the stops
    it gets go to ``stops``), then misbehaves on the next request."""
    stops = [] if stops is None else stops
    ctx = zmq.Context.instance()
    sock = ctx.socket(zmq.ROUTER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.bind(LOOPBACK)
    endpoint = sock.getsockopt_string(zmq.LAST_ENDPOINT)

    def run():
        beating = None  # (peer, id) of a sweep the "beat_forever" rig never ends
        try:
            while not stop.is_set():
                if not sock.poll(20):
                    if beating is not None:
                        sock.send_multipart([beating[0], *encode("heartbeat", beating[1])])
                    continue
                peer, *frames = sock.recv_multipart()
                h, _ = decode(frames)
                if h["type"] == "hello":
                    sock.send_multipart([peer, *encode("welcome", h["id"], rig={"kind": "fake"})])
                elif h["type"] == "heartbeat" and behaviour != "silent":
                    sock.send_multipart([peer, *encode("heartbeat", h["id"])])
                elif h["type"] == "stop":
                    stops.append(h.get("reason"))
                    sock.send_multipart([peer, *encode("stopped", h["id"], sweeping=None)])
                elif h["type"] in ("set_stiffness", "find_zero"):
                    reply = ("ack", {"stiffness_nm_per_rad": 0.68}) if h["type"] == \
                        "set_stiffness" else ("zero", {"zero_mm": 0.0})
                    sock.send_multipart([peer, *encode(reply[0], h["id"], **reply[1])])
                elif behaviour == "garbage":
                    sock.send_multipart([peer, b"\x00\x01not json"])
                elif behaviour == "version":
                    v2 = json.loads(encode("sweep_data", h["id"])[0])
                    v2["version"] = 2
                    sock.send_multipart([peer, json.dumps(v2).encode()])
                elif behaviour == "ack_then_vanish":
                    sock.send_multipart([peer, *encode("ack", h["id"], expected_s=4.0)])
                elif behaviour == "beat_forever":
                    sock.send_multipart([peer, *encode("ack", h["id"], expected_s=0.2)])
                    beating = (peer, h["id"])
                # "silent": never answers
        finally:
            sock.close(0)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return endpoint, t


@pytest.mark.parametrize("behaviour,error,match", [
    ("garbage", RigProtocolError, "header: expected a UTF-8 JSON object"),
    ("version", RigProtocolError, "header.version: expected 1, got 2"),
    ("silent", RigTimeout, "no reply to 'sweep' within 0.3 s"),
    ("ack_then_vanish", RigTimeout, "stopped answering"),
])
def test_faulty_rig_gives_a_clear_error_and_an_intact_log(ctrl, tmp_path, behaviour, error,
                                                          match):
    stop = threading.Event()
    endpoint, thread = _fake_server(behaviour, stop)
    try:
        with ZmqRig(endpoint, timeout_s=0.3, retries=1) as rig:
            with pytest.raises(error, match=match):
                run_session(rig, ctrl, tmp_path / "log", process=scipy_features,
                            progress=False)
    finally:
        stop.set()
        thread.join(5)
    _, records, good = read_log(tmp_path / "log")  # parses without a warning
    assert [r["type"] for r in records] == ["abort"]
    assert records[0]["cause"] == ("rig_timeout" if error is RigTimeout else "rig_protocol")
    assert good == (tmp_path / "log" / "records.jsonl").stat().st_size


def test_watchdog_aborts_a_sweep_that_beats_but_never_ends(ctrl, tmp_path):
    """Heartbeats alone do not keep a sweep alive past expected_s + watchdog_s."""
    stop, stops = threading.Event(), []
    endpoint, thread = _fake_server("beat_forever", stop, stops)
    try:
        with ZmqRig(endpoint, timeout_s=0.3, retries=1, watchdog_s=0.4) as rig:
            t0 = time.monotonic()
            res = run_session(rig, ctrl, tmp_path / "log", process=scipy_features,
                              progress=False)
            waited = time.monotonic() - t0
    finally:
        stop.set()
        thread.join(5)
    assert res.status == "aborted" and res.abort["cause"] == "watchdog"
    assert "0.2 s + watchdog 0.4 s" in res.abort["detail"]
    assert stops and stops[0].startswith("watchdog")  # the client told the rig to stop
    assert 0.6 <= waited < 5.0  # 0.2 + 0.4 s after the ack, not the heartbeats' "for ever"
    _, records, _ = read_log(tmp_path / "log")
    assert [r["type"] for r in records] == ["abort", "result"]
    assert records[0]["cause"] == "watchdog" and records[1]["status"] == "aborted"


def test_curve_server_admits_only_listed_client_keys(server):
    public, secret = zmq.curve_keypair()
    admitted, other = zmq.curve_keypair(), zmq.curve_keypair()
    srv = server(SimRig(None, model="table"), curve_secret_key=secret, curve_public_key=public,
                 curve_allowed_clients=[admitted[0].decode()])
    with ZmqRig(srv.endpoint, timeout_s=5.0, curve_server_key=public,
                curve_keypair=admitted) as rig:
        assert rig.find_zero(10.0, 10.0) == 0.0
    t0 = time.monotonic()
    with pytest.raises(RigTimeout, match="3 attempts"):  # refused handshake: no answer
        ZmqRig(srv.endpoint, timeout_s=0.3, retries=2, curve_server_key=public,
               curve_keypair=other)
    # the retries must not block in send once the refused pipe is gone
    assert time.monotonic() - t0 < 3.0


@pytest.mark.parametrize("kw,match", [
    ({"curve_allowed_clients": [b"x" * 40]}, "expected a CurveZMQ server"),
    ({"curve": True, "curve_allowed_clients": [b"short"]}, "40 Z85 characters"),
    ({"curve": True, "curve_allowed_clients": ["~" * 40]}, "is not Z85 text"),
])
def test_curve_allowed_clients_bad_input(kw, match):
    kw = dict(kw)
    if kw.pop("curve", False):
        public, secret = zmq.curve_keypair()
        kw.update(curve_secret_key=secret, curve_public_key=public)
    with pytest.raises(ValueError, match=match):
        RigServer(SimRig(None, model="table"), LOOPBACK, **kw)


def test_rig_server_cli_refuses_client_keys_without_curve(tmp_path, capsys):
    from jaxpalp.cli import main

    keys = tmp_path / "clients.txt"
    keys.write_text("# nobody\n")
    assert main(["rig-server", "--curve-clients", str(keys)]) == 2
    assert "--curve-clients: expected --curve-keyfile too" in capsys.readouterr().err
    assert main(["rig-server", "--curve-keyfile", str(tmp_path / "k.json"),
                 "--curve-clients", str(keys)]) == 2
    assert "expected at least one Z85 public key" in capsys.readouterr().err


@pytest.mark.parametrize("ack", [{}, {"expected_s": None}, {"expected_s": -1.0},
                                 {"expected_s": True}, {"expected_s": 7.5}])
def test_watchdog_deadline_from_the_ack_or_the_sweeping_period(ack):
    """Without a usable expected_s the watchdog counts from the command's sweeping period
    (120 mm at 30 mm/s: 4 s)."""
    cmd = SweepCommand(0, "lateral", 0.7, (0.0, 0.0), 120.0, 30.0, 25.0)
    want = 7.5 if ack.get("expected_s") == 7.5 else 4.0
    assert ZmqRig._expected_s(ack, {"command": cmd.to_dict()}) == want


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), "10"])
def test_zmq_rig_rejects_a_bad_watchdog(bad):
    with pytest.raises(ValueError, match="watchdog_s: expected a finite number > 0 s or None"):
        ZmqRig("tcp://127.0.0.1:1", watchdog_s=bad)


def test_server_reports_bad_requests_and_safety_aborts(server):
    srv = server(SimRig(2.0, safety=SafetyLimits(max_force_n=3.0), model="table"))
    with ZmqRig(srv.endpoint, timeout_s=5.0) as rig:
        with pytest.raises(RigError, match=r"stiffness_nm_per_rad: expected a value in \[0.65"):
            rig.set_stiffness(2.0)
        rig.set_stiffness(0.68)
        with pytest.raises(SafetyAbort, match="force: expected <= 3.0 N") as e:
            rig.sweep(SweepCommand(0, "lateral", 0.68, (31.9, 0.0), 120.0, 30.0, 25.0))
        assert e.value.cause == "force_limit" and e.value.recording is not None
        assert rig.status().last_abort == "force_limit"


def test_curve_encrypted_link(server):
    public, secret = zmq.curve_keypair()
    srv = server(SimRig(None, model="table"), curve_secret_key=secret, curve_public_key=public)
    with ZmqRig(srv.endpoint, timeout_s=5.0, curve_server_key=public) as rig:
        assert rig.find_zero(10.0, 10.0) == 0.0
    with pytest.raises(RigTimeout):  # a client without the key gets no answer
        ZmqRig(srv.endpoint, timeout_s=0.3, retries=0)
