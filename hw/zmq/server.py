"""The reference rig server: any :class:`hw.rig.Rig` (a SimRig by default) served over the
ZeroMQ protocol of :mod:`hw.zmq.protocol`.

It is what a real rig's acquisition program implements (in C++ on the paper's rig), and
what the tests run on loopback to exercise the real transport end to end. One ROUTER
socket, one client request at a time; a sweep runs in a worker thread while the server
keeps answering and sends a heartbeat to the sweep's requester every ``heartbeat_s``.

Hostile input: every message is decoded under the wire's bounds (:func:`~hw.zmq.protocol.
decode`; frames larger than :data:`~hw.zmq.protocol.MAX_FRAME_BYTES` are refused by libzmq
through ``ZMQ_MAXMSGSIZE`` before they are read); every failure, of the message or of the
rig, becomes an ``error`` reply, and :meth:`RigServer.serve` counts and survives anything a
message can raise (:attr:`RigServer.faults`).

Sessions and limits: ``hello`` opens a session for its peer (a fresh cache; the client's
``limits``, if sent, combined with the server's own: the stricter of each applies, and
``welcome`` returns them). Every command is checked against the session's limits on the
rig's side (:func:`hw.safety.check_command`; ``set_stiffness`` against the stiffness
range, ``find_zero`` against the workspace; no motion while a sweep runs), and every
recording against its force limit before it is sent. Completed sweeps are cached per
session by command ``sequence`` (with the command itself: the same sequence with another
command is refused), so a retry never sweeps twice; a cached or running sweep is answered
only to the peer that asked for it.

Stop: a ``stop`` request aborts the running sweep (``rig.stop()``: retract to a safe
height) and the server stops it by itself when the sweep's client has sent nothing for
the session's ``watchdog_s`` (a client waiting for a sweep sends heartbeats) or the sweep
runs past its ``expected_s`` plus ``watchdog_s``.

The server stops by itself after ``idle_timeout_s`` without any request (if set), or on
:meth:`RigServer.stop`. Importing this module imports pyzmq (an ImportError naming the
``rig`` extra without it).
"""

from __future__ import annotations

import itertools
import json
import os
import threading
import time
from collections import OrderedDict
from collections.abc import Iterable

from ..rig import Rig, SweepCommand
from ..safety import (
    DEFAULT_SAFETY,
    SafetyAbort,
    SafetyLimits,
    check_command,
    force_exceedance,
    force_limit_detail,
    in_stiffness_range,
    stiffness_range_text,
)
from . import import_pyzmq
from .protocol import (
    DEFAULT_ENDPOINT,
    MAX_FRAME_BYTES,
    WireError,
    decode,
    encode,
    number,
    parse_header,
    recording_payload,
)

zmq = import_pyzmq()

#: Sessions the server remembers (least recently opened forgotten first) and completed
#: sweeps each caches (a retry is of the latest sweep).
MAX_SESSIONS = 8
CACHED_SWEEPS = 4
#: Approach, indentation and hold around the sweeping period, in ``expected_s`` (s).
SWEEP_OVERHEAD_S = 8.0


class RigServer:
    """Serve a rig over ZeroMQ.

    Args:
        rig: the rig to serve.
        endpoint: where to bind; ``tcp://127.0.0.1:*`` picks a free port (see
            :attr:`endpoint` after construction). Binds 127.0.0.1 by default.
        heartbeat_s: heartbeat period during a sweep (s).
        idle_timeout_s: stop after this long without a request (s); None: never.
        safety: the server's own limits (default: the rig's ``safety`` attribute if it
            has one, else :data:`hw.safety.DEFAULT_SAFETY`); a client's may only make
            them stricter.
        curve_secret_key, curve_public_key: the server's CurveZMQ key pair (Z85 bytes,
            from ``zmq.curve_keypair()``); both or neither.
        curve_allowed_clients: with CurveZMQ, the public keys (Z85) of the only clients
            allowed to connect, checked by a ZAP handler (``zmq.auth``) on the server's
            context; any other key's handshake is refused, so it gets no answer. None:
            any client holding the server's public key may connect (encryption only).
        context: a zmq.Context (default: a new one, terminated on stop).

    Raises:
        ValueError: half a key pair, allowed clients without CurveZMQ, a key that is not
            40 Z85 characters, or a bad ``heartbeat_s`` or ``safety``.

    Attributes:
        requests: messages received.
        faults: messages whose handling raised something unexpected (each answered with
            an ``error`` where it could be; the server went on).
        last_fault: the text of the last of them.
    """

    def __init__(self, rig: Rig, endpoint: str = DEFAULT_ENDPOINT, *, heartbeat_s: float = 0.5,
                 idle_timeout_s: float | None = None, safety: SafetyLimits | None = None,
                 curve_secret_key: bytes | None = None,
                 curve_public_key: bytes | None = None,
                 curve_allowed_clients: Iterable[bytes | str] | None = None,
                 context: zmq.Context | None = None):
        if (curve_secret_key is None) != (curve_public_key is None):
            raise ValueError("curve_secret_key/curve_public_key: expected both or neither")
        allowed = None
        if curve_allowed_clients is not None:
            if curve_secret_key is None:
                raise ValueError("curve_allowed_clients: expected a CurveZMQ server (give "
                                 "curve_secret_key / curve_public_key)")
            allowed = frozenset(_z85_key(k, "curve_allowed_clients") for k in
                                curve_allowed_clients)
        if not heartbeat_s > 0:
            raise ValueError(f"heartbeat_s: expected > 0 s, got {heartbeat_s!r}")
        if safety is None:
            safety = getattr(rig, "safety", DEFAULT_SAFETY)
        if not isinstance(safety, SafetyLimits):
            raise ValueError(f"safety: expected a SafetyLimits, got {type(safety).__name__}")
        self.rig = rig
        self.safety = safety
        self.heartbeat_s = float(heartbeat_s)
        self.idle_timeout_s = idle_timeout_s
        self._own_ctx = context is None
        self._ctx = context or zmq.Context()
        self._auth = None
        if allowed is not None:
            from zmq.auth.thread import ThreadAuthenticator

            self._auth = ThreadAuthenticator(self._ctx)
            self._auth.start()
            self._auth.configure_curve_callback("*", _AllowedKeys(allowed))
        self._sock = self._ctx.socket(zmq.ROUTER)
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.setsockopt(zmq.MAXMSGSIZE, MAX_FRAME_BYTES)
        if curve_secret_key is not None:
            self._sock.curve_secretkey = curve_secret_key
            self._sock.curve_publickey = curve_public_key
            self._sock.curve_server = True
        try:
            self._sock.bind(endpoint)
        except BaseException:
            self._sock.close(0)
            if self._auth is not None:
                self._auth.stop()
            raise
        self.endpoint = self._sock.getsockopt_string(zmq.LAST_ENDPOINT)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._sessions: OrderedDict[bytes, dict] = OrderedDict()
        self._session_ids = itertools.count(1)
        self._job: dict | None = None
        self.requests = 0
        self.faults = 0
        self.last_fault = ""

    # -- lifecycle -----------------------------------------------------------------------

    def start(self) -> RigServer:
        """Serve in a background thread (returns self)."""
        self._thread = threading.Thread(target=self.serve, name="jaxpalp-rig-server",
                                        daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop serving and release the socket (idempotent)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)

    def __enter__(self) -> RigServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- the loop ------------------------------------------------------------------------

    def serve(self) -> None:
        """Serve until :meth:`stop` or the idle timeout. Nothing a message can raise ends
        it: an unexpected exception is counted in :attr:`faults` and the loop goes on."""
        last = time.monotonic()
        try:
            while not self._stop.is_set():
                try:
                    if self._sock.poll(20):
                        frames = self._sock.recv_multipart(copy=True)
                        last = time.monotonic()
                        self._handle(frames[0], frames[1:])
                    self._service_job()
                except zmq.ContextTerminated:
                    break
                except Exception as e:  # noqa: BLE001 - the server must outlive any message
                    self.faults += 1
                    self.last_fault = f"{type(e).__name__}: {str(e)[:200]}"
                if (self.idle_timeout_s is not None and self._job is None
                        and time.monotonic() - last > self.idle_timeout_s):
                    break
        finally:
            self._abandon_job("the server stopped")
            self._sock.close(0)
            if self._auth is not None:
                self._auth.stop()
            if self._own_ctx:
                self._ctx.term()

    def _send(self, peer: bytes, frames: list[bytes]) -> None:
        try:
            self._sock.send_multipart([peer, *frames], flags=zmq.NOBLOCK)
        except zmq.Again:  # the peer does not read: drop, as a ROUTER does
            pass

    def _reply(self, peer: bytes, kind: str, mid: int, arrays=None, **fields) -> None:
        """Send a reply; one that cannot be encoded (e.g. a rig's NaN) becomes an error."""
        try:
            frames = encode(kind, mid, arrays, **fields)
        except ValueError as e:
            frames = encode("error", mid, message=f"rig: reply {kind!r} not encodable: {e}")
        self._send(peer, frames)

    def _handle(self, peer: bytes, frames: list[bytes]) -> None:
        self.requests += 1
        try:
            header, _ = decode(frames)
        except WireError as e:
            self._reply(peer, "error", _request_id(frames), message=f"bad request: {e}")
            return
        mid, kind = header["id"], header["type"]
        job = self._job
        if job is not None and job["peer"] == peer:
            job["heard"] = time.monotonic()  # the sweep's client is alive
        try:
            self._dispatch(peer, mid, kind, header)
        except SafetyAbort as e:
            self._reply(peer, "abort", mid, cause=e.cause, detail=e.detail, recording=None)
        except (KeyError, TypeError) as e:
            self._reply(peer, "error", mid, message=f"request field missing or bad: {e}")
        except ValueError as e:
            self._reply(peer, "error", mid, message=str(e))
        except Exception as e:  # noqa: BLE001 - a rig fault, reported to the client
            self._reply(peer, "error", mid, message=f"rig fault: {type(e).__name__}: {e}")

    def _session(self, peer: bytes, kind: str) -> dict:
        s = self._sessions.get(peer)
        if s is None:
            raise ValueError(f"{kind}: expected a hello first (no session for this client)")
        return s

    def _dispatch(self, peer: bytes, mid: int, kind: str, header: dict) -> None:
        if kind == "hello":
            self._reply(peer, "welcome", mid, **self._hello(peer, header))
        elif kind == "status":
            self._reply(peer, "status", mid, status=self.rig.status().to_dict())
        elif kind == "heartbeat":
            self._reply(peer, "heartbeat", mid)
        elif kind == "stop":
            self._reply(peer, "stopped", mid, **self._apply_stop(
                f"requested by the client ({str(header.get('reason', ''))[:80]})"))
        elif kind == "find_zero":
            limits = self._session(peer, kind)["limits"]
            self._refuse_motion_while_sweeping(kind)
            x, y = number(header, "x_mm"), number(header, "y_mm")
            for axis, v, (a, b) in (("x", x, limits.x_range_mm), ("y", y, limits.y_range_mm)):
                if not a <= v <= b:
                    raise SafetyAbort("workspace", f"find_zero {axis}: expected within "
                                                   f"[{a}, {b}] mm, got {v:.3f} mm")
            self._reply(peer, "zero", mid, zero_mm=float(self.rig.find_zero(x, y)))
        elif kind == "set_stiffness":
            limits = self._session(peer, kind)["limits"]
            self._refuse_motion_while_sweeping(kind)
            k = number(header, "stiffness_nm_per_rad")
            if not in_stiffness_range(k, limits):
                raise SafetyAbort("stiffness", f"{stiffness_range_text(limits)}, got {k}")
            self._reply(peer, "ack", mid,
                        stiffness_nm_per_rad=float(self.rig.set_stiffness(k)))
        elif kind == "sweep":
            self._start_sweep(peer, mid, header)
        else:
            raise ValueError(f"type: expected a request type, got {kind!r}")

    def _hello(self, peer: bytes, header: dict) -> dict:
        """Open (or reopen) the peer's session: a fresh cache, the stricter limits."""
        limits = self.safety
        if header.get("limits") is not None:
            try:
                limits = self.safety.stricter(SafetyLimits.from_dict(header["limits"]))
            except (TypeError, ValueError) as e:
                raise ValueError(f"hello.limits: {e}") from None
        session = {"id": f"{os.getpid()}-{next(self._session_ids)}", "limits": limits,
                   "cache": OrderedDict()}
        self._sessions.pop(peer, None)
        self._sessions[peer] = session
        while len(self._sessions) > MAX_SESSIONS:
            self._sessions.popitem(last=False)
        return {"rig": self.rig.describe(), "session": session["id"],
                "limits": limits.to_dict()}

    def _refuse_motion_while_sweeping(self, kind: str) -> None:
        if self._job is not None:
            raise ValueError(f"rig: busy with sweep {self._job['sequence']}; expected "
                             f"{kind} between sweeps")

    def _apply_stop(self, reason: str) -> dict:
        """Stop the running sweep (if any) and retract; the fields of ``stopped``."""
        job = self._job
        if job is not None and job["stopped"] is None:
            job["stopped"] = reason
        stop = getattr(self.rig, "stop", None)
        if callable(stop):
            stop()
        return {"sweeping": None if job is None else job["sequence"],
                "detail": "probe retracted" if callable(stop) else
                "this rig has no stop: it ends its sweep by itself"}

    def _start_sweep(self, peer: bytes, mid: int, header: dict) -> None:
        session = self._session(peer, "sweep")
        cmd = SweepCommand.from_dict(header["command"])
        key = json.dumps(cmd.to_dict(), sort_keys=True)
        cached = session["cache"].get(cmd.sequence)
        if cached is not None:  # a retry of a finished sweep: answer from this session's cache
            if cached[0] != key:
                raise ValueError(f"command.sequence: {cmd.sequence} was already swept in "
                                 "this session with another command; expected a new sequence")
            self._send(peer, _reply_with_id(cached[1], mid))
            return
        job = self._job
        if job is not None:
            if job["peer"] == peer and job["key"] == key:  # a retry while sweeping
                job["id"] = mid
                self._reply(peer, "ack", mid, expected_s=job["expected_s"])
                return
            raise ValueError(f"rig: busy with sweep {job['sequence']}; expected one sweep "
                             "at a time")
        limits = session["limits"]
        check_command(cmd, limits)
        expected = cmd.duration_s + SWEEP_OVERHEAD_S
        now = time.monotonic()
        job = {"sequence": cmd.sequence, "key": key, "peer": peer, "id": mid,
               "session": session, "expected_s": expected, "done": threading.Event(),
               "reply": None, "beat": now, "heard": now, "started": now, "stopped": None}

        def work():
            try:
                rec = self.rig.sweep(cmd)
                i = force_exceedance(rec, limits)
                if i is not None:  # the session's limit, stricter than the rig's own
                    stop = getattr(self.rig, "stop", None)
                    if callable(stop):
                        stop()
                    raise SafetyAbort("force_limit", f"{force_limit_detail(rec, limits, i)} "
                                      "(checked by the server on the recording)", rec)
                meta, arrays = recording_payload(rec)
                job["reply"] = ("sweep_data", arrays, {"recording": meta})
            except SafetyAbort as e:
                meta, arrays = (None, None) if e.recording is None else recording_payload(
                    e.recording)
                job["reply"] = ("abort", arrays,
                                {"cause": e.cause, "detail": e.detail, "recording": meta})
            except Exception as e:  # noqa: BLE001 - reported to the client as an error
                job["reply"] = ("error", None, {"message": f"{type(e).__name__}: {e}"})
            job["done"].set()

        self._job = job
        self._reply(peer, "ack", mid, expected_s=expected)
        threading.Thread(target=work, name=f"sweep-{cmd.sequence}", daemon=True).start()

    def _service_job(self) -> None:
        job = self._job
        if job is None:
            return
        now = time.monotonic()
        if job["done"].is_set():
            kind, arrays, fields = job["reply"]
            if job["stopped"] is not None and kind == "sweep_data":  # a rig without stop
                kind, arrays, fields = "abort", None, {
                    "cause": "stop", "detail": f"sweep {job['sequence']} stopped: "
                    f"{job['stopped']}", "recording": None}
            elif job["stopped"] is not None and kind == "abort" and fields["cause"] == "stop":
                fields = {**fields, "detail": f"{fields['detail']} ({job['stopped']})"}
            try:
                frames = encode(kind, job["id"], arrays, **fields)
            except ValueError as e:
                kind = "error"
                frames = encode("error", job["id"], message=f"rig: reply not encodable: {e}")
            if kind == "sweep_data":
                cache = job["session"]["cache"]
                cache[job["sequence"]] = (job["key"], frames)
                while len(cache) > CACHED_SWEEPS:
                    cache.popitem(last=False)
            self._job = None
            self._send(job["peer"], frames)
            return
        watchdog = job["session"]["limits"].watchdog_s
        if job["stopped"] is None:
            if now - job["heard"] > watchdog:
                self._apply_stop(f"watchdog: its client sent nothing for {watchdog} s")
            elif now - job["started"] > job["expected_s"] + watchdog:
                self._apply_stop(f"watchdog: not finished within its {job['expected_s']:.1f} "
                                 f"s + watchdog {watchdog} s")
        if now - job["beat"] >= self.heartbeat_s:
            job["beat"] = now
            self._reply(job["peer"], "heartbeat", job["id"], sweeping=job["sequence"])

    def _abandon_job(self, reason: str) -> None:
        if self._job is not None and not self._job["done"].is_set():
            try:
                self._apply_stop(reason)
            except Exception:  # noqa: BLE001, S110 - best effort on the way out
                pass


def _z85_key(key: bytes | str, name: str) -> bytes:
    """A CurveZMQ public key as 40 Z85 bytes (``ValueError`` naming ``name`` otherwise)."""
    from zmq.utils import z85

    k = key.encode() if isinstance(key, str) else key
    if not isinstance(k, bytes) or len(k) != 40:
        raise ValueError(f"{name}: expected CurveZMQ public keys of 40 Z85 characters, got "
                         f"{key!r}")
    try:
        z85.decode(k)
    except (ValueError, KeyError, IndexError):
        raise ValueError(f"{name}: {key!r} is not Z85 text") from None
    return k


class _AllowedKeys:
    """ZAP credentials provider: a CURVE client is allowed when its key is in the set."""

    def __init__(self, keys: frozenset[bytes]):
        self.keys = keys

    def callback(self, domain: str, key: bytes) -> bool:
        return key in self.keys


def _request_id(frames: list[bytes]) -> int:
    """The id of a request that failed to decode, when its header still names one (the
    client can then match the error to its request), else -1."""
    try:
        mid = parse_header(frames[0]).get("id") if frames else None
    except WireError:
        return -1
    return mid if type(mid) is int and -(1 << 63) <= mid < (1 << 63) else -1


def _reply_with_id(frames: list[bytes], mid: int) -> list[bytes]:
    """A cached reply re-addressed to another request id."""
    header = json.loads(frames[0].decode())
    header["id"] = int(mid)
    return [json.dumps(header).encode(), *frames[1:]]
