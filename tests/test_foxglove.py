"""The live Foxglove server (``hw.foxglove``, ``--foxglove``): a WebSocket client written
here from the Foxglove protocol (subprotocol ``foxglove.sdk.v1``: ``serverInfo`` and
``advertise`` as JSON text, ``subscribe``, binary ``messageData`` frames: opcode 1, uint32
subscription id, uint64 log time, payload) connects, subscribes to every channel while a
simulated session (SimRig, table model, 30 mm lateral and 12 mm longitudinal sweeps) writes
its log, and decodes messages equal to the run log; a client of a finished log gets its
history; binding beyond loopback is refused.
"""

from __future__ import annotations

import json
import struct
import threading
import time

import numpy as np
import pytest
from hw_reference import scipy_features

from hw.runlog import load_recording, read_log
from jaxpalp.cli import main

pytest.importorskip("foxglove", reason="the foxglove extra is not installed")
ws_client = pytest.importorskip("websockets.sync.client", reason="websockets is not installed")

SUBPROTOCOL = "foxglove.sdk.v1"


class Client:
    """A Foxglove WebSocket protocol client: every channel subscribed, messages decoded."""

    def __init__(self, url: str):
        self.ws = ws_client.connect(url, subprotocols=[SUBPROTOCOL], open_timeout=10).__enter__()
        assert self.ws.subprotocol == SUBPROTOCOL
        self.info, self.channels = None, {}
        while self.info is None or not self.channels:
            op = json.loads(self.ws.recv(timeout=10))
            if op["op"] == "serverInfo":
                self.info = op
            elif op["op"] == "advertise":
                self.channels.update({c["id"]: c for c in op["channels"]})
        self.subs = {i + 1: c for i, c in enumerate(self.channels.values())}
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": s, "channelId": c["id"]} for s, c in self.subs.items()]}))
        self.messages: list[tuple[str, int, dict]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._recv, daemon=True)
        self._thread.start()

    def _recv(self):
        while not self._stop.is_set():
            try:
                frame = self.ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            except Exception:  # noqa: BLE001 - the server closed
                return
            if isinstance(frame, bytes):
                assert frame[0] == 1  # messageData
                sub, t = struct.unpack_from("<IQ", frame, 1)
                c = self.subs[sub]
                assert c["encoding"] == "json"
                self.messages.append((c["topic"], t, json.loads(frame[13:])))

    def topic(self, name):
        return [m for t, _, m in self.messages if t == name]

    def wait_quiet(self, quiet_s=1.0, limit_s=60):
        t0, n = time.time(), -1
        while time.time() - t0 < limit_s:
            if len(self.messages) == n:
                return
            n = len(self.messages)
            time.sleep(quiet_s)

    def close(self):
        self._stop.set()
        self._thread.join()
        self.ws.close()


def published(log, until=lambda client: client.topic("/jaxpalp/result"), **kw):
    """A client's messages from a server started on a finished log (``kw``: the server's
    options), once the history is in: ``until(client)`` holds (default: the result record
    came), then half a second passes without a message."""
    from hw.foxglove import FoxgloveServer

    server = FoxgloveServer(log, port=0, **kw).start()
    try:
        time.sleep(0.2)
        client = Client(server.url)
        deadline = time.time() + 120  # a survey's first map compiles its belief update
        while not until(client) and time.time() < deadline:
            time.sleep(0.1)
        client.wait_quiet(0.5)
        client.close()
    finally:
        server.stop()
    assert server.errors == []
    return client


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """A session run while the server follows its log, and the client's messages."""
    from hw.exploration import ExplorationPlan
    from hw.foxglove import FoxgloveServer
    from hw.runner import run_session
    from hw.simrig import SimRig
    from jaxpalp import Controller
    from jaxpalp.io import load_synthetic_tables

    log = tmp_path_factory.mktemp("fox") / "session"
    server = FoxgloveServer(log, port=0, wait=True).start()
    client = Client(server.url)
    time.sleep(0.3)  # the subscriptions' republish of the (empty) log is done
    grid, tables, _ = load_synthetic_tables()
    ctrl = Controller(grid, tables["lateral"], tables["longitudinal"])
    res = run_session(SimRig(4.0, (20.0, 15.0), seed=0, model="table"), ctrl, log,
                      process=scipy_features, progress=False, seed=0,
                      plan=ExplorationPlan(lateral_length_mm=30.0, longitudinal_length_mm=12.0))
    # the follower publishes what the session appended: its last records reach the client
    # before the server is stopped (a stop's own last publish has only STOP_GRACE_S to go)
    deadline = time.time() + 60
    while not client.topic("/jaxpalp/result") and time.time() < deadline:
        time.sleep(0.05)
    client.wait_quiet(0.5)
    server.stop()
    client.close()
    assert res.status == "completed"
    assert server.errors == []
    return log, client, server


def test_advertised_channels(live):
    _, client, _ = live
    from hw.foxglove import TOPICS

    assert {c["topic"]: c["schemaName"] for c in client.channels.values()} == TOPICS
    assert {c["encoding"] for c in client.channels.values()} == {"json"}


def test_messages_equal_the_run_log(live):
    log, client, _ = live
    header, records, _ = read_log(log)
    assert client.topic("/jaxpalp/session") == [header]
    for kind in ("sweep", "result"):
        assert client.topic(f"/jaxpalp/{kind}") == [r for r in records if r["type"] == kind]
    beliefs = [r for r in records if r["type"] == "belief"]
    got = client.topic("/jaxpalp/belief")
    assert [{k: v for k, v in m.items() if k not in ("depths_mm", "depth_mm", "interval_mm")}
            for m in got] == beliefs
    depths = np.asarray(header["controller"]["depths_mm"])
    for m, r in zip(got, beliefs, strict=True):
        p = np.asarray(r["p_depth"])
        assert m["depth_mm"] == pytest.approx(float(np.sum(p * depths) / np.sum(p)), rel=1e-9)
        cdf = np.cumsum(p) / np.sum(p)
        lo, hi = m["interval_mm"]
        assert depths[0] <= lo <= hi <= depths[-1]
        # the central 90 %: at most 5 % of the mass on either side (grid resolution)
        assert np.interp(lo, depths, cdf) <= 0.05 + p.max()
        assert np.interp(hi, depths, cdf) >= 0.95 - p.max()
    sweeps = [r for r in records if r["type"] == "sweep"]
    # each message at its record's time
    times = {json.dumps(m, sort_keys=True): t for top, t, m in client.messages
             if top == "/jaxpalp/sweep"}
    for r in sweeps:
        assert times[json.dumps(r, sort_keys=True)] == round(r["time_unix_s"] * 1e9)
    # the probe's position samples of every recording, in metres
    recs = [load_recording(log, r["recording"]) for r in sweeps]
    pose = client.topic("/jaxpalp/probe_pose")
    np.testing.assert_allclose([p["pose"]["position"]["x"] for p in pose],
                               np.concatenate([r.x for r in recs]) * 1e-3, rtol=1e-12)
    np.testing.assert_allclose([p["pose"]["position"]["y"] for p in pose],
                               np.concatenate([r.y for r in recs]) * 1e-3, rtol=1e-12)


def test_signal_taxels_and_scene(live):
    log, client, _ = live
    _, records, _ = read_log(log)
    sweeps = [r for r in records if r["type"] == "sweep"]
    sig = client.topic("/jaxpalp/signal")
    assert [s["sequence"] for s in sig] == [r["sequence"] for r in sweeps]
    for s, r in zip(sig, sweeps, strict=True):
        rec = load_recording(log, r["recording"])
        assert s["peak"]["source"] == "log"
        assert s["peak"]["prominence_n"] == pytest.approx(r["features"]["prominence"])
        # the raw curve: the recording's force, thinned by striding
        step = -(-len(rec.force) // 1500)
        np.testing.assert_allclose(s["raw"]["force_n"], np.asarray(rec.force)[::step])
        assert len(s["smoothed"]["force_n"]) == len(s["raw"]["force_n"])
        assert s["baseline"] is not None and s["p3_s"][0] < s["peak"]["t_s"] < s["p3_s"][1]
    assert len(client.topic("/jaxpalp/taxels")) == len(sweeps)
    scene = client.topic("/jaxpalp/scene")[-1]
    ents = {e["id"]: e for e in scene["entities"]}
    assert len(ents["sweeps"]["lines"]) == len(sweeps)
    first = ents["sweeps"]["lines"][0]["points"]
    assert first[0]["x"] == pytest.approx(sweeps[0]["command"]["start_mm"][0] * 1e-3)
    assert first[1]["y"] == pytest.approx((sweeps[0]["command"]["start_mm"][1]
                                           + sweeps[0]["command"]["length_mm"]) * 1e-3)
    belief = client.topic("/jaxpalp/belief")[-1]
    sphere = ents["estimate"]["spheres"][0]
    assert sphere["size"]["x"] == pytest.approx(0.016)
    assert sphere["pose"]["position"]["z"] == pytest.approx(-(belief["depth_mm"] + 8.0) * 1e-3)
    lo, hi = belief["interval_mm"]
    zs = sorted(p["z"] for p in ents["estimate"]["lines"][0]["points"])
    assert zs == pytest.approx([-hi * 1e-3, -lo * 1e-3])
    status = client.topic("/jaxpalp/status")[-1]
    assert status["status"]["state"] == "completed" and len(status["sweeps"]) == len(sweeps)


def test_a_finished_log_is_published_to_a_later_client(live):
    """``jaxpalp view LOGDIR --foxglove``: a client that subscribes gets the history."""
    log, _, _ = live
    _, records, _ = read_log(log)
    client = published(log)
    assert client.topic("/jaxpalp/sweep")[-len([r for r in records if r["type"] == "sweep"]):] \
        == [r for r in records if r["type"] == "sweep"]
    assert client.topic("/jaxpalp/result")[-1] == records[-1]


def test_loopback_only_unless_asked(tmp_path, live, capsys):
    from hw.foxglove import FoxgloveServer, check_host

    log, _, _ = live
    for host in ("127.0.0.1", "::1", "localhost", "127.0.0.2"):
        assert check_host(host) == host
    for host in ("0.0.0.0", "192.168.1.5", "example.org", ""):
        with pytest.raises(ValueError, match="--foxglove"):
            check_host(host)
    assert check_host("0.0.0.0", allow_remote=True) == "0.0.0.0"
    with pytest.raises(ValueError, match="loopback"):
        FoxgloveServer(log, port=0, host="0.0.0.0")
    with pytest.raises(ValueError, match="--foxglove-port"):
        FoxgloveServer(log, port=70000)
    assert main(["view", str(log), "--foxglove", "--foxglove-host", "0.0.0.0"]) == 2
    assert "--foxglove-allow-remote" in capsys.readouterr().err
    assert main(["view", str(tmp_path / "nolog"), "--foxglove"]) == 2


def test_layout_file_names_the_published_topics():
    from hw.foxglove import TOPICS
    from hw.foxglove.server import layout

    text = json.dumps(layout())
    used = {t for t in TOPICS if t in text}
    assert {"/jaxpalp/scene", "/jaxpalp/signal", "/jaxpalp/belief", "/jaxpalp/taxels",
            "/jaxpalp/status"} <= used
    import re

    assert set(re.findall(r"/jaxpalp/[a-z_]+", text)) <= set(TOPICS)


def test_a_survey_is_published_with_its_map_as_json_and_as_a_grid(survey_log):
    """A survey's log: its records, the P(nodule) map after every sweep (equal to the
    surveyor's own belief then), the same map as a ``foxglove.Grid`` and the scene of its
    lines and nodules."""
    import base64

    from jaxpalp.cli.survey import surveyor_of_header

    log, maps = survey_log
    header, records, _ = read_log(log)
    # the maps come after the records (each replays a sweep), the scene after the maps
    client = published(log, until=lambda c: len(c.topic("/jaxpalp/survey_map")) >= len(maps)
                       and c.topic("/jaxpalp/scene"), make_surveyor=surveyor_of_header)
    # (a subscription republishes the history: the last of each topic are the log's)
    surveys = [r for r in records if r["type"] == "survey"]
    assert client.topic("/jaxpalp/survey")[-len(surveys):] == surveys
    got = client.topic("/jaxpalp/survey_map")[-len(maps):]
    assert [m["sweep"] for m in got] == list(range(1, len(maps) + 1))
    for m, want in zip(got, maps, strict=True):
        np.testing.assert_array_equal(np.asarray(m["p"]), want)
    grids = client.topic("/jaxpalp/survey_grid")
    assert len(grids) >= len(maps)
    g, m = grids[-1], got[-1]
    ny, nx = maps[-1].shape
    assert (g["column_count"], g["row_stride"], g["cell_stride"]) == (nx, 4 * nx, 4)
    assert g["fields"] == [{"name": "p_nodule", "offset": 0, "type": "FLOAT32"}]
    cells = np.frombuffer(base64.b64decode(g["data"]), "<f4").reshape(ny, nx)
    np.testing.assert_array_equal(cells, maps[-1].astype(np.float32))
    cell = m["x_mm"][1] - m["x_mm"][0]
    assert g["cell_size"]["x"] == pytest.approx(cell * 1e-3)
    assert g["pose"]["position"]["x"] == pytest.approx((m["x_mm"][0] - cell / 2) * 1e-3)
    assert g["pose"]["position"]["y"] == pytest.approx((m["y_mm"][0] - cell / 2) * 1e-3)
    scene = {e["id"]: e for e in client.topic("/jaxpalp/scene")[-1]["entities"]}
    sweeps = [r for r in records if r["type"] == "sweep"]
    assert len(scene["sweeps"]["lines"]) == len(sweeps)
    result = records[-1]
    assert len(scene["nodules"]["spheres"]) == len(result["nodules"])
    for sphere, n in zip(scene["nodules"]["spheres"], result["nodules"], strict=True):
        assert sphere["pose"]["position"]["x"] == pytest.approx(n["x_mm"] * 1e-3)
        assert sphere["pose"]["position"]["z"] == pytest.approx(-(n["depth_mm"] + 8.0) * 1e-3)


def test_a_survey_without_its_model_is_published_without_a_map(survey_log):

    log, _ = survey_log
    client = published(log)
    assert client.topic("/jaxpalp/survey_map") == [] and client.topic("/jaxpalp/survey")
    status = client.topic("/jaxpalp/status")[-1]
    assert status["kind"] == "survey" and status["map"] is None and status["map_error"]
