"""The rig link under faults and hostile peers, on loopback: a server that survives any
message, a client that turns any reply into a RigError, limits on the rig's side, stop,
and a cache that belongs to its session."""

from __future__ import annotations

import dataclasses
import json
import threading
import time

import numpy as np
import pytest
from hw_reference import scipy_features

from hw.errors import RigError, RigProtocolError, RigTimeout
from hw.faults import hostile_messages
from hw.rig import SweepCommand
from hw.runlog import read_log
from hw.runner import run_session
from hw.safety import SafetyAbort, SafetyLimits
from hw.simrig import SimRig
from hw.zmq.protocol import MAX_FRAME_BYTES, WireError, decode, encode, parse_header

zmq = pytest.importorskip("zmq", reason="pyzmq (the 'rig' extra) is not installed")
from hw.zmq import ZmqRig  # noqa: E402 - needs pyzmq
from hw.zmq import client as zmq_client  # noqa: E402

LOOPBACK = "tcp://127.0.0.1:*"
#: Fault-injection size: the figure docs/rig.md quotes.
N_HOSTILE = 3000
LATERAL = SweepCommand(0, "lateral", 0.68, (31.9, 0.0), 120.0, 30.0, 25.0)


def _dealer(endpoint):
    sock = zmq.Context.instance().socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(endpoint)
    return sock


def _recv(sock, timeout_s=2.0):
    assert sock.poll(int(timeout_s * 1000)), "no reply"
    return decode(sock.recv_multipart())


def test_decoder_bounds_name_what_is_wrong():
    ok = json.loads(encode("status", 1)[0])
    cases = [
        (b"[" * 10_000, "nested at most 16 deep"),
        (json.dumps({**ok, "id": 10**30}).encode(), "integers of at most 20 digits"),
        (b'{"schema": "jaxpalp.rig", "version": 1, "id": 1, "type": "status", "v": NaN}',
         "expected finite numbers, got NaN"),
        (b'{"schema": "jaxpalp.rig", "version": 1, "id": 1, "type": "status", "v": 1e999}',
         "expected finite numbers"),
        (json.dumps({**ok, "id": True}).encode(), "header.id: expected an int64"),
        (json.dumps({**ok, "version": True}).encode(), "header.version: expected 1"),
    ]
    for raw, match in cases:
        with pytest.raises(WireError, match=match):
            decode([raw])
    spec = {"name": "force", "dtype": "<f8", "shape": [2**32, 2**32]}
    with pytest.raises(WireError, match=r"arrays\['force'\].shape: expected at most"):
        decode([json.dumps({**ok, "arrays": [spec]}).encode(), b""])
    spec = {"name": "force", "dtype": "<f8", "shape": [1] * 9}
    with pytest.raises(WireError, match="at most 8 integers"):
        decode([json.dumps({**ok, "arrays": [spec]}).encode(), b"\0" * 8])
    spec = {"name": ["force"], "dtype": "<f8", "shape": [1]}
    with pytest.raises(WireError, match="header.arrays.name: expected a string"):
        decode([json.dumps({**ok, "arrays": [spec]}).encode(), b"\0" * 8])
    with pytest.raises(WireError, match="at most 33 frames"):
        decode([b"{}"] * 40)
    assert parse_header(encode("status", 7)[0])["id"] == 7


def test_server_survives_thousands_of_hostile_messages(server):
    """N seeded malformed / random / truncated / hostile messages, each answered once by
    an error (or an abort: a command outside the limits), then one frame over
    ZMQ_MAXMSGSIZE, then a well-formed session on the same server."""
    srv = server(SimRig(2.0, (20.0, 60.0), seed=7, model="table"))
    fuzz = _dealer(srv.endpoint)
    fuzz.send_multipart(encode("hello", 0, client="fuzz"))
    assert _recv(fuzz)[0]["type"] == "welcome"
    replies = {}
    try:
        for frames in hostile_messages(seed=16, n=N_HOSTILE):
            fuzz.send_multipart(frames)
            header, _ = _recv(fuzz)
            replies[header["type"]] = replies.get(header["type"], 0) + 1
            assert not fuzz.poll(0), "one message, more than one reply"
        big = _dealer(srv.endpoint)
        big.send_multipart([b"\0" * (MAX_FRAME_BYTES + 1)])  # libzmq drops this peer
        big.close(0)
    finally:
        fuzz.close(0)
    assert sum(replies.values()) == N_HOSTILE
    assert set(replies) <= {"error", "abort", "welcome", "status", "heartbeat", "stopped"}
    assert replies["error"] > 0.8 * N_HOSTILE and replies.get("abort", 0) > 0
    assert srv._thread.is_alive() and srv.faults == 0, srv.last_fault
    with ZmqRig(srv.endpoint, timeout_s=5.0) as rig:  # a well-formed session, afterwards
        assert rig.set_stiffness(0.68) == 0.68 and rig.find_zero(31.9, 0.0) == 0.0
        rec = rig.sweep(LATERAL)
    direct = SimRig(2.0, (20.0, 60.0), seed=7, model="table")
    direct.set_stiffness(0.68)
    assert rec == direct.sweep(LATERAL) and srv.faults == 0


def _hostile_server(stop, seed):
    """A ROUTER that answers hello, then every request with the next hostile message
    (its id, when it has one, set to the request's)."""
    messages = hostile_messages(seed=seed, n=10**6)

    def answer(sock, peer, h):
        reply = list(next(messages))
        try:
            doc = parse_header(reply[0])
            if "id" in doc:
                reply[0] = json.dumps({**doc, "id": h["id"]}).encode()
        except WireError:
            pass
        sock.send_multipart([peer, *reply])

    endpoint, t, _ = _rig_server_fake(stop, answer, own=("hello",))
    return endpoint, t


def test_client_turns_any_reply_into_a_rig_error():
    stop = threading.Event()
    endpoint, thread = _hostile_server(stop, seed=61)
    calls = [lambda r: r.status(), lambda r: r.find_zero(1.0, 2.0),
             lambda r: r.set_stiffness(0.7), lambda r: r.heartbeat(),
             lambda r: r.sweep(LATERAL)]
    raised = {}
    try:
        with ZmqRig(endpoint, timeout_s=0.2, retries=0) as rig:
            for i in range(300):
                try:
                    calls[i % len(calls)](rig)
                except RigError as e:  # RigTimeout, RigProtocolError, SafetyAbort too
                    raised[type(e).__name__] = raised.get(type(e).__name__, 0) + 1
                else:
                    raised["answered"] = raised.get("answered", 0) + 1
    finally:
        stop.set()
        thread.join(5)
    assert raised.get("RigProtocolError", 0) > 200, raised
    assert raised.get("answered", 0) == 0, raised


def _rig_server_fake(stop, answer, own=("hello", "heartbeat", "stop")):
    """A ROUTER answering the request types in ``own`` (of hello / heartbeat / stop) itself
    and every other request with ``answer(sock, peer, header)``; returns (endpoint, thread,
    stop reasons)."""
    sock = zmq.Context.instance().socket(zmq.ROUTER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.bind(LOOPBACK)
    endpoint, stops = sock.getsockopt_string(zmq.LAST_ENDPOINT), []

    def run():
        try:
            while not stop.is_set():
                if not sock.poll(20):
                    continue
                peer, *frames = sock.recv_multipart()
                h, _ = decode(frames)
                if h["type"] not in own:
                    answer(sock, peer, h)
                elif h["type"] == "hello":
                    sock.send_multipart([peer, *encode("welcome", h["id"], rig={})])
                elif h["type"] == "heartbeat":
                    sock.send_multipart([peer, *encode("heartbeat", h["id"])])
                else:  # stop
                    stops.append(h["reason"])
                    sock.send_multipart([peer, *encode("stopped", h["id"], sweeping=None)])
        finally:
            sock.close(0)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return endpoint, t, stops


def test_rig_that_answers_twice_or_lies_about_expected_s(monkeypatch):
    stop = threading.Event()
    count = {"n": 0}

    def answer(sock, peer, h):
        count["n"] += 1
        if h["type"] == "status":  # answers every status twice, the second one stale
            st = {"state": "idle", "healthy": True, "sweeps": count["n"]}
            for _ in range(2):
                sock.send_multipart([peer, *encode("status", h["id"], status=st)])
        elif h["type"] == "sweep":  # claims 1e9 s, and never ends
            sock.send_multipart([peer, *encode("ack", h["id"], expected_s=1e9)])

    endpoint, thread, stops = _rig_server_fake(stop, answer)
    monkeypatch.setattr(zmq_client, "MAX_SWEEP_OVERHEAD_S", 0.1)
    short = SweepCommand(0, "lateral", 0.7, (0.0, 0.0), 10.0, 100.0, 25.0)  # 0.1 s
    try:
        with ZmqRig(endpoint, timeout_s=2.0, retries=0, watchdog_s=0.2) as rig:
            assert [rig.status().sweeps for _ in range(3)] == [1, 2, 3]  # stale ones ignored
            # the 1e9 s claim is capped at the 0.1 s sweeping period + 0.1 s overhead
            with pytest.raises(SafetyAbort, match="within its announced 0.2 s") as e:
                rig.sweep(short)
            assert e.value.cause == "watchdog"
    finally:
        stop.set()
        thread.join(5)
    assert stops and stops[0].startswith("watchdog")


class _LyingRig(SimRig):
    """A SimRig that lies in one way: ``lie`` names how."""

    def __init__(self, lie, **kw):
        super().__init__(2.0, (20.0, 60.0), seed=3, model="table", **kw)
        self.lie = lie
        self.stops = 0

    def set_stiffness(self, k):
        got = super().set_stiffness(k)
        return 0.9 if self.lie == "stiffness" else got

    def sweep(self, command):
        rec = super().sweep(command)
        if self.lie == "nan_force":
            force = np.array(rec.force)
            force[len(force) // 2] = np.nan
            rec = dataclasses.replace(rec, force=force)
        elif self.lie == "direction":
            other = "longitudinal" if command.direction == "lateral" else "lateral"
            rec = dataclasses.replace(rec, direction=other)
        elif self.lie == "stream":
            rec = dataclasses.replace(rec, y=np.asarray(rec.y) + 40.0)
        return rec

    def stop(self):
        self.stops += 1
        super().stop()


@pytest.mark.parametrize("lie,error,match", [
    ("stiffness", RigProtocolError, "set_stiffness: expected the rig to set 0.68"),
    ("direction", RigProtocolError, "recording.direction of sweep 0: expected 'lateral'"),
    ("stream", RigProtocolError, r"recording.y of sweep 0: expected within"),
    ("nan_force", None, "NaN sample"),
])
def test_runner_checks_what_the_rig_returns(ctrl, tmp_path, lie, error, match):
    rig = _LyingRig(lie)
    if error is not None:
        with pytest.raises(error, match=match):
            run_session(rig, ctrl, tmp_path / "log", process=scipy_features, progress=False)
        _, records, _ = read_log(tmp_path / "log")
        assert [r["type"] for r in records] == ["abort"]
        assert records[0]["cause"] == "rig_protocol" and match.split(":")[0] in \
            records[0]["detail"]
        return
    res = run_session(rig, ctrl, tmp_path / "log", process=scipy_features, progress=False)
    assert res.status == "aborted" and res.abort["cause"] == "force_limit"
    assert match in res.abort["detail"] and rig.stops == 1  # the runner asked it to stop


def test_nan_force_is_refused_on_the_rig_side_too(server):
    srv = server(_LyingRig("nan_force"))
    with ZmqRig(srv.endpoint, timeout_s=5.0) as rig:
        rig.set_stiffness(0.68)
        with pytest.raises(SafetyAbort, match="NaN sample.*checked by the server") as e:
            rig.sweep(LATERAL)
    assert e.value.cause == "force_limit" and e.value.recording is not None


def test_limits_apply_on_the_rig_side_stricter_of_both(server):
    srv = server(SimRig(2.0, model="table"),
                 safety=SafetyLimits(x_range_mm=(-10.0, 100.0), max_force_n=12.0))
    with ZmqRig(srv.endpoint, timeout_s=5.0, safety=SafetyLimits(max_force_n=3.0)) as rig:
        assert rig.limits.max_force_n == 3.0 and rig.limits.x_range_mm == (-10.0, 100.0)
        with pytest.raises(SafetyAbort, match=r"find_zero x: expected within \[-10.0, 100.0\]"):
            rig.find_zero(150.0, 0.0)
        with pytest.raises(SafetyAbort, match="stiffness_nm_per_rad: expected a value in"):
            rig.set_stiffness(0.2)
        rig.set_stiffness(0.68)
        far = SweepCommand(0, "lateral", 0.68, (150.0, 0.0), 120.0, 30.0, 25.0)
        with pytest.raises(SafetyAbort, match="start x: expected within") as e:
            rig.sweep(far)  # inside the client's default workspace, outside the rig's
        assert e.value.cause == "workspace"
        with pytest.raises(SafetyAbort, match="force: expected <= 3.0 N") as e:
            rig.sweep(LATERAL)  # the rig's own limit is 15 N: the client's applies
    with ZmqRig(srv.endpoint, timeout_s=5.0, safety=SafetyLimits(max_force_n=50.0)) as rig:
        assert rig.limits.max_force_n == 12.0  # a client cannot loosen the rig's limits
    with pytest.raises(RigError, match="hello.limits: SafetyLimits.x_range_mm: .* do not overlap"):
        ZmqRig(srv.endpoint, timeout_s=5.0, safety=SafetyLimits(x_range_mm=(120.0, 150.0)))


def test_stop_motion_refusal_and_no_takeover_during_a_sweep(server):
    """Client A sweeps (paced); client B can neither move the probe nor take the sweep's
    reply over, but its stop aborts A's sweep, which retracts."""
    sim = SimRig(2.0, model="table", pace=0.5)  # a ~10 s sweep takes ~5 s of wall time
    srv = server(sim)
    out = {}
    with ZmqRig(srv.endpoint, timeout_s=5.0) as a, ZmqRig(srv.endpoint, timeout_s=5.0) as b:
        a.set_stiffness(0.68)

        def sweep():
            try:
                a.sweep(LATERAL)
            except SafetyAbort as e:
                out["abort"] = e

        t = threading.Thread(target=sweep)
        t.start()
        while sim.status().state != "sweeping":
            time.sleep(0.01)
        with pytest.raises(RigError, match="busy with sweep 0; expected find_zero between"):
            b.find_zero(0.0, 0.0)
        with pytest.raises(RigError, match="busy with sweep 0; expected set_stiffness"):
            b.set_stiffness(0.7)
        with pytest.raises(RigError, match="expected a hello first|busy with sweep 0"):
            b.sweep(LATERAL)
        b.stop()
        t.join(5)
    assert out["abort"].cause == "stop" and "stopped on request after" in out["abort"].detail
    assert sim.status().state == "aborted" and sim.status().last_abort == "stop"


def test_server_stops_a_sweep_whose_client_falls_silent(server):
    sim = SimRig(2.0, model="table", pace=0.5)
    srv = server(sim, safety=SafetyLimits(watchdog_s=0.3))
    sock = _dealer(srv.endpoint)
    try:
        for i, (kind, fields) in enumerate([("hello", {}), ("set_stiffness",
                                            {"stiffness_nm_per_rad": 0.68})]):
            sock.send_multipart(encode(kind, i, **fields))
            _recv(sock)
        sock.send_multipart(encode("sweep", 9, command=LATERAL.to_dict()))
        kinds = []
        while not kinds or kinds[-1] in ("ack", "heartbeat"):  # and this client says nothing
            header, _ = _recv(sock, 5.0)
            kinds.append(header["type"])
    finally:
        sock.close(0)
    assert kinds[0] == "ack" and kinds[-1] == "abort" and header["cause"] == "stop"
    assert "its client sent nothing for 0.3 s" in header["detail"]
    assert sim.status().last_abort == "stop"


def test_cache_belongs_to_its_session(server):
    sim = SimRig(2.0, model="table")
    srv = server(sim)
    with ZmqRig(srv.endpoint, timeout_s=5.0) as rig:
        rig.set_stiffness(0.68)
        first = rig.sweep(LATERAL.__class__(**{**LATERAL.to_dict(), "start_mm": (40.0, 0.0)}))
        again = rig.sweep(LATERAL.__class__(**{**LATERAL.to_dict(), "start_mm": (40.0, 0.0)}))
        assert again == first and sim.status().sweeps == 1  # a retry: from the cache
        with pytest.raises(RigError, match="sequence: 0 was already swept in this session"):
            rig.sweep(LATERAL)
    with ZmqRig(srv.endpoint, timeout_s=5.0) as rig:  # a new session sweeps again
        rig.set_stiffness(0.68)
        rig.sweep(LATERAL)
        assert sim.status().sweeps == 2
    sock = _dealer(srv.endpoint)  # no hello, no session: no sweep, no cached reply
    try:
        sock.send_multipart(encode("sweep", 1, command=LATERAL.to_dict()))
        header, _ = _recv(sock)
    finally:
        sock.close(0)
    assert header["type"] == "error" and "expected a hello first" in header["message"]


def test_rig_timeout_during_a_sweep_sends_stop():
    stop = threading.Event()

    def answer(sock, peer, h):
        if h["type"] == "sweep":
            sock.send_multipart([peer, *encode("ack", h["id"], expected_s=4.0)])
        # then nothing: no heartbeat for the sweep's id

    endpoint, thread, stops = _rig_server_fake(stop, answer)
    try:
        with ZmqRig(endpoint, timeout_s=0.2, retries=0) as rig:
            with pytest.raises(RigTimeout):
                rig.sweep(LATERAL)
    finally:
        stop.set()
        thread.join(5)
    assert stops == ["reply timeout during the sweep"]


class _CtrlCSocket:
    """A client socket whose next poll raises KeyboardInterrupt once ``armed`` is set (a
    Ctrl-C that lands while the client waits for a sweep)."""

    def __init__(self, sock, armed):
        self._sock, self._armed = sock, armed

    def poll(self, *a, **kw):
        if self._armed.is_set():
            self._armed.clear()
            raise KeyboardInterrupt
        return self._sock.poll(*a, **kw)

    def __getattr__(self, name):
        return getattr(self._sock, name)


def test_ctrl_c_during_a_sweep_sends_stop_and_is_logged(ctrl, tmp_path):
    stop, armed = threading.Event(), threading.Event()

    def answer(sock, peer, h):
        if h["type"] == "sweep":  # acks and never ends; Ctrl-C while the client waits
            sock.send_multipart([peer, *encode("ack", h["id"], expected_s=60.0)])
            armed.set()
        elif h["type"] == "set_stiffness":
            sock.send_multipart([peer, *encode("ack", h["id"], stiffness_nm_per_rad=h[
                "stiffness_nm_per_rad"])])
        elif h["type"] == "find_zero":
            sock.send_multipart([peer, *encode("zero", h["id"], zero_mm=0.0)])

    endpoint, thread, stops = _rig_server_fake(stop, answer)
    try:
        with ZmqRig(endpoint, timeout_s=5.0, retries=0) as rig:
            rig._sock = _CtrlCSocket(rig._sock, armed)
            with pytest.raises(KeyboardInterrupt):
                run_session(rig, ctrl, tmp_path / "log", process=scipy_features,
                            progress=False)
    finally:
        stop.set()
        thread.join(5)
    assert stops[0] == "interrupted (Ctrl-C)"
    _, records, _ = read_log(tmp_path / "log")
    assert [(r["type"], r["cause"]) for r in records] == [("abort", "interrupted")]
