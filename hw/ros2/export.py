"""A run log as ROS 2 messages in MCAP (``jaxpalp export LOGDIR --mcap OUT.mcap --encoding ros2``).

The file is what ``ros2 bag record -s mcap`` writes: profile "ros2", CDR messages
(``message_encoding`` "cdr") under ``ros2msg`` schemas that hold each type's full
definition (:func:`hw.ros2.msgs.msgdef`), encoded by mcap-ros2-support's encoder (the
``ros2`` extra) but for the two 10 kHz streams, whose fixed layouts are packed in bulk
(:func:`pack_force`, :func:`pack_indentation`; the tests check them byte for byte
against that encoder). ``ros2 bag play``, rosbags, Foxglove and PlotJuggler read it without jaxpalp.

Topics (frames: "stage", the XY stage's world frame, and "probe"):

=========================  ==================================  =============================
topic                      type                                what
=========================  ==================================  =============================
``/jaxpalp/session``       ``jaxpalp_msgs/msg/Session``        the log's header, once
``/jaxpalp/sweep``         ``jaxpalp_msgs/msg/SweepRecord``    each sweep record
``/jaxpalp/belief``        ``jaxpalp_msgs/msg/Belief``         each belief, with its Eq. 5
                                                               estimate and 90 % interval
``/jaxpalp/abort``         ``jaxpalp_msgs/msg/Abort``          each abort record
``/jaxpalp/resume``        ``jaxpalp_msgs/msg/Resume``         each resume record
``/jaxpalp/result``        ``jaxpalp_msgs/msg/Result``         the final estimate
``/jaxpalp/estimate``      ``visualization_msgs/msg/           the nodule estimate after
                           MarkerArray``                       each belief: a 16 mm sphere,
                                                               its 90 % depth interval, a
                                                               label
``/jaxpalp/force``         ``geometry_msgs/msg/WrenchStamped`` each force sample (10 kHz):
                                                               ``wrench.force.z`` the normal
                                                               force (N), frame "probe"
``/jaxpalp/indentation``   ``jaxpalp_msgs/msg/Indentation``    each indentation sample (mm)
``/jaxpalp/probe_pose``    ``geometry_msgs/msg/PoseStamped``   each position sample (50 Hz):
                                                               the reported point in metres,
                                                               frame "stage"
``/jaxpalp/tactile``       ``jaxpalp_msgs/msg/Tactile``        each tactile frame (20 Hz)
=========================  ==================================  =============================

Every record message carries ``record_json``, the record as logged (its ``crc32`` left
out), so the file holds the run log losslessly; the typed fields beside it are what ROS
tools plot (NaN where the record holds no such number). Stamps and log times are those of
the JSON export (:mod:`hw.export_mcap`): a record at its ``time_unix_s`` (one without, at
the time of the record before it), stream samples on their recording's clock
(:func:`hw.export_mcap.stream_clock`). Standard types follow ROS's units (REP 103:
metres); jaxpalp's own messages keep millimetres and say so in their field names.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..export_mcap import stream_clock
from ..rig import SweepCommand
from ..runlog import load_recording, read_log
from ..view.scene import estimate
from ..view.state import depth_summary, log_kind
from .msgs import msgdef

#: Topic -> message type.
TOPICS = {
    "/jaxpalp/session": "jaxpalp_msgs/msg/Session",
    "/jaxpalp/sweep": "jaxpalp_msgs/msg/SweepRecord",
    "/jaxpalp/belief": "jaxpalp_msgs/msg/Belief",
    "/jaxpalp/abort": "jaxpalp_msgs/msg/Abort",
    "/jaxpalp/resume": "jaxpalp_msgs/msg/Resume",
    "/jaxpalp/result": "jaxpalp_msgs/msg/Result",
    "/jaxpalp/estimate": "visualization_msgs/msg/MarkerArray",
    "/jaxpalp/force": "geometry_msgs/msg/WrenchStamped",
    "/jaxpalp/indentation": "jaxpalp_msgs/msg/Indentation",
    "/jaxpalp/probe_pose": "geometry_msgs/msg/PoseStamped",
    "/jaxpalp/tactile": "jaxpalp_msgs/msg/Tactile",
}
STAGE, PROBE = "stage", "probe"
NAN = float("nan")


def _ns(t: float) -> int:
    return max(0, int(round(t * 1e9)))


def _stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def _header(ns: int, frame: str = STAGE) -> dict:
    return {"stamp": _stamp(ns), "frame_id": frame}


def _f(v) -> float:
    """A number or NaN (None, missing)."""
    return NAN if v is None else float(v)


def _record_json(r: dict) -> str:
    return json.dumps(r, sort_keys=True, separators=(",", ":"), allow_nan=False)


def session_msg(header: dict, ns: int) -> dict:
    """``jaxpalp_msgs/Session`` of a log header."""
    return {"stamp": _stamp(ns), "schema": str(header["schema"]),
            "schema_version": int(header["schema_version"]), "kind": log_kind(header),
            "header_json": _record_json(header)}


def sweep_msg(r: dict, ns: int) -> dict:
    """``jaxpalp_msgs/SweepRecord`` of a sweep record (a session's or a calibration's)."""
    cmd = SweepCommand.from_dict(r["command"])
    if "observation" in r:  # a session: the controller's observation (y None when lateral
        obs = r["observation"] or {}  # sweeps have not measured it)
        prom, x, y = obs.get("prominence_n"), obs.get("x_mm"), obs.get("y_mm")
        width = obs.get("peak_width_mm")
    else:  # a calibration sweep: its features
        feat = r.get("features") or {}
        prom = feat.get("prominence")
        x, y = feat.get("x_n_mm", feat.get("x_n")), feat.get("y_n_mm", feat.get("y_n"))
        width = feat.get("peak_width_mm")
    rec = r.get("recording") or {}
    return {"header": _header(ns), "sequence": int(r["sequence"]),
            "command": cmd.to_dict(),
            "end_mm": list(cmd.end_mm), "zero_mm": _f(r.get("zero_mm")),
            "prominence_n": _f(prom), "x_n_mm": _f(x), "y_n_mm": _f(y),
            "peak_width_mm": _f(width), "recording_file": str(rec.get("file") or ""),
            "recording_sha256": str(rec.get("sha256") or ""), "record_json": _record_json(r)}


def belief_msg(r: dict, ns: int, depths_mm: list) -> dict:
    """``jaxpalp_msgs/Belief`` of a belief record (Eq. 5 estimate and 90 % interval from
    :func:`hw.view.state.depth_summary`)."""
    p = [float(v) for v in (r.get("p_depth") or [])]
    s = depth_summary(p, depths_mm) if p and depths_mm else {"depth_mm": NAN,
                                                             "interval_mm": [NAN, NAN]}
    return {"header": _header(ns), "sequence": int(r["sequence"]),
            "p_nodule": _f(r.get("p_nodule")), "depths_mm": [float(d) for d in depths_mm],
            "p_depth": p, "max_p_depth": _f(r.get("max_p_depth")),
            "depth_mm": float(s["depth_mm"]), "interval_mm": [float(v) for v in s["interval_mm"]],
            "info_gain_nats": _f(r.get("info_gain_nats")), "valid": bool(r.get("valid")),
            "continues": bool(r.get("continue")), "compute_s": _f(r.get("compute_s")),
            "record_json": _record_json(r)}


def abort_msg(r: dict, ns: int) -> dict:
    rec = r.get("recording") or {}
    seq = r.get("sequence")
    return {"header": _header(ns), "sequence": -1 if seq is None else int(seq),
            "cause": str(r.get("cause") or ""), "detail": str(r.get("detail") or ""),
            "recording_file": str(rec.get("file") or ""), "record_json": _record_json(r)}


def resume_msg(r: dict, ns: int) -> dict:
    return {"header": _header(ns), "record_json": _record_json(r)}


def result_msg(r: dict, ns: int) -> dict:
    return {"header": _header(ns), "status": str(r.get("status") or ""),
            "detected": bool(r.get("detected")), "p_nodule": _f(r.get("p_nodule")),
            "max_p_depth": _f(r.get("max_p_depth")), "depth_mm": _f(r.get("depth_mm")),
            "x_mm": _f(r.get("x_mm")), "y_mm": _f(r.get("y_mm")),
            "sweeps": int(r.get("sweeps") or 0), "record_json": _record_json(r)}


def _color(r: float, g: float, b: float, a: float = 1.0) -> dict:
    return {"r": r, "g": g, "b": b, "a": a}


def _marker(ns: int, mid: int, kind: int, **kw) -> dict:
    m = {"header": _header(ns), "ns": "jaxpalp/estimate", "id": mid, "type": kind,
         "action": 0,
         "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
                  "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
         "scale": {"x": 1.0, "y": 1.0, "z": 1.0}, "color": _color(1, 1, 1),
         "lifetime": {"sec": 0, "nanosec": 0}, "frame_locked": False, "points": [],
         "colors": [], "texture_resource": "",
         "texture": {"header": _header(0), "format": "", "data": b""},
         "uv_coordinates": [], "text": "", "mesh_resource": "",
         "mesh_file": {"filename": "", "data": b""}, "mesh_use_embedded_materials": False}
    m.update(kw)
    return m


def estimate_markers(est: dict | None, ns: int) -> dict:
    """``visualization_msgs/MarkerArray`` of :func:`hw.view.scene.estimate` (metres): a
    DELETEALL, then the sphere at the estimated centre (alpha P(N)), the 90 % interval of
    the depth as a line below the surface and a text label; only the DELETEALL and the
    label while x or y is not measured yet."""
    markers = [_marker(ns, 0, 0, action=3)]
    if est is None:
        return {"markers": markers}
    lo, hi = est["interval_mm"] or (None, None)
    label = (f"P(N) {est['p_nodule']:.3f}  d {est['depth_mm']:.2f} mm"
             + ("" if lo is None else f" [{lo:.2f}, {hi:.2f}] (90 %)")
             if est["depth_mm"] is not None else f"P(N) {est['p_nodule']:.3f}")
    c = est["centre_mm"]
    if c is not None:
        d = 2e-3 * est["radius_mm"]
        pos = {"x": c[0] * 1e-3, "y": c[1] * 1e-3, "z": c[2] * 1e-3}
        markers.append(_marker(ns, 1, 2, pose={"position": pos, "orientation": {
            "x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}, scale={"x": d, "y": d, "z": d},
            color=_color(0.9, 0.3, 0.1, max(0.15, float(est["p_nodule"])))))
        if lo is not None:
            pts = [{"x": pos["x"], "y": pos["y"], "z": -lo * 1e-3},
                   {"x": pos["x"], "y": pos["y"], "z": -hi * 1e-3}]
            markers.append(_marker(ns, 2, 5, points=pts, scale={"x": 1e-3, "y": 0.0,
                                                                "z": 0.0},
                                   color=_color(0.1, 0.4, 0.9)))
    tpos = {"x": (c[0] if c else 0.0) * 1e-3, "y": (c[1] if c else 0.0) * 1e-3, "z": 0.01}
    markers.append(_marker(ns, 3, 9, text=label, scale={"x": 0.0, "y": 0.0, "z": 0.005},
                           pose={"position": tpos, "orientation": {
                               "x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}))
    return {"markers": markers}


#: Fixed CDR layouts (little-endian, after the 4-byte encapsulation header) of the 10 kHz
#: messages, packed in bulk with numpy; frame_id "probe" (length 6 with its NUL).
_ENCAPSULATION = 0x0100  # bytes 00 01 00 00: CDR little-endian
_WRENCH = np.dtype({"names": ["enc", "sec", "nanosec", "len", "frame", "fx", "fy", "fz", "tx",
                              "ty", "tz"],
                    "formats": ["<u4", "<i4", "<u4", "<u4", "S6"] + ["<f8"] * 6,
                    "offsets": [0, 4, 8, 12, 16, 28, 36, 44, 52, 60, 68], "itemsize": 76})
_INDENT = np.dtype({"names": ["enc", "sec", "nanosec", "len", "frame", "sequence", "value"],
                    "formats": ["<u4", "<i4", "<u4", "<u4", "S6", "<u4", "<f8"],
                    "offsets": [0, 4, 8, 12, 16, 24, 28], "itemsize": 36})


def pack_force(ns: np.ndarray, force_n: np.ndarray) -> np.ndarray:
    """``geometry_msgs/WrenchStamped`` CDR messages (frame "probe", ``force.z`` the normal
    force), one row of bytes per sample: what the generic encoder writes, 76 bytes each."""
    a = np.zeros(ns.size, _WRENCH)
    a["enc"], a["len"], a["frame"] = _ENCAPSULATION, len(PROBE) + 1, PROBE.encode()
    a["sec"], a["nanosec"] = ns // 1_000_000_000, ns % 1_000_000_000
    a["fz"] = force_n
    return a.view(np.uint8).reshape(ns.size, _WRENCH.itemsize)


def pack_indentation(ns: np.ndarray, sequence: int, indentation_mm: np.ndarray) -> np.ndarray:
    """``jaxpalp_msgs/Indentation`` CDR messages, one row of bytes per sample (36 bytes)."""
    a = np.zeros(ns.size, _INDENT)
    a["enc"], a["len"], a["frame"] = _ENCAPSULATION, len(PROBE) + 1, PROBE.encode()
    a["sec"], a["nanosec"] = ns // 1_000_000_000, ns % 1_000_000_000
    a["sequence"], a["value"] = sequence, indentation_mm
    return a.view(np.uint8).reshape(ns.size, _INDENT.itemsize)


class _Out:
    """One MCAP writer (profile "ros2"); schemas, channels and encoders made on first use."""

    def __init__(self, writer, serialize_dynamic):
        self.w = writer
        self.serialize_dynamic = serialize_dynamic
        self.schemas: dict[str, int] = {}
        self.encoders: dict[str, object] = {}
        self.channels: dict[str, int] = {}
        self.counts: dict[str, int] = {}

    def channel(self, topic: str) -> int:
        if topic not in self.channels:
            typ = TOPICS[topic]
            if typ not in self.schemas:
                text = msgdef(typ)
                self.schemas[typ] = self.w.register_schema(name=typ, encoding="ros2msg",
                                                           data=text.encode())
                self.encoders[typ] = self.serialize_dynamic(typ, text)[typ]
            self.channels[topic] = self.w.register_channel(
                topic=topic, message_encoding="cdr", schema_id=self.schemas[typ])
            self.counts[topic] = 0
        return self.channels[topic]

    def raw(self, topic: str, ns: int, data) -> None:
        self.w.add_message(self.channel(topic), log_time=ns, publish_time=ns,
                           sequence=self.counts[topic], data=bytes(data))
        self.counts[topic] += 1

    def put(self, topic: str, ns: int, msg: dict) -> None:
        self.channel(topic)
        self.raw(topic, ns, self.encoders[TOPICS[topic]](msg))


def _streams(out: _Out, rec, sequence: int, anchor_s: float) -> None:
    clock = stream_clock(rec, anchor_s)
    ft = np.asarray(rec.force_time, np.float64)
    ns = np.array([clock(t) for t in ft.tolist()], np.int64)
    wrench = pack_force(ns, np.asarray(rec.force, np.float64))
    out.channel("/jaxpalp/force")
    for n, row in zip(ns.tolist(), wrench, strict=True):
        out.raw("/jaxpalp/force", n, row)
    if rec.indentation is not None:
        ind = pack_indentation(ns, sequence, np.asarray(rec.indentation, np.float64))
        out.channel("/jaxpalp/indentation")
        for n, row in zip(ns.tolist(), ind, strict=True):
            out.raw("/jaxpalp/indentation", n, row)
    pt = np.asarray(rec.position_time, np.float64).tolist()
    xs, ys = np.asarray(rec.x, np.float64).tolist(), np.asarray(rec.y, np.float64).tolist()
    for i, t in enumerate(pt):
        n = clock(t)
        out.put("/jaxpalp/probe_pose", n, {"header": _header(n), "pose": {
            "position": {"x": xs[i] * 1e-3, "y": ys[i] * 1e-3, "z": 0.0},
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}})
    if rec.tactile is not None:
        tt = np.asarray(rec.tactile_time, np.float64).tolist()
        frames = np.asarray(rec.tactile, np.float64).tolist()
        taxels = (np.zeros((0, 2)) if rec.taxel_positions is None
                  else np.asarray(rec.taxel_positions, np.float64))
        tx, ty = taxels[:, 0].tolist(), taxels[:, 1].tolist()
        for i, t in enumerate(tt):
            n = clock(t)
            out.put("/jaxpalp/tactile", n, {"header": _header(n, PROBE), "sequence": sequence,
                                            "taxels": frames[i], "taxel_x_mm": tx,
                                            "taxel_y_mm": ty})


def export_ros2_mcap(log: str | os.PathLike, out_path: str | os.PathLike) -> dict[str, int]:
    """Write a run log (session or calibration) and its raw streams as ROS 2 MCAP.

    Args:
        log: the run log directory.
        out_path: the MCAP file to write (replaced).

    Returns:
        Messages written per topic.

    Raises:
        FileNotFoundError: no run log there.
        ValueError: another schema or version, a corrupt log, a recording that fails its
            name or SHA-256 check.
        jaxpalp.extras.MissingExtraError: mcap-ros2-support (the ``ros2`` extra) is not
            installed.
    """
    from jaxpalp.extras import import_extra

    import_extra("mcap", "ros2")
    dynamic = import_extra("mcap_ros2._dynamic", "ros2")
    from mcap.writer import Writer

    header, records, _ = read_log(log)
    out_path = Path(out_path)
    tmp = out_path.with_name(out_path.name + ".tmp")
    try:
        with open(tmp, "wb") as fh:
            writer = Writer(fh)
            writer.start(profile="ros2", library="jaxpalp")
            out = _Out(writer, dynamic.serialize_dynamic)
            _write(out, log, header, records)
            writer.finish()
        os.replace(tmp, out_path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return dict(out.counts)


def _write(out: _Out, log, header: dict, records: list[dict]) -> None:
    from ..view.state import session_state

    t = float(header.get("created_unix_s") or 0.0)
    out.put("/jaxpalp/session", _ns(t), session_msg(header, _ns(t)))
    depths = (header.get("controller") or {}).get("depths_mm") or []
    session = log_kind(header) == "session"
    for i, r in enumerate(records):
        t = float(r.get("time_unix_s") or t)
        ns, kind = _ns(t), r["type"]
        if kind == "sweep":
            out.put("/jaxpalp/sweep", ns, sweep_msg(r, ns))
        elif kind == "belief":
            out.put("/jaxpalp/belief", ns, belief_msg(r, ns, depths))
            if session:
                est = estimate(session_state(header, records[:i + 1])["sweeps"])
                out.put("/jaxpalp/estimate", ns, estimate_markers(est, ns))
        elif kind == "abort":
            out.put("/jaxpalp/abort", ns, abort_msg(r, ns))
        elif kind == "resume":
            out.put("/jaxpalp/resume", ns, resume_msg(r, ns))
        elif kind == "result":
            out.put("/jaxpalp/result", ns, result_msg(r, ns))
        ref = r.get("recording") if kind in ("sweep", "abort") else None
        if ref is not None:
            _streams(out, load_recording(log, ref), int(r["sequence"]), t)

