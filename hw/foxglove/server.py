"""A run log published to Foxglove while it is written (or afterwards).

:class:`FoxgloveServer` runs the Foxglove SDK's WebSocket server (``foxglove.start_server``,
protocol ``foxglove.sdk.v1``) on 127.0.0.1 and a thread that follows the log the way the
live page does (:class:`hw.view.state.LogFollower`: the run log is the one source, so a
session of this process, of another process or a finished one are published alike).
Every record appended is published once, in the log's order, at its ``time_unix_s``; a
client that subscribes later gets the log so far again (the history is republished to
every client when one subscribes: Foxglove's panels keep the latest message per topic).

Channels (all JSON; the 3D ones under Foxglove's own schema names, which its 3D panel
draws; stage frame "stage", metres, z up, the phantom's surface at z = 0):

=========================  =========================  ========================================
topic                      schema                     what
=========================  =========================  ========================================
``/jaxpalp/session``       ``jaxpalp.session``        the log's header
``/jaxpalp/sweep``         ``jaxpalp.sweep``          each sweep record as logged
``/jaxpalp/belief``        ``jaxpalp.belief``         each belief record, with ``depths_mm``,
                                                      its Eq. 5 ``depth_mm`` and 90 %
                                                      ``interval_mm``: P(N) and P(d) per sweep
``/jaxpalp/abort``,        ``jaxpalp.abort`` ...      the other records as logged
``/jaxpalp/resume``,
``/jaxpalp/result``
``/jaxpalp/signal``        ``jaxpalp.signal``         each recording's force: raw, Savitzky-
                                                      Golay, ALS baseline, P3 and the peak
                                                      (:func:`hw.view.signal.signal_curves`)
``/jaxpalp/taxels``        ``jaxpalp.taxels``         the tactile map at the peak
``/jaxpalp/status``        ``jaxpalp.status``         the live page's state: status, per-sweep
                                                      table (or a calibration's progress)
``/jaxpalp/probe_pose``    ``foxglove.PoseInFrame``   each position sample of each recording
``/jaxpalp/scene``         ``foxglove.SceneUpdate``   swept lines, the probe, the taxels at
                                                      the peak, the nodule estimate (a 16 mm
                                                      sphere, opacity P(N)) and its 90 % depth
                                                      interval, a label (a survey: the swept
                                                      lines and every nodule found)
``/jaxpalp/survey``        ``jaxpalp.survey``         a survey's belief records as logged
``/jaxpalp/survey_map``    ``jaxpalp.survey_map``     a survey's P(nodule) map after each sweep
                                                      (:func:`hw.view.survey.survey_map`)
``/jaxpalp/survey_grid``   ``foxglove.Grid``          the same map as a grid in the 3D panel
                                                      (field ``p_nodule``, float32)
=========================  =========================  ========================================

The layout ``hw/foxglove/layout.json`` (import it in Foxglove: Layouts, Import) arranges a
3D panel, plots of the signal and of P(N) / P(d), and the tables.

Binding: only a loopback address unless ``allow_remote`` (:func:`check_host`): the server
has no authentication, and a run's data should not leave the computer unasked.
"""

from __future__ import annotations

import ipaddress
import json
import math
import os
import threading
import time
from importlib import resources
from pathlib import Path

from ..runlog import load_recording
from ..view.scene import estimate, sweep_line
from ..view.state import LogFollower, depth_summary, log_kind, state, writer_holds_lock
from ..view.survey import SurveyReplay, observed_sweeps, survey_map
from .messages import STAGE, color, entity, pose, segment, time_of
from .survey import grid_message, survey_scene

DEFAULT_PORT = 8766
#: Seconds :meth:`FoxgloveServer.stop` waits, after its last publish, before closing the
#: server while a client is subscribed: the SDK sends from its own per-client queues and
#: has no flush, so closing at once can drop the last messages (the session's result, its
#: final scene) before a viewer has them.
STOP_GRACE_S = 0.5
#: The Foxglove layout shipped with the package.
LAYOUT_FILE = "layout.json"
#: topic -> schema name.
TOPICS = {
    "/jaxpalp/session": "jaxpalp.session", "/jaxpalp/sweep": "jaxpalp.sweep",
    "/jaxpalp/belief": "jaxpalp.belief", "/jaxpalp/abort": "jaxpalp.abort",
    "/jaxpalp/resume": "jaxpalp.resume", "/jaxpalp/result": "jaxpalp.result",
    "/jaxpalp/signal": "jaxpalp.signal", "/jaxpalp/taxels": "jaxpalp.taxels",
    "/jaxpalp/status": "jaxpalp.status", "/jaxpalp/probe_pose": "foxglove.PoseInFrame",
    "/jaxpalp/scene": "foxglove.SceneUpdate",
    "/jaxpalp/survey": "jaxpalp.survey", "/jaxpalp/survey_map": "jaxpalp.survey_map",
    "/jaxpalp/survey_grid": "foxglove.Grid",
}


def check_host(host: str, allow_remote: bool = False) -> str:
    """``host`` if it is a loopback address (or ``allow_remote``).

    Raises:
        ValueError: another address without ``allow_remote`` (names the option to pass).
    """
    if not isinstance(host, str) or not host:
        raise ValueError(f"--foxglove-host: expected an address, got {host!r}")
    if allow_remote:
        return host
    try:
        loopback = host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = False
    if not loopback:
        raise ValueError(f"--foxglove-host: expected a loopback address (127.0.0.1, ::1), "
                         f"got {host!r}: the Foxglove server has no authentication; pass "
                         f"--foxglove-allow-remote to serve other computers")
    return host


def layout() -> dict:
    """The shipped Foxglove layout (JSON)."""
    return json.loads(resources.files("hw.foxglove").joinpath(LAYOUT_FILE).read_text())


def _clean(obj):
    """JSON data with non-finite floats as null."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    return obj


def scene_update(st: dict, ns: int, probe_mm=None, taxels: dict | None = None) -> dict:
    """The ``foxglove.SceneUpdate`` of a session state (:func:`hw.view.state.state`):
    entities "sweeps" (each commanded line, the last one highlighted), "probe" (its last
    reported point), "taxels" (the map at the last peak, coloured by value), "estimate"
    (:func:`hw.view.scene.estimate`). Metres."""
    sweeps = st.get("sweeps", [])
    lines = []
    for i, row in enumerate(sweeps):
        a, b = sweep_line(row)
        last = i == len(sweeps) - 1
        lines.append(segment(a, b, color(1.0, 0.8, 0.1) if last else color(0.6, 0.6, 0.6, 0.8),
                             3.0 if last else 1.5))
    ents = [entity(ns, "sweeps", lines=lines)]
    if probe_mm is not None:
        ents.append(entity(ns, "probe", spheres=[{
            "pose": pose(probe_mm[0] * 1e-3, probe_mm[1] * 1e-3, 0.0),
            "size": {"x": 0.004, "y": 0.004, "z": 0.004}, "color": color(0.2, 0.9, 0.3)}]))
    if taxels is not None:
        vals = [v for v in taxels["value"] if v is not None]
        top = max(vals) if vals and max(vals) > 0 else 1.0
        cubes = [{"pose": pose(x * 1e-3, y * 1e-3, 0.001),
                  "size": {"x": 0.003, "y": 0.003, "z": 0.001},
                  "color": color(min(1.0, max(0.0, (v or 0.0) / top)), 0.2, 0.8, 0.9)}
                 for x, y, v in zip(taxels["x_mm"], taxels["y_mm"], taxels["value"],
                                    strict=True)]
        ents.append(entity(ns, "taxels", cubes=cubes))
    est = estimate(sweeps) if st.get("kind") == "session" else None
    if est is not None:
        spheres, lines, texts = [], [], []
        c = est["centre_mm"]
        lo, hi = est["interval_mm"] or (None, None)
        label = f"P(N) {est['p_nodule']:.3f}"
        if est["depth_mm"] is not None:
            label += f"  d {est['depth_mm']:.2f} mm"
            if lo is not None:
                label += f" [{lo:.2f}, {hi:.2f}] (90 %)"
        if c is not None:
            d = 2e-3 * est["radius_mm"]
            spheres.append({"pose": pose(c[0] * 1e-3, c[1] * 1e-3, c[2] * 1e-3),
                            "size": {"x": d, "y": d, "z": d},
                            "color": color(0.9, 0.3, 0.1, max(0.15, float(est["p_nodule"])))})
            if lo is not None:
                lines.append(segment((c[0], c[1], -lo), (c[0], c[1], -hi),
                                     color(0.1, 0.4, 0.9), 4.0))
        xy = (c[0], c[1]) if c is not None else (0.0, 0.0)
        texts.append({"pose": pose(xy[0] * 1e-3, xy[1] * 1e-3, 0.01), "billboard": True,
                      "font_size": 14.0, "scale_invariant": True,
                      "color": color(1, 1, 1), "text": label})
        ents.append(entity(ns, "estimate", spheres=spheres, lines=lines, texts=texts))
    return {"deletions": [], "entities": ents}


def _ns(t) -> int:
    return max(0, int(round(float(t) * 1e9)))


class FoxgloveServer:
    """Publish one run log to Foxglove clients (see the module docstring).

    Args:
        log: the run log directory.
        port: TCP port (0: any free one).
        host: address to bind (a loopback one unless ``allow_remote``).
        allow_remote: accept a non-loopback ``host``.
        wait: accept a directory that holds no log yet (a session about to create it).
        poll_s: how often the log's files are checked (s).
        make_surveyor: for a survey's log, builds its :class:`jaxpalp.survey.Surveyor`
            from the log's header (``jaxpalp.cli.survey.surveyor_of_header``), whose
            replay of the logged sweeps gives the P(nodule) map
            (:class:`hw.view.survey.SurveyReplay`); None: no map is published.

    Raises:
        FileNotFoundError: no run log there (unless ``wait``).
        ValueError: a non-loopback host without ``allow_remote``, a bad port, another
            schema or version, corruption before the last record.
        jaxpalp.extras.MissingExtraError: foxglove-sdk (the ``foxglove`` extra) is not
            installed.
    """

    def __init__(self, log: str | os.PathLike, port: int = DEFAULT_PORT,
                 host: str = "127.0.0.1", *, allow_remote: bool = False, wait: bool = False,
                 poll_s: float = 0.1, make_surveyor=None):
        from jaxpalp.extras import import_extra

        check_host(host, allow_remote)
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port < 65536:
            raise ValueError(f"--foxglove-port: expected an integer in [0, 65535], got {port!r}")
        fox = import_extra("foxglove", "foxglove")
        self.path = Path(log)
        self.follower = LogFollower(self.path, wait=wait)
        self.replay = SurveyReplay(self.path, make_surveyor)
        self._maps_sent = 0  # survey maps published
        self.poll_s = float(poll_s)
        self._ctx = fox.Context()
        self._channels = {
            topic: fox.Channel(topic, schema=fox.Schema(
                name=name, encoding="jsonschema",
                data=json.dumps({"title": name, "type": "object"}).encode()),
                message_encoding="json", context=self._ctx)
            for topic, name in TOPICS.items()}
        self._lock = threading.Lock()
        self._published = 0  # records published
        self._header_sent = False
        self._replay = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._subscriptions = 0  # channel subscriptions of the connected clients
        self.errors: list[str] = []
        self.counts: dict[str, int] = {t: 0 for t in TOPICS}
        try:
            self._server = fox.start_server(name="jaxpalp", host=host, port=port,
                                            context=self._ctx, server_listener=self)
        except Exception as e:  # the SDK raises its own error for a port in use
            raise ValueError(f"--foxglove-port: cannot listen on {host}:{port} ({e})") from None
        self.host = host
        self._port = int(self._server.port)

    # -- the server listener (called on the SDK's threads) ------------------------------
    def on_subscribe(self, client, channel) -> None:
        self._subscriptions += 1
        self._replay.set()

    def on_unsubscribe(self, client, channel) -> None:
        self._subscriptions = max(self._subscriptions - 1, 0)

    @property
    def port(self) -> int:
        """The TCP port listened on."""
        return self._port

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def _log(self, topic: str, msg: dict, ns: int) -> None:
        self._channels[topic].log(json.dumps(_clean(msg), allow_nan=False).encode(),
                                  log_time=ns)
        self.counts[topic] += 1

    def publish(self) -> int:
        """Publish what the log holds beyond what was published (everything again after a
        client subscribed); returns the records published."""
        with self._lock:
            if self._replay.is_set():
                self._replay.clear()
                self._published, self._header_sent, self._maps_sent = 0, False, 0
            snap = self.follower.snapshot()
            if snap.header is None:
                return 0
            records = snap.records
            if len(records) < self._published:  # a resume cut a torn last line
                self._published = len(records)
            new = records[self._published:]
            t = float(snap.header.get("created_unix_s") or 0.0)
            if not self._header_sent:
                self._log("/jaxpalp/session", snap.header, _ns(t))
                self._header_sent = True
            if not new and self._published:
                return 0
            probe = taxels = None
            for i, r in enumerate(new, start=self._published):
                t = float(r.get("time_unix_s") or t)
                probe, taxels = self._record(snap.header, records, i, r, _ns(t), probe, taxels)
            self._published = len(records)
            st = state(snap, self.path, writer_holds_lock(self.path), self.replay)
            self._log("/jaxpalp/status", st, _ns(t))
            kind = log_kind(snap.header)
            if kind == "session":
                self._log("/jaxpalp/scene", scene_update(st, _ns(t), probe, taxels), _ns(t))
            elif kind == "survey":
                self._survey_maps(snap.header, records, _ns(t))
                self._log("/jaxpalp/scene", survey_scene(st, _ns(t)), _ns(t))
            return len(new)

    def _survey_maps(self, header, records, ns) -> None:
        """The P(nodule) map after each sweep the survey's belief has observed and that is
        not yet published (:func:`hw.view.survey.survey_map`), as JSON and as a grid."""
        if self.replay.make_surveyor is None:
            return
        observed = len(observed_sweeps(records))
        while self._maps_sent < observed:
            m = survey_map(header, records, self.replay, self._maps_sent + 1)
            self._log("/jaxpalp/survey_map", m, ns)
            self._log("/jaxpalp/survey_grid", grid_message(m, ns), ns)
            self._maps_sent += 1

    def _record(self, header, records, i, r, ns, probe, taxels):
        kind = r["type"]
        if kind == "belief":
            depths = (header.get("controller") or {}).get("depths_mm") or []
            extra = depth_summary(r["p_depth"], depths) if r.get("p_depth") and depths else {}
            self._log("/jaxpalp/belief", {**r, "depths_mm": depths, **extra}, ns)
            return probe, taxels
        self._log(f"/jaxpalp/{kind}", r, ns)
        ref = r.get("recording") if kind in ("sweep", "abort") else None
        if ref is None:
            return probe, taxels
        from ..export_mcap import stream_clock
        from ..view.signal import signal_curves

        rec = load_recording(self.path, ref)
        feats = r.get("features") if kind == "sweep" else None
        if feats is not None and "t_peak" not in feats and "t_peak_s" in feats:
            feats = {**feats, "t_peak": feats["t_peak_s"]}  # a calibration sweep's names
        try:
            curves = signal_curves(rec, feats)
        except (ValueError, FloatingPointError) as e:  # drawn is not measured: go on
            self.errors.append(f"{ref['file']}: {e}")
            curves = None
        if curves is not None:
            self._log("/jaxpalp/signal", {"sequence": r.get("sequence"), "kind": kind,
                                          "recording": ref["file"], **curves}, ns)
            if curves.get("tactile") is not None:
                taxels = curves["tactile"]
                self._log("/jaxpalp/taxels", {"sequence": r.get("sequence"), **taxels}, ns)
        clock = stream_clock(rec, ns * 1e-9)
        xs, ys = rec.x.tolist(), rec.y.tolist()
        for k, tp in enumerate(rec.position_time.tolist()):
            n = clock(tp)
            self._log("/jaxpalp/probe_pose", {"timestamp": time_of(n), "frame_id": STAGE,
                                              "pose": pose(xs[k] * 1e-3, ys[k] * 1e-3)}, n)
        if xs:
            probe = (xs[-1], ys[-1])
        return probe, taxels

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self.publish()
            except Exception as e:  # noqa: BLE001 - reported; the server goes on
                self.errors.append(f"{type(e).__name__}: {e}")
            self._stop.wait(self.poll_s)
        try:
            self.publish()  # what the session appended last
        except Exception as e:  # noqa: BLE001
            self.errors.append(f"{type(e).__name__}: {e}")

    def start(self) -> FoxgloveServer:
        """Follow and publish in a background thread; returns self."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._loop, name="jaxpalp-foxglove",
                                            daemon=True)
            self._thread.start()
        return self

    def serve_forever(self) -> None:
        """Follow and publish in this thread until :meth:`stop` (or Ctrl-C)."""
        self._loop()

    def stop(self, grace_s: float = STOP_GRACE_S) -> None:
        """Publish the last records, stop following and close the server (idempotent),
        ``grace_s`` after the last publish while a client is subscribed
        (:data:`STOP_GRACE_S`)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if self._server is not None:
            if self._subscriptions > 0 and grace_s > 0:
                time.sleep(float(grace_s))
            self._server.stop()
            self._server = None
