"""ZmqRig: a rig on the other end of a ZeroMQ connection (protocol :mod:`hw.zmq.protocol`).

Implements :class:`hw.rig.Rig` with timeouts, retries and a watchdog: each request waits
``timeout_s`` for its reply, a sweep's heartbeats keep it alive, and an unanswered request
is re-sent (same id) up to ``retries`` times before :class:`hw.errors.RigTimeout`. Heartbeats
alone cannot keep a sweep alive for ever: a sweep not finished ``watchdog_s`` after the
duration the rig announced in its ``ack`` (``expected_s``) raises
:class:`hw.safety.SafetyAbort` with cause "watchdog" (a rig that beats but never finishes
may be stuck pressing into the tissue). A reply that is not protocol version 1 (garbage
frames, another schema or version) raises :class:`hw.errors.RigProtocolError`; a rig-side
``error`` raises :class:`hw.errors.RigError`; an ``abort`` raises :class:`hw.safety.SafetyAbort`
with its cause. Importing this module imports pyzmq (an ImportError naming
the ``rig`` extra without it).
"""

from __future__ import annotations

import itertools
import math
import time

from jaxpalp.recording import SweepRecording

from ..errors import RigError, RigProtocolError, RigTimeout
from ..rig import RigStatus, SweepCommand
from ..safety import ABORT_CAUSES, DEFAULT_SAFETY, SafetyAbort
from . import import_pyzmq
from .protocol import (
    DEFAULT_ENDPOINT,
    WIRE_VERSION,
    WireError,
    decode,
    encode,
    recording_from_payload,
)

zmq = import_pyzmq()


class ZmqRig:
    """A networked rig.

    Args:
        endpoint: the rig server's endpoint (default ``tcp://127.0.0.1:5555``).
        timeout_s: reply / heartbeat timeout (s) of each request.
        retries: re-sends of an unanswered request before RigTimeout.
        watchdog_s: a sweep must end within the rig's announced ``expected_s`` plus this
            (s), heartbeats or not (``hw.safety.SafetyLimits.watchdog_s``, 10 s by default);
            None: no bound beyond the heartbeats.
        curve_server_key: the server's CurveZMQ public key (Z85) to encrypt the link;
            with it, ``curve_keypair`` (public, secret) of this client (default: a fresh
            ``zmq.curve_keypair()``).
        context: a zmq.Context (default: the process's shared instance).

    Raises:
        RigTimeout, RigProtocolError: the handshake (``hello``) failed.
    """

    kind = "zmq"

    def __init__(self, endpoint: str = DEFAULT_ENDPOINT, *, timeout_s: float = 5.0,
                 retries: int = 2, watchdog_s: float | None = DEFAULT_SAFETY.watchdog_s,
                 curve_server_key: bytes | None = None,
                 curve_keypair: tuple[bytes, bytes] | None = None,
                 context: zmq.Context | None = None):
        if not timeout_s > 0:
            raise ValueError(f"timeout_s: expected > 0 s, got {timeout_s!r}")
        if int(retries) < 0:
            raise ValueError(f"retries: expected >= 0, got {retries!r}")
        if watchdog_s is not None and not (isinstance(watchdog_s, int | float)
                                           and math.isfinite(watchdog_s) and watchdog_s > 0):
            raise ValueError(f"watchdog_s: expected a finite number > 0 s or None, got "
                             f"{watchdog_s!r}")
        self.endpoint = endpoint
        self.timeout_s = float(timeout_s)
        self.retries = int(retries)
        self.watchdog_s = None if watchdog_s is None else float(watchdog_s)
        self._ids = itertools.count(1)
        self._sock = (context or zmq.Context.instance()).socket(zmq.DEALER)
        self._sock.setsockopt(zmq.LINGER, 0)
        # A DEALER with no live peer (a refused CurveZMQ handshake tears the pipe down)
        # blocks in send: bound it, so a refused client times out like a silent rig.
        self._sock.setsockopt(zmq.SNDTIMEO, max(1, int(self.timeout_s * 1000)))
        if curve_server_key is not None:
            public, secret = curve_keypair or zmq.curve_keypair()
            self._sock.curve_serverkey = curve_server_key
            self._sock.curve_publickey = public
            self._sock.curve_secretkey = secret
        self._sock.connect(endpoint)
        try:
            header, _ = self._request("hello", client=f"jaxpalp ZmqRig (wire v{WIRE_VERSION})")
        except BaseException:
            self.close()
            raise
        self.remote = header.get("rig", {})

    # -- transport -----------------------------------------------------------------------

    def _request(self, kind: str, **fields) -> tuple[dict, dict]:
        if self._sock.closed:
            raise RigError(f"rig {self.endpoint}: closed")
        mid = next(self._ids)
        frames = encode(kind, mid, **fields)
        must_end, expected = None, 0.0  # the watchdog's deadline, set by a sweep's ack
        for _attempt in range(self.retries + 1):
            try:
                self._sock.send_multipart(frames)
            except zmq.Again:  # no rig to hand it to within timeout_s: the next attempt
                continue
            deadline = time.monotonic() + self.timeout_s
            while True:
                now = time.monotonic()
                if must_end is not None and now >= must_end:
                    raise SafetyAbort(
                        "watchdog", f"rig {self.endpoint}: sweep "
                        f"{fields['command']['sequence']} not finished within its announced "
                        f"{expected:.1f} s + watchdog {self.watchdog_s} s (the rig answers "
                        "but does not end the sweep)")
                if now >= deadline:
                    break
                wait = deadline - now if must_end is None else min(deadline, must_end) - now
                if not self._sock.poll(int(wait * 1000) + 1):
                    continue
                raw = self._sock.recv_multipart()
                try:
                    header, arrays = decode(raw)
                except WireError as e:
                    raise RigProtocolError(f"rig {self.endpoint}: {e}") from None
                if header["id"] == -1 and header["type"] == "error":
                    raise RigProtocolError(f"rig {self.endpoint}: {header.get('message')}")
                if header["id"] != mid:  # a late reply to an earlier, retried request
                    continue
                if kind == "sweep" and header["type"] in ("ack", "heartbeat"):
                    deadline = time.monotonic() + self.timeout_s
                    if (header["type"] == "ack" and must_end is None
                            and self.watchdog_s is not None):
                        expected = self._expected_s(header, fields)
                        must_end = time.monotonic() + expected + self.watchdog_s
                    continue
                if header["type"] == "error":
                    raise RigError(f"rig {self.endpoint}: {header.get('message')}")
                return header, arrays
        raise RigTimeout(f"rig {self.endpoint}: no reply to {kind!r} within {self.timeout_s} s "
                         f"({self.retries + 1} attempts); the rig stopped answering")

    @staticmethod
    def _expected_s(ack: dict, fields: dict) -> float:
        """The sweep's duration announced by the rig's ack (s); without a usable one, the
        sweeping period of the command alone."""
        v = ack.get("expected_s")
        if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) \
                and v >= 0:
            return float(v)
        return SweepCommand.from_dict(fields["command"]).duration_s

    def _expect(self, header: dict, *types: str) -> dict:
        if header["type"] not in types:
            raise RigProtocolError(f"rig {self.endpoint}: expected a {' or '.join(types)} "
                                   f"reply, got {header['type']!r}")
        return header

    # -- the Rig protocol ----------------------------------------------------------------

    def describe(self) -> dict:
        return {"kind": self.kind, "endpoint": self.endpoint, "wire_version": WIRE_VERSION,
                "remote": self.remote}

    def status(self) -> RigStatus:
        h = self._expect(self._request("status")[0], "status")
        try:
            return RigStatus.from_dict(h["status"])
        except (KeyError, ValueError) as e:
            raise RigProtocolError(f"rig {self.endpoint}: {e}") from None

    def heartbeat(self) -> float:
        """Round-trip time (s) of a heartbeat."""
        t0 = time.perf_counter()
        self._expect(self._request("heartbeat")[0], "heartbeat")
        return time.perf_counter() - t0

    def find_zero(self, x_mm: float, y_mm: float) -> float:
        h = self._expect(self._request("find_zero", x_mm=float(x_mm), y_mm=float(y_mm))[0],
                         "zero")
        return float(h["zero_mm"])

    def set_stiffness(self, stiffness_nm_per_rad: float) -> float:
        h = self._request("set_stiffness", stiffness_nm_per_rad=float(stiffness_nm_per_rad))[0]
        return float(self._expect(h, "ack")["stiffness_nm_per_rad"])

    def sweep(self, command: SweepCommand) -> SweepRecording:
        header, arrays = self._request("sweep", command=command.to_dict())
        self._expect(header, "sweep_data", "abort")
        if header["type"] == "abort":
            rec = None
            if header.get("recording") is not None:
                rec = recording_from_payload(header["recording"], arrays)
            if header.get("cause") not in ABORT_CAUSES:
                raise RigProtocolError(f"rig {self.endpoint}: abort.cause: expected one of "
                                       f"{ABORT_CAUSES}, got {header.get('cause')!r}")
            raise SafetyAbort(header["cause"], str(header.get("detail")), rec)
        try:
            return recording_from_payload(header.get("recording"), arrays)
        except WireError as e:
            raise RigProtocolError(f"rig {self.endpoint}: {e}") from None

    def close(self) -> None:
        if not self._sock.closed:
            self._sock.close(0)

    def __enter__(self) -> ZmqRig:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
