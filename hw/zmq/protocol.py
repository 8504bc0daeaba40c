"""The rig wire protocol over ZeroMQ: message schema ``jaxpalp.rig``, version 1.

Transport: the rig's acquisition program binds a ROUTER socket (default
``tcp://127.0.0.1:5555``); jaxpalp connects a DEALER. Every message, either way, is a
multipart message::

    frame 0      JSON header (UTF-8 object): {"schema": "jaxpalp.rig", "version": 1,
                 "id": <int request id>, "type": <message type>, ...fields}
    frames 1..n  raw numeric arrays, C order, little-endian, described in order by the
                 header's "arrays": [{"name": str, "dtype": "<f8" | "<f4" | "<i4" | ...,
                 "shape": [int, ...]}, ...] (absent: no array frames)

Requests (client -> rig) and their replies (rig -> client, same "id"):

=================  ========================================  ===========================
request "type"     fields                                    reply "type" and fields
=================  ========================================  ===========================
``hello``          ``client`` (str), ``limits`` (optional:   ``welcome``: ``rig`` (the
                   SafetyLimits as a dict)                   rig's description),
                                                             ``session`` (str),
                                                             ``limits`` (those applied:
                                                             the stricter of the rig's
                                                             and the client's)
``status``         -                                         ``status``: ``status``
                                                             (RigStatus as a dict)
``heartbeat``      -                                         ``heartbeat``
``find_zero``      ``x_mm``, ``y_mm``                        ``zero``: ``zero_mm``
``set_stiffness``  ``stiffness_nm_per_rad``                  ``ack``: ``stiffness_nm_
                                                             per_rad`` (as set)
``sweep``          ``command`` (SweepCommand as a dict)      ``ack`` at once
                                                             (``expected_s``), then
                                                             ``heartbeat`` every
                                                             ``heartbeat_s`` while
                                                             sweeping, then ``sweep_data``
                                                             or ``abort``
``stop``           ``reason`` (str)                          ``stopped``: ``sweeping``
                                                             (the sequence stopped, or
                                                             null), ``detail``
=================  ========================================  ===========================

``sweep_data`` carries ``recording``: the SweepRecording's metadata (``direction``,
``stiffness_nm_per_rad`` and the keys of :meth:`SweepRecording.metadata`), and its streams
as array frames named like :meth:`SweepRecording.arrays` (``force_time``, ``force``,
``indentation``, ``position_time``, ``x``, ``y``, ``tactile_time``, ``tactile``,
``taxel_positions``; absent optional streams are omitted). ``abort`` carries ``cause``
(one of :data:`hw.safety.ABORT_CAUSES`) and ``detail``, and the partial recording the same way
when there is one (``recording`` null otherwise); it also answers a ``find_zero``,
``set_stiffness`` or ``sweep`` outside the session's limits. Any request can be answered
by ``error``: ``message`` (a malformed request, a bad field, a rig fault; ``id`` -1 when
the request's id could not be read). A session begins with ``hello``: the other motion
requests of a client without one are refused.

Bounds (:func:`decode`, checked before the part they bound is read): at most
:data:`MAX_ARRAYS` + 1 frames; a header of at most :data:`MAX_HEADER_BYTES` (the sockets
set ``ZMQ_MAXMSGSIZE`` = :data:`MAX_FRAME_BYTES`, so libzmq drops a peer that sends a
larger frame before it is in memory), JSON nested at most :data:`MAX_JSON_DEPTH` deep,
integers of at most :data:`MAX_INT_DIGITS` digits, no NaN / Infinity (nor a literal that
overflows to one); ``id`` an int64 (not a boolean); each array a name string of at most
:data:`MAX_NAME_CHARS` characters, a wire dtype, at most :data:`MAX_DIMS` non-negative
integer dimensions whose product (in Python integers) stays within
:data:`MAX_ARRAY_BYTES`, and exactly that many bytes.

Timing: the client waits ``timeout_s`` for each reply (heartbeats count as replies during a
sweep) but ends a sweep with an ``abort`` of cause "watchdog" when it is not finished
``watchdog_s`` after the ``expected_s`` of its ``ack`` (an ``expected_s`` is believed up to
the command's sweeping period plus a bound; before the ack the watchdog counts from that
bound), beating or not, and then sends ``stop``; it also sends ``stop`` on a reply timeout
during a sweep and on Ctrl-C. While it waits for a sweep it sends ``heartbeat`` requests;
the rig stops a sweep by itself when its client has sent nothing for ``watchdog_s``, or when
the sweep runs past its ``expected_s`` plus ``watchdog_s``. The client retries an
unanswered request ``retries`` times with the same id; the rig answers a repeated ``sweep``
of the same session (same sequence and command) from that session's cache instead of
moving again, so a retry never sweeps twice; ``hello`` starts a new session with an empty
cache, and a cached or running sweep is answered only to the client that asked for it.

Security: the rig binds 127.0.0.1 by default. For a rig on another host use CurveZMQ:
the rig holds a secret key (``zmq.curve_keypair()``, Z85 text), the client the rig's public
key and its own pair; all traffic is then encrypted. Clients are authenticated when the rig
runs a ZAP handler with the public keys it accepts (``RigServer(curve_allowed_clients=...)``,
``jaxpalp rig-server --curve-clients FILE``); without one, any client that holds the rig's
public key may connect. ``jaxpalp rig-server`` refuses an endpoint that is not loopback
without both (``--insecure`` overrides), and a key file that others may read.

The message set grew (``stop`` / ``stopped``, ``hello.limits``, ``welcome.session`` /
``limits``) without a version change: each addition is optional for the other side (a
rig that does not know ``stop`` answers it with an ``error``, which the client tolerates).
"""

from __future__ import annotations

import json
import math

import numpy as np

from jaxpalp.jsonio import JSONBoundsError, JSONSyntaxError, loads
from jaxpalp.recording import SweepRecording

WIRE_SCHEMA = "jaxpalp.rig"
WIRE_VERSION = 1
REQUEST_TYPES = ("hello", "status", "heartbeat", "find_zero", "set_stiffness", "sweep", "stop")
REPLY_TYPES = ("welcome", "status", "heartbeat", "zero", "ack", "sweep_data", "abort", "error",
               "stopped")
#: Array dtypes allowed on the wire.
WIRE_DTYPES = ("<f8", "<f4", "<i8", "<i4", "|u1", "|b1")
#: Largest accepted header (bytes) and array frame count.
MAX_HEADER_BYTES = 1 << 20
MAX_ARRAYS = 32
#: Largest accepted array: dimensions, and bytes of one array frame.
MAX_DIMS = 8
MAX_ARRAY_BYTES = 64 << 20
#: The sockets' ZMQ_MAXMSGSIZE (bytes): libzmq drops the connection of a peer that sends
#: a larger frame before it is read into memory.
MAX_FRAME_BYTES = max(MAX_HEADER_BYTES, MAX_ARRAY_BYTES)
#: Deepest accepted nesting of the JSON header, longest integer literal (digits) and
#: longest array name (characters).
MAX_JSON_DEPTH = 16
MAX_INT_DIGITS = 20
MAX_NAME_CHARS = 64
DEFAULT_ENDPOINT = "tcp://127.0.0.1:5555"
#: Stream names of a recording on the wire (those of SweepRecording.arrays()).
STREAMS = ("force_time", "force", "indentation", "position_time", "x", "y", "tactile_time",
           "tactile", "taxel_positions")
_INT64 = 1 << 63


class WireError(ValueError):
    """A message that is not protocol version 1 (the text names what is wrong)."""


def encode(msg_type: str, msg_id: int, arrays: dict[str, np.ndarray] | None = None,
           **fields) -> list[bytes]:
    """The frames of one message (header + array frames).

    Raises:
        WireError: an array of a dtype not on the wire.
        ValueError: a field that is not JSON (NaN and infinities included).
    """
    header = {"schema": WIRE_SCHEMA, "version": WIRE_VERSION, "id": int(msg_id),
              "type": msg_type, **fields}
    frames: list[bytes] = []
    if arrays:
        specs = []
        for name, a in arrays.items():
            a = np.asarray(a)
            a = a.astype(a.dtype.newbyteorder("<")) if a.dtype.byteorder == ">" else a
            dt = a.dtype.str
            if dt not in WIRE_DTYPES:
                raise WireError(f"arrays[{name!r}].dtype: expected one of {WIRE_DTYPES}, got {dt}")
            specs.append({"name": name, "dtype": dt, "shape": list(a.shape)})
            frames.append(np.ascontiguousarray(a).tobytes())
        header["arrays"] = specs
    return [json.dumps(header, allow_nan=False).encode()] + frames


def parse_header(raw: bytes) -> dict:
    """The JSON object of a header frame, under the wire's bounds (size, nesting, integer
    length, finite numbers: :func:`jaxpalp.jsonio.loads`); :class:`WireError` naming what
    is wrong otherwise."""
    try:
        header = loads(raw, "header", max_bytes=MAX_HEADER_BYTES, max_depth=MAX_JSON_DEPTH,
                       max_int_digits=MAX_INT_DIGITS)
    except JSONSyntaxError:
        raise WireError(f"header: expected a UTF-8 JSON object, got {bytes(raw[:40])!r}") \
            from None
    except JSONBoundsError as e:
        raise WireError(str(e)) from None
    if not isinstance(header, dict):
        raise WireError(f"header: expected a JSON object, got {type(header).__name__}")
    return header


def _array_spec(spec) -> tuple[str, str, tuple[int, ...], int]:
    """(name, dtype, shape, bytes) of one array description, strictly typed."""
    if not isinstance(spec, dict) or set(spec) != {"name", "dtype", "shape"}:
        raise WireError(f"header.arrays: expected objects of exactly name/dtype/shape, got "
                        f"{str(spec)[:80]}")
    name, dt, shape = spec["name"], spec["dtype"], spec["shape"]
    if not isinstance(name, str) or not 0 < len(name) <= MAX_NAME_CHARS:
        raise WireError(f"header.arrays.name: expected a string of 1 to {MAX_NAME_CHARS} "
                        f"characters, got {str(name)[:80]!r}")
    if not isinstance(dt, str) or dt not in WIRE_DTYPES:
        raise WireError(f"arrays[{name!r}].dtype: expected one of {WIRE_DTYPES}, got "
                        f"{str(dt)[:40]!r}")
    if (not isinstance(shape, list) or len(shape) > MAX_DIMS
            or not all(type(s) is int and s >= 0 for s in shape)):
        raise WireError(f"arrays[{name!r}].shape: expected at most {MAX_DIMS} integers >= 0, "
                        f"got {str(shape)[:80]}")
    n = np.dtype(dt).itemsize
    for s in shape:  # Python integers: no wrap-around; stop as soon as past the cap
        n *= s
        if n > MAX_ARRAY_BYTES:
            raise WireError(f"arrays[{name!r}].shape: expected at most {MAX_ARRAY_BYTES} "
                            f"bytes, {shape} {dt} is more")
    return name, dt, tuple(shape), n


def decode(frames: list[bytes]) -> tuple[dict, dict[str, np.ndarray]]:
    """Parse and validate one message: (header, arrays by name).

    Every bound is checked before the part it bounds is read: the frame count, the
    header's size, its nesting, integer length and numbers (NaN / Infinity refused), the
    id (an integer, not a boolean, within int64), the type, and each array's description
    (a name string, a wire dtype, at most :data:`MAX_DIMS` integer dimensions, at most
    :data:`MAX_ARRAY_BYTES`) against its frame.

    Raises:
        WireError: naming the field, for garbage, another schema or version, or array
            frames that do not match their description.
    """
    if not isinstance(frames, list | tuple) or not frames:
        raise WireError("message: expected at least a header frame, got none")
    if len(frames) > MAX_ARRAYS + 1:
        raise WireError(f"message: expected at most {MAX_ARRAYS + 1} frames, got {len(frames)}")
    header = parse_header(frames[0])
    if header.get("schema") != WIRE_SCHEMA:
        raise WireError(f"header.schema: expected {WIRE_SCHEMA!r}, got "
                        f"{str(header.get('schema'))[:40]!r}")
    v = header.get("version")
    if type(v) is not int or v != WIRE_VERSION:
        raise WireError(f"header.version: expected {WIRE_VERSION}, got {str(v)[:40]}")
    mid = header.get("id")
    if type(mid) is not int or not -_INT64 <= mid < _INT64:
        raise WireError(f"header.id: expected an int64, got {str(mid)[:40]}")
    kind = header.get("type")
    if not isinstance(kind, str) or kind not in REQUEST_TYPES + REPLY_TYPES:
        raise WireError(f"header.type: expected one of {REQUEST_TYPES + REPLY_TYPES}, got "
                        f"{str(kind)[:40]!r}")
    specs = header.get("arrays", [])
    if not isinstance(specs, list) or len(specs) > MAX_ARRAYS:
        raise WireError(f"header.arrays: expected a list of at most {MAX_ARRAYS} specs")
    if len(specs) != len(frames) - 1:
        raise WireError(f"header.arrays: expected {len(specs)} array frames as described, got "
                        f"{len(frames) - 1}")
    arrays = {}
    for spec, frame in zip(specs, frames[1:], strict=True):
        name, dt, shape, n = _array_spec(spec)
        if name in arrays:
            raise WireError(f"arrays[{name!r}]: expected once, described twice")
        if len(frame) != n:
            raise WireError(f"arrays[{name!r}]: expected {n} bytes for shape {list(shape)} "
                            f"{dt}, got {len(frame)}")
        arrays[name] = np.frombuffer(bytes(frame), dtype=dt).reshape(shape)
    return header, arrays


def number(header: dict, name: str) -> float:
    """A header field that must be a finite JSON number (not a boolean), as a float."""
    v = header.get(name)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise WireError(f"{header.get('type')}.{name}: expected a finite number, got "
                        f"{str(v)[:40]}")
    return float(v)


def recording_payload(rec: SweepRecording) -> tuple[dict, dict[str, np.ndarray]]:
    """(metadata, arrays) of a recording for a ``sweep_data`` / ``abort`` message."""
    meta = {"direction": rec.direction, "stiffness_nm_per_rad": float(rec.stiffness),
            **rec.metadata()}
    arrays = {k: np.asarray(v) for k, v in rec.arrays().items() if v is not None}
    return meta, arrays


def recording_from_payload(meta: dict, arrays: dict[str, np.ndarray]) -> SweepRecording:
    """Rebuild (and validate) a recording received on the wire."""
    if not isinstance(meta, dict):
        raise WireError("recording: expected a JSON object of metadata")
    meta = dict(meta)
    try:
        direction = meta.pop("direction")
        stiffness = meta.pop("stiffness_nm_per_rad")
    except KeyError as e:
        raise WireError(f"recording.{e.args[0]}: expected in the metadata, missing") from None
    unknown = set(arrays) - set(STREAMS)
    if unknown:
        raise WireError(f"arrays: unknown streams {sorted(unknown)}; expected {list(STREAMS)}")
    for k in ("force_time", "force", "position_time", "x", "y"):
        if k not in arrays:
            raise WireError(f"arrays[{k!r}]: expected in sweep data, missing")
    try:
        return SweepRecording.from_arrays(
            direction=direction, stiffness=stiffness,
            **{k: np.array(v, np.float64) for k, v in arrays.items()}, **meta)
    except Exception as e:  # noqa: BLE001 - whatever the peer sent: a protocol error
        raise WireError(f"recording: {type(e).__name__}: {e}") from None
