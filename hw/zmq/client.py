"""ZmqRig: a rig on the other end of a ZeroMQ connection (protocol :mod:`hw.zmq.protocol`).

Implements :class:`hw.rig.Rig` with timeouts, retries and a watchdog: each request waits
``timeout_s`` for its reply, a sweep's heartbeats keep it alive, and an unanswered request
is re-sent (same id) up to ``retries`` times before :class:`hw.errors.RigTimeout`. Heartbeats
alone cannot keep a sweep alive for ever: a sweep not finished ``watchdog_s`` after the
duration the rig announced in its ``ack`` (``expected_s``, believed only up to the
command's sweeping period plus :data:`MAX_SWEEP_OVERHEAD_S`; before any ack the watchdog
counts from that bound) raises :class:`hw.safety.SafetyAbort` with cause "watchdog" (a rig
that beats but never finishes may be stuck pressing into the tissue). While it waits for a
sweep the client sends its own heartbeats, so the server can tell a silent client and stop
the sweep by itself.

A watchdog, a reply timeout during a sweep and Ctrl-C send a ``stop`` (retract, abort the
sweep) before the error leaves :meth:`ZmqRig.sweep`; :meth:`ZmqRig.stop` sends one on
request (the runner's force abort).

The client's :class:`hw.safety.SafetyLimits` go to the rig in the handshake; the rig
applies the stricter of its own and these, and the ``welcome`` returns them
(:attr:`ZmqRig.limits`; a rig that claims looser ones is refused).

Everything the rig can send that is not the protocol (garbage frames, another schema or
version, a reply field of the wrong type, a recording that does not parse) raises
:class:`hw.errors.RigProtocolError`; a rig-side ``error`` raises :class:`hw.errors.RigError`;
an ``abort`` raises :class:`hw.safety.SafetyAbort` with its cause. Importing this module
imports pyzmq (an ImportError naming the ``rig`` extra without it).
"""

from __future__ import annotations

import itertools
import math
import time

from jaxpalp.recording import SweepRecording

from ..errors import RigError, RigProtocolError, RigTimeout
from ..rig import RigStatus, SweepCommand
from ..safety import (
    ABORT_CAUSES,
    DEFAULT_SAFETY,
    SafetyAbort,
    SafetyLimits,
    check_client_limits,
    stopping_the_rig,
)
from . import import_pyzmq
from .protocol import (
    DEFAULT_ENDPOINT,
    MAX_FRAME_BYTES,
    WIRE_VERSION,
    WireError,
    decode,
    encode,
    number,
    recording_from_payload,
)

zmq = import_pyzmq()

#: The most (s) a rig's announced ``expected_s`` may exceed the command's sweeping period
#: (approach, indentation and hold); a larger claim is capped here.
MAX_SWEEP_OVERHEAD_S = 60.0


class ZmqRig:
    """A networked rig.

    Args:
        endpoint: the rig server's endpoint (default ``tcp://127.0.0.1:5555``).
        timeout_s: reply / heartbeat timeout (s) of each request.
        retries: re-sends of an unanswered request before RigTimeout.
        watchdog_s: a sweep must end within the rig's announced ``expected_s`` plus this
            (s), heartbeats or not (``hw.safety.SafetyLimits.watchdog_s``, 10 s by default);
            None: no bound beyond the heartbeats.
        safety: limits sent to the rig in the handshake (the rig applies the stricter of
            its own and these); None: the rig's own alone.
        curve_server_key: the server's CurveZMQ public key (Z85) to encrypt the link;
            with it, ``curve_keypair`` (public, secret) of this client (default: a fresh
            ``zmq.curve_keypair()``).
        context: a zmq.Context (default: the process's shared instance).

    Attributes:
        remote: the rig's description (its ``welcome``).
        limits: the limits the rig applies to this session (None: a rig that does not
            say).
        session: the rig's id of this session (None: a rig that does not say).

    Raises:
        RigTimeout, RigProtocolError, RigError: the handshake (``hello``) failed.
    """

    kind = "zmq"

    def __init__(self, endpoint: str = DEFAULT_ENDPOINT, *, timeout_s: float = 5.0,
                 retries: int = 2, watchdog_s: float | None = DEFAULT_SAFETY.watchdog_s,
                 safety: SafetyLimits | None = None,
                 curve_server_key: bytes | None = None,
                 curve_keypair: tuple[bytes, bytes] | None = None,
                 context: zmq.Context | None = None):
        if not timeout_s > 0:
            raise ValueError(f"timeout_s: expected > 0 s, got {timeout_s!r}")
        if int(retries) < 0:
            raise ValueError(f"retries: expected >= 0, got {retries!r}")
        check_client_limits(watchdog_s, safety)
        self.endpoint = endpoint
        self.timeout_s = float(timeout_s)
        self.retries = int(retries)
        self.watchdog_s = None if watchdog_s is None else float(watchdog_s)
        # the client's own heartbeats while a sweep runs: well inside the rig's watchdog
        bound = min(self.timeout_s, self.watchdog_s or self.timeout_s)
        self.beat_s = max(0.01, min(1.0, bound / 4))
        self._ids = itertools.count(1)
        self._sock = (context or zmq.Context.instance()).socket(zmq.DEALER)
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.setsockopt(zmq.MAXMSGSIZE, MAX_FRAME_BYTES)
        # A DEALER with no live peer (a refused CurveZMQ handshake tears the pipe down)
        # blocks in send: bound it, so a refused client times out like a silent rig.
        self._sock.setsockopt(zmq.SNDTIMEO, max(1, int(self.timeout_s * 1000)))
        if curve_server_key is not None:
            public, secret = curve_keypair or zmq.curve_keypair()
            self._sock.curve_serverkey = curve_server_key
            self._sock.curve_publickey = public
            self._sock.curve_secretkey = secret
        self._sock.connect(endpoint)
        hello = {"client": f"jaxpalp ZmqRig (wire v{WIRE_VERSION})"}
        if safety is not None:
            hello["limits"] = safety.to_dict()
        try:
            header = self._expect(self._request("hello", **hello)[0], "welcome")
            self.remote, self.session, self.limits = self._welcome(header, safety)
        except BaseException:
            self.close()
            raise

    def _welcome(self, header: dict, safety: SafetyLimits | None):
        rig = header.get("rig", {})
        if not isinstance(rig, dict):
            raise RigProtocolError(f"rig {self.endpoint}: welcome.rig: expected a JSON object")
        limits = header.get("limits")
        if limits is not None:
            try:
                limits = SafetyLimits.from_dict(limits)
            except (TypeError, ValueError) as e:
                raise RigProtocolError(f"rig {self.endpoint}: welcome.limits: {e}") from None
            if safety is not None:
                try:
                    limits.check_within(safety, "welcome.limits")
                except ValueError as e:
                    raise RigProtocolError(f"rig {self.endpoint}: {e}") from None
        # limits None: a rig that does not say (an older server); the runner's checks remain
        session = header.get("session")
        return rig, (session if isinstance(session, str) else None), limits

    # -- transport -----------------------------------------------------------------------

    def _request(self, kind: str, *, retries: int | None = None, **fields) -> tuple[dict, dict]:
        if self._sock.closed:
            raise RigError(f"rig {self.endpoint}: closed")
        mid = next(self._ids)
        frames = encode(kind, mid, **fields)
        sweeping = kind == "sweep"
        must_end, expected, acked = None, 0.0, False  # the watchdog's deadline
        if sweeping and self.watchdog_s is not None:
            expected = self._max_expected_s(fields)
            must_end = time.monotonic() + expected + self.watchdog_s
        attempts = (self.retries if retries is None else retries) + 1
        for _attempt in range(attempts):
            try:
                self._sock.send_multipart(frames)
            except zmq.Again:  # no rig to hand it to within timeout_s: the next attempt
                continue
            deadline = time.monotonic() + self.timeout_s
            beat = time.monotonic() + self.beat_s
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
                if sweeping and now >= beat:  # tell the rig this client is alive
                    beat = now + self.beat_s
                    try:
                        self._sock.send_multipart(encode("heartbeat", next(self._ids)),
                                                  flags=zmq.NOBLOCK)
                    except zmq.Again:
                        pass
                until = min(deadline, beat) if sweeping else deadline
                if must_end is not None:
                    until = min(until, must_end)
                if not self._sock.poll(max(0, int((until - now) * 1000)) + 1):
                    continue
                raw = self._sock.recv_multipart()
                try:
                    header, arrays = decode(raw)
                except WireError as e:
                    raise RigProtocolError(f"rig {self.endpoint}: {e}") from None
                if header["id"] == -1 and header["type"] == "error":
                    raise RigProtocolError(f"rig {self.endpoint}: "
                                           f"{str(header.get('message'))[:500]}")
                if header["id"] != mid:  # a late reply to an earlier request, a heartbeat's
                    continue
                if sweeping and header["type"] in ("ack", "heartbeat"):
                    deadline = time.monotonic() + self.timeout_s
                    if header["type"] == "ack" and not acked and self.watchdog_s is not None:
                        acked = True
                        expected = self._expected_s(header, fields)
                        must_end = min(must_end, time.monotonic() + expected + self.watchdog_s)
                    continue
                if header["type"] == "error":
                    raise RigError(f"rig {self.endpoint}: {str(header.get('message'))[:500]}")
                return header, arrays
        raise RigTimeout(f"rig {self.endpoint}: no reply to {kind!r} within {self.timeout_s} s "
                         f"({attempts} attempts); the rig stopped answering")

    @staticmethod
    def _max_expected_s(fields: dict) -> float:
        """The longest a sweep may be announced to take: its sweeping period plus
        :data:`MAX_SWEEP_OVERHEAD_S` (s)."""
        return SweepCommand.from_dict(fields["command"]).duration_s + MAX_SWEEP_OVERHEAD_S

    @staticmethod
    def _expected_s(ack: dict, fields: dict) -> float:
        """The sweep's duration announced by the rig's ack (s), capped at
        :meth:`_max_expected_s`; without a usable one, the sweeping period of the command
        alone."""
        v = ack.get("expected_s")
        if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) \
                and v >= 0:
            return min(float(v), ZmqRig._max_expected_s(fields))
        return SweepCommand.from_dict(fields["command"]).duration_s

    def _expect(self, header: dict, *types: str) -> dict:
        if header["type"] not in types:
            raise RigProtocolError(f"rig {self.endpoint}: expected a {' or '.join(types)} "
                                   f"reply, got {header['type']!r}")
        return header

    def _number(self, header: dict, name: str) -> float:
        try:
            return number(header, name)
        except WireError as e:
            raise RigProtocolError(f"rig {self.endpoint}: {e}") from None

    # -- the Rig protocol ----------------------------------------------------------------

    def describe(self) -> dict:
        return {"kind": self.kind, "endpoint": self.endpoint, "wire_version": WIRE_VERSION,
                "remote": self.remote, "session": self.session,
                "limits": None if self.limits is None else self.limits.to_dict()}

    def status(self) -> RigStatus:
        h = self._expect(self._request("status")[0], "status")
        try:
            return RigStatus.from_dict(h["status"])
        except (KeyError, TypeError, ValueError) as e:
            raise RigProtocolError(f"rig {self.endpoint}: status: {e}") from None

    def heartbeat(self) -> float:
        """Round-trip time (s) of a heartbeat."""
        t0 = time.perf_counter()
        self._expect(self._request("heartbeat")[0], "heartbeat")
        return time.perf_counter() - t0

    def find_zero(self, x_mm: float, y_mm: float) -> float:
        h = self._request("find_zero", x_mm=float(x_mm), y_mm=float(y_mm))[0]
        self._raise_abort(h, {})
        return self._number(self._expect(h, "zero"), "zero_mm")

    def set_stiffness(self, stiffness_nm_per_rad: float) -> float:
        h = self._request("set_stiffness", stiffness_nm_per_rad=float(stiffness_nm_per_rad))[0]
        self._raise_abort(h, {})
        return self._number(self._expect(h, "ack"), "stiffness_nm_per_rad")

    def sweep(self, command: SweepCommand) -> SweepRecording:
        with stopping_the_rig(self._send_stop):  # its SafetyAbort is the watchdog
            header, arrays = self._request("sweep", command=command.to_dict())
        self._expect(header, "sweep_data", "abort")
        self._raise_abort(header, arrays)
        try:
            return recording_from_payload(header.get("recording"), arrays)
        except WireError as e:
            raise RigProtocolError(f"rig {self.endpoint}: {e}") from None

    def _raise_abort(self, header: dict, arrays: dict) -> None:
        """An ``abort`` reply as a SafetyAbort (with its partial recording, if any)."""
        if header["type"] != "abort":
            return
        if header.get("cause") not in ABORT_CAUSES:
            raise RigProtocolError(f"rig {self.endpoint}: abort.cause: expected one of "
                                   f"{ABORT_CAUSES}, got {str(header.get('cause'))[:40]!r}")
        rec = None
        if header.get("recording") is not None:
            try:
                rec = recording_from_payload(header["recording"], arrays)
            except WireError as e:
                raise RigProtocolError(f"rig {self.endpoint}: abort: {e}") from None
        raise SafetyAbort(header["cause"], str(header.get("detail"))[:2000], rec)

    def stop(self) -> None:
        """Ask the rig to abort its sweep and retract (``stop``).

        Raises:
            RigTimeout, RigProtocolError, RigError: the rig did not confirm.
        """
        self._expect(self._request("stop", reason="requested by the client")[0], "stopped")

    def _send_stop(self, reason: str) -> None:
        """Best effort ``stop`` on the way out of a failed sweep (one attempt)."""
        try:
            self._request("stop", retries=0, reason=reason)
        except (RigError, zmq.ZMQError, ValueError):
            pass

    def close(self) -> None:
        if not self._sock.closed:
            self._sock.close(0)

    def __enter__(self) -> ZmqRig:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
