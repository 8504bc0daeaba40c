"""A run log as MCAP, the container ROS 2 bags and Foxglove read (the ``mcap`` package).

:func:`export_mcap` writes, with JSON-schema'd JSON messages (``message_encoding``
"json", schema encoding "jsonschema"):

* ``/jaxpalp/session``: the log's header (``session.json``), once;
* ``/jaxpalp/sweep``, ``/jaxpalp/belief``, ``/jaxpalp/abort``, ``/jaxpalp/resume``,
  ``/jaxpalp/result``: each record as logged (without its ``crc32``), in the log's
  order, at its ``time_unix_s`` (a record without one, e.g. a belief, at the time of the
  record before it);
* ``/jaxpalp/force`` (``t_s``, ``force_n``, ``indentation_mm``), ``/jaxpalp/position``
  (``t_s``, ``x_mm``, ``y_mm``) and ``/jaxpalp/tactile`` (``t_s``, ``taxels``): the raw
  streams of every recording the log names (sweeps and aborted sweeps' partial ones),
  one message per sample, each with the record's ``sequence`` and ``t_s`` on the
  recording's clock. Their log time is that clock when it is a Unix time (> 1e9 s), else
  the clock shifted so the last force sample falls at the record's ``time_unix_s`` (a
  recording is logged right after it ends). ``force_block=N`` packs N force samples per
  message (arrays), for a smaller file;
* ``/jaxpalp/survey_map`` (a survey's log, given ``make_surveyor``): the P(nodule) map
  after each sweep (:func:`hw.view.survey.survey_map`: ``sequence``, ``sweep``, ``shape``
  (ny, nx), the cell centres ``x_mm`` / ``y_mm``, ``p`` (ny rows of nx), ``found``),
  replayed from the logged sweeps as the live view replays them, with its sweep's
  ``survey`` record (or the next one, or the result, where a crash kept it from the log).

Every recording is read through :func:`hw.runlog.load_recording` (name and SHA-256
checked); NaN samples become null. The ``mcap`` package is the ``mcap`` extra
(``pip install 'jaxpalp[mcap]'``).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from .runlog import RECORD_TYPES, load_recording, read_log

#: Topic of each record type, and of the header and the raw streams.
TOPICS = {**{t: f"/jaxpalp/{t}" for t in RECORD_TYPES}, "session": "/jaxpalp/session",
          "force": "/jaxpalp/force", "position": "/jaxpalp/position",
          "tactile": "/jaxpalp/tactile", "survey_map": "/jaxpalp/survey_map"}
_NUM = {"type": ["number", "null"]}
_SCHEMAS = {
    "force": {"sequence": {"type": "integer"}, "t_s": {"type": "number"},
              "force_n": _NUM, "indentation_mm": _NUM},
    "force_block": {"sequence": {"type": "integer"},
                    "t_s": {"type": "array", "items": {"type": "number"}},
                    "force_n": {"type": "array", "items": _NUM},
                    "indentation_mm": {"type": ["array", "null"], "items": _NUM}},
    "position": {"sequence": {"type": "integer"}, "t_s": {"type": "number"}, "x_mm": _NUM,
                 "y_mm": _NUM},
    "tactile": {"sequence": {"type": "integer"}, "t_s": {"type": "number"},
                "taxels": {"type": "array", "items": _NUM}},
    "survey_map": {"sequence": {"type": "integer"}, "sweep": {"type": "integer"},
                   "shape": {"type": "array", "items": {"type": "integer"}},
                   "x_mm": {"type": "array", "items": {"type": "number"}},
                   "y_mm": {"type": "array", "items": {"type": "number"}},
                   "p": {"type": "array", "items": {"type": "array",
                                                    "items": {"type": "number"}}},
                   "found": {"type": ["array", "null"], "items": {"type": "object"}}},
}


def _schema(title: str, props: dict | None) -> bytes:
    doc = {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title,
           "type": "object"}
    if props is not None:
        doc["properties"] = props
        doc["required"] = list(props)
    return json.dumps(doc).encode()


def _num(v: float) -> str:
    return repr(v) if math.isfinite(v) else "null"


def _ns(t: float) -> int:
    return max(0, int(round(t * 1e9)))


class _Out:
    def __init__(self, writer, force_block: int):
        self.w = writer
        self.channels: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self.force_block = force_block

    def channel(self, key: str) -> int:
        if key not in self.channels:
            topic = TOPICS[key]
            props = _SCHEMAS.get("force_block" if key == "force" and self.force_block > 1
                                 else key)
            sid = self.w.register_schema(name=f"jaxpalp.{key}", encoding="jsonschema",
                                         data=_schema(f"jaxpalp {key}", props))
            self.channels[key] = self.w.register_channel(topic=topic, message_encoding="json",
                                                         schema_id=sid)
            self.counts[topic] = 0
        return self.channels[key]

    def put(self, key: str, t_ns: int, data: bytes) -> None:
        self.w.add_message(self.channel(key), log_time=t_ns, publish_time=t_ns, data=data)
        self.counts[TOPICS[key]] += 1


def stream_clock(rec, anchor_s: float):
    """The log time (integer ns) of a recording's sample times: the recording's clock when
    it is a Unix time (> 1e9 s), else that clock shifted so the last force sample falls at
    ``anchor_s`` (the time of the record that names the recording)."""
    ft = np.asarray(rec.force_time, np.float64)
    # integer nanoseconds: a Unix time in float seconds keeps only ~0.2 us
    epoch = bool(ft.size) and ft[0] > 1e9
    shift = 0 if epoch else _ns(anchor_s) - int(round((float(ft[-1]) if ft.size else 0.0) * 1e9))

    def ns(t: float) -> int:
        return max(0, shift + int(round(t * 1e9)))

    return ns


def _streams(out: _Out, rec, sequence: int, anchor_s: float) -> None:
    """The raw streams of one recording (see the module docstring for the times)."""
    ns = stream_clock(rec, anchor_s)
    ft = np.asarray(rec.force_time, np.float64)
    f = np.asarray(rec.force, np.float64).tolist()
    ind = None if rec.indentation is None else np.asarray(rec.indentation, np.float64).tolist()
    t = ft.tolist()
    if out.force_block <= 1:
        for i, ti in enumerate(t):
            d = (f'{{"sequence":{sequence},"t_s":{ti!r},"force_n":{_num(f[i])},'
                 f'"indentation_mm":{"null" if ind is None else _num(ind[i])}}}')
            out.put("force", ns(ti), d.encode())
    else:
        b = out.force_block
        for i in range(0, len(t), b):
            doc = {"sequence": sequence, "t_s": t[i:i + b],
                   "force_n": [None if not math.isfinite(v) else v for v in f[i:i + b]],
                   "indentation_mm": None if ind is None else
                   [None if not math.isfinite(v) else v for v in ind[i:i + b]]}
            out.put("force", ns(t[i]), json.dumps(doc, allow_nan=False).encode())
    pt = np.asarray(rec.position_time, np.float64).tolist()
    xs, ys = np.asarray(rec.x, np.float64).tolist(), np.asarray(rec.y, np.float64).tolist()
    for i, ti in enumerate(pt):
        d = f'{{"sequence":{sequence},"t_s":{ti!r},"x_mm":{_num(xs[i])},"y_mm":{_num(ys[i])}}}'
        out.put("position", ns(ti), d.encode())
    if rec.tactile is not None:
        tt = np.asarray(rec.tactile_time, np.float64).tolist()
        frames = np.asarray(rec.tactile, np.float64).tolist()
        for i, ti in enumerate(tt):
            taxels = ",".join(_num(v) for v in frames[i])
            d = f'{{"sequence":{sequence},"t_s":{ti!r},"taxels":[{taxels}]}}'
            out.put("tactile", ns(ti), d.encode())


def export_mcap(log: str | os.PathLike, out_path: str | os.PathLike, *,
                force_block: int = 1, make_surveyor=None) -> dict[str, int]:
    """Write a run log (session, calibration or survey) and its raw streams to an MCAP file.

    Args:
        log: the run log directory.
        out_path: the MCAP file to write (replaced).
        force_block: force samples per ``/jaxpalp/force`` message (1: one per sample).
        make_surveyor: for a survey's log, builds its surveyor from the header
            (``jaxpalp.cli.survey.surveyor_of_header``): the ``/jaxpalp/survey_map``
            topic; None: no map.

    Returns:
        Messages written per topic.

    Raises:
        FileNotFoundError: no run log there.
        ValueError: another schema or version, a corrupt log, a recording that fails its
            name or SHA-256 check, a bad ``force_block``.
        jaxpalp.extras.MissingExtraError: the ``mcap`` package is not installed.
    """
    if isinstance(force_block, bool) or not isinstance(force_block, int) or force_block < 1:
        raise ValueError(f"force_block: expected an integer >= 1, got {force_block!r}")
    from jaxpalp.extras import import_extra

    Writer = import_extra("mcap.writer", "mcap").Writer
    header, records, _ = read_log(log)
    out_path = Path(out_path)
    tmp = out_path.with_name(out_path.name + ".tmp")
    try:
        with open(tmp, "wb") as fh:
            maps = _survey_maps(log, header, records, make_surveyor)
            out = _write(Writer(fh), log, header, records, force_block, maps)
        os.replace(tmp, out_path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return dict(out.counts)


def _survey_maps(log, header: dict, records: list[dict], make_surveyor) -> dict[int, bytes]:
    """{sequence: the ``/jaxpalp/survey_map`` message after that sweep} of a survey log
    (:func:`hw.view.survey.survey_map`, the live view's)."""
    from .view.survey import SURVEY_KIND, SurveyReplay, observed_sweeps, survey_map

    if make_surveyor is None or header.get("kind") != SURVEY_KIND:
        return {}
    replay = SurveyReplay(log, make_surveyor)
    out = {}
    for n in range(1, len(observed_sweeps(records)) + 1):
        m = survey_map(header, records, replay, n)
        out[m["sequence"]] = json.dumps(m, allow_nan=False).encode()
    return out


def _write(writer, log, header: dict, records: list[dict], force_block: int,
           maps: dict[int, bytes] | None = None) -> _Out:
    writer.start(profile="", library="jaxpalp")
    out = _Out(writer, force_block)
    t = float(header.get("created_unix_s") or 0.0)
    out.put("session", _ns(t), json.dumps(header, allow_nan=False).encode())
    for r in records:
        t = float(r.get("time_unix_s") or t)
        out.put(r["type"], _ns(t), json.dumps(r, allow_nan=False).encode())
        if maps and r["type"] in ("survey", "result"):
            # each map after its sweep's survey record (one a crash kept from the log: with
            # the next survey record, or the result)
            for q in sorted(q for q in maps if r["type"] == "result" or q <= r["sequence"]):
                out.put("survey_map", _ns(t), maps.pop(q))
        ref = r.get("recording") if r["type"] in ("sweep", "abort") else None
        if ref is not None:
            _streams(out, load_recording(log, ref), int(r["sequence"]), t)
    writer.finish()
    return out
