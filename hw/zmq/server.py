"""The reference rig server: any :class:`hw.rig.Rig` (a SimRig by default) served over the
ZeroMQ protocol of :mod:`hw.zmq.protocol`.

It is what a real rig's acquisition program implements (in C++ on the paper's rig), and
what the tests run on loopback to exercise the real transport end to end. One ROUTER
socket, one client request at a time; a sweep runs in a worker thread while the server
keeps answering and sends a heartbeat to the sweep's requester every ``heartbeat_s``.
Completed sweeps are cached by command ``sequence`` so a client's retry never sweeps
twice. The server stops by itself after ``idle_timeout_s`` without any request (if set),
or on :meth:`RigServer.stop`. Every request is answered by one function,
:meth:`RigServer._handle`. Importing this module imports pyzmq (an ImportError naming
the ``rig`` extra without it).
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterable

from ..rig import Rig, SweepCommand
from ..safety import SafetyAbort
from . import import_pyzmq
from .protocol import DEFAULT_ENDPOINT, WireError, decode, encode, recording_payload

zmq = import_pyzmq()


class RigServer:
    """Serve a rig over ZeroMQ.

    Args:
        rig: the rig to serve.
        endpoint: where to bind; ``tcp://127.0.0.1:*`` picks a free port (see
            :attr:`endpoint` after construction). Binds 127.0.0.1 by default.
        heartbeat_s: heartbeat period during a sweep (s).
        idle_timeout_s: stop after this long without a request (s); None: never.
        curve_secret_key, curve_public_key: the server's CurveZMQ key pair (Z85 bytes,
            from ``zmq.curve_keypair()``); both or neither.
        curve_allowed_clients: with CurveZMQ, the public keys (Z85) of the only clients
            allowed to connect, checked by a ZAP handler (``zmq.auth``) on the server's
            context; any other key's handshake is refused, so it gets no answer. None:
            any client holding the server's public key may connect (encryption only).
        context: a zmq.Context (default: a new one, terminated on stop).

    Raises:
        ValueError: half a key pair, allowed clients without CurveZMQ, a key that is not
            40 Z85 characters, or a bad ``heartbeat_s``.
    """

    def __init__(self, rig: Rig, endpoint: str = DEFAULT_ENDPOINT, *, heartbeat_s: float = 0.5,
                 idle_timeout_s: float | None = None, curve_secret_key: bytes | None = None,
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
        self.rig = rig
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
        self._cache: dict[int, list[bytes]] = {}
        self._job: dict | None = None
        self.requests = 0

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
        """Serve until :meth:`stop` or the idle timeout."""
        last = time.monotonic()
        try:
            while not self._stop.is_set():
                if self._sock.poll(20):
                    frames = self._sock.recv_multipart()
                    last = time.monotonic()
                    self._handle(frames[0], frames[1:])
                self._service_job()
                if (self.idle_timeout_s is not None and self._job is None
                        and time.monotonic() - last > self.idle_timeout_s):
                    break
        finally:
            self._sock.close(0)
            if self._auth is not None:
                self._auth.stop()
            if self._own_ctx:
                self._ctx.term()

    def _send(self, peer: bytes, frames: list[bytes]) -> None:
        self._sock.send_multipart([peer, *frames])

    def _handle(self, peer: bytes, frames: list[bytes]) -> None:
        self.requests += 1
        try:
            header, _ = decode(frames)
        except WireError as e:
            self._send(peer, encode("error", -1, message=f"bad request: {e}"))
            return
        mid, kind = header["id"], header["type"]
        try:
            if kind == "hello":
                self._send(peer, encode("welcome", mid, rig=self.rig.describe()))
            elif kind == "status":
                self._send(peer, encode("status", mid, status=self.rig.status().to_dict()))
            elif kind == "heartbeat":
                self._send(peer, encode("heartbeat", mid))
            elif kind == "find_zero":
                z = self.rig.find_zero(float(header["x_mm"]), float(header["y_mm"]))
                self._send(peer, encode("zero", mid, zero_mm=float(z)))
            elif kind == "set_stiffness":
                if self._job is not None:
                    raise ValueError("rig: busy sweeping; expected set_stiffness between sweeps")
                k = self.rig.set_stiffness(float(header["stiffness_nm_per_rad"]))
                self._send(peer, encode("ack", mid, stiffness_nm_per_rad=float(k)))
            elif kind == "sweep":
                self._start_sweep(peer, mid, header)
            else:
                raise ValueError(f"type: expected a request type, got {kind!r}")
        except (KeyError, TypeError) as e:
            self._send(peer, encode("error", mid, message=f"request field missing or bad: {e}"))
        except ValueError as e:
            self._send(peer, encode("error", mid, message=str(e)))

    def _start_sweep(self, peer: bytes, mid: int, header: dict) -> None:
        cmd = SweepCommand.from_dict(header["command"])
        if cmd.sequence in self._cache:  # a retry of a finished sweep: answer from cache
            self._send(peer, _reply_with_id(self._cache[cmd.sequence], mid))
            return
        if self._job is not None:
            if self._job["sequence"] == cmd.sequence:  # a retry while sweeping
                self._job.update(peer=peer, id=mid)
                self._send(peer, encode("ack", mid, expected_s=self._job["expected_s"]))
                return
            raise ValueError(f"rig: busy with sweep {self._job['sequence']}; expected one "
                             "sweep at a time")
        expected = cmd.duration_s + 8.0  # approach, indentation, hold
        job = {"sequence": cmd.sequence, "peer": peer, "id": mid, "expected_s": expected,
               "done": threading.Event(), "reply": None, "beat": time.monotonic()}

        def work():
            try:
                rec = self.rig.sweep(cmd)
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
        self._send(peer, encode("ack", mid, expected_s=expected))
        threading.Thread(target=work, name=f"sweep-{cmd.sequence}", daemon=True).start()

    def _service_job(self) -> None:
        job = self._job
        if job is None:
            return
        if job["done"].is_set():
            kind, arrays, fields = job["reply"]
            frames = encode(kind, job["id"], arrays, **fields)
            if kind != "error":
                self._cache[job["sequence"]] = frames
            self._send(job["peer"], frames)
            self._job = None
        elif time.monotonic() - job["beat"] >= self.heartbeat_s:
            job["beat"] = time.monotonic()
            self._send(job["peer"], encode("heartbeat", job["id"], sweeping=job["sequence"]))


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


def _reply_with_id(frames: list[bytes], mid: int) -> list[bytes]:
    """A cached reply re-addressed to another request id."""
    header = json.loads(frames[0].decode())
    header["id"] = int(mid)
    return [json.dumps(header).encode(), *frames[1:]]
