"""Hostile messages for the rig link's fault-injection tests (seeded, reproducible).

:func:`hostile_messages` yields multipart messages (lists of frames) of the kinds a
broken or malicious peer sends: random bytes, truncated and bit-flipped valid requests,
headers that break each bound of :func:`hw.zmq.protocol.decode` (nesting, integer length,
NaN / Infinity, array shapes that overflow, too many dimensions, names that are not
strings, frame counts), and requests whose fields have the wrong type or value (commands,
poses, stiffnesses, limits). None of them is a valid motion request: a server must answer
each with exactly one ``error`` (or ``abort``, for a command outside its limits) and go on.
Used by ``tests/test_rig_faults.py`` and ``benchmarks/rig_faults.py``.
"""

from __future__ import annotations

import json
import random
from collections.abc import Iterator

from .zmq.protocol import MAX_ARRAYS, WIRE_SCHEMA, WIRE_VERSION

_GOOD_COMMAND = {"sequence": 0, "direction": "lateral", "stiffness_nm_per_rad": 0.68,
                 "start_mm": [31.9, 0.0], "length_mm": 120.0, "speed_mm_per_s": 30.0,
                 "indentation_mm": 25.0}
#: Values that no field of a request accepts.
_BAD_VALUES = [None, True, False, -1, 2**70, -(2**70), 1e308, "", "x" * 300, [], [1, 2, 3],
               {}, {"a": 1}, [[0.0, 0.0]], "0.68", [float("1e300")] * 2]
#: Raw header texts that break the decoder's bounds.
_RAW_HEADERS = [
    b"[" * 10_000,
    b"{" * 5_000,
    b'{"schema": "jaxpalp.rig", "version": 1, "id": ' + b"9" * 5000 + b', "type": "status"}',
    b'{"schema": "jaxpalp.rig", "version": 1, "id": 1, "type": "find_zero", "x_mm": NaN, '
    b'"y_mm": 0}',
    b'{"schema": "jaxpalp.rig", "version": 1, "id": 1, "type": "find_zero", "x_mm": Infinity,'
    b' "y_mm": -Infinity}',
    b'{"schema": "jaxpalp.rig", "version": 1, "id": 1, "type": "set_stiffness", '
    b'"stiffness_nm_per_rad": 1e999}',
    b'{"schema": "jaxpalp.rig", "version": 1, "id": 1e400, "type": "status"}',
    b'{"schema": "jaxpalp.rig", "version": 1, "id": 1, "type": "status", "a": '
    + b"[" * 40 + b"]" * 40 + b"}",
    b"\xef\xbb\xbf{}",
    b"\xff\xfe\x00\x00",
    b"null", b"[]", b"1", b'"status"', b"",
]


def _header(kind: str, mid: int, **fields) -> dict:
    return {"schema": WIRE_SCHEMA, "version": WIRE_VERSION, "id": mid, "type": kind, **fields}


def _frame(header: dict) -> bytes:
    return json.dumps(header).encode()


def valid_requests(mid: int) -> list[list[bytes]]:
    """Well-formed requests that move nothing (the seeds of truncation and bit flips)."""
    return [[_frame(_header("hello", mid, client="fuzz"))], [_frame(_header("status", mid))],
            [_frame(_header("heartbeat", mid))]]


def _bad_fields(rng: random.Random, mid: int) -> list[bytes]:
    kind = rng.choice(["find_zero", "set_stiffness", "sweep", "hello"])
    bad = rng.choice(_BAD_VALUES)
    if kind == "find_zero":
        fields = {"x_mm": 0.0, "y_mm": 0.0}
        if isinstance(bad, int | float) and not isinstance(bad, bool) and abs(bad) < 1e3:
            bad = 1e6  # a valid pose would move the probe: outside the workspace instead
        fields[rng.choice(["x_mm", "y_mm"])] = bad if rng.random() < 0.7 else 1e6
        if rng.random() < 0.2:
            fields.pop("x_mm")
    elif kind == "set_stiffness":
        fields = {"stiffness_nm_per_rad": bad if rng.random() < 0.7 else rng.choice(
            [0.0, -0.7, 5.0, 1e300])}
    elif kind == "sweep":
        cmd = dict(_GOOD_COMMAND)
        key = rng.choice(list(cmd) + ["extra"])
        cmd[key] = bad
        if key == "sequence" and rng.random() < 0.5:
            cmd[key] = -1
        if key in ("speed_mm_per_s", "indentation_mm", "length_mm") and rng.random() < 0.4:
            cmd[key] = rng.choice([0.0, -5.0, 1e9])  # outside the limits or invalid
        if key == "direction" and rng.random() < 0.5:
            cmd[key] = "diagonal"
        if key == "start_mm" and rng.random() < 0.5:
            cmd[key] = [1e6, 1e6]
        fields = {"command": cmd if rng.random() < 0.9 else bad}
    else:  # hello with hostile limits
        fields = {"client": "fuzz", "limits": bad if rng.random() < 0.5 else
                  {"max_force_n": bad, "x_range_mm": [5.0, 1.0]}}
    return [_frame(_header(kind, mid, **fields))]


def _bad_arrays(rng: random.Random, mid: int) -> list[bytes]:
    choice = rng.randrange(7)
    spec = {"name": "force", "dtype": "<f8", "shape": [4]}
    frames = [b"\x00" * 32]
    if choice == 0:
        spec["shape"] = [2**32, 2**32]  # np.prod wraps to 0 in int64
        frames = [b""]
    elif choice == 1:
        spec["shape"] = [1] * rng.randint(9, 80)
        frames = [b"\x00" * 8]
    elif choice == 2:
        spec["name"] = rng.choice([["force"], {"a": 1}, 7, None, "", "n" * 500])
    elif choice == 3:
        spec["dtype"] = rng.choice(["<f16", "O", "|S10", 8, None, "<c16"])
    elif choice == 4:
        spec["shape"] = rng.choice([[-1], [4.0], ["4"], [True], 4, None, [2**63]])
    elif choice == 5:
        frames = [b"\x00" * rng.choice([0, 31, 33, 1000])]
    else:
        spec = rng.choice([[], "force", None, {"name": "force"}])
    header = _header("sweep_data", mid, arrays=[spec] * rng.choice([1, 2]))
    frames = frames * len(header["arrays"])
    if rng.random() < 0.3:
        frames = frames + [b"extra"] * rng.randint(1, MAX_ARRAYS + 8)
    return [_frame(header), *frames]


def hostile_messages(seed: int, n: int) -> Iterator[list[bytes]]:
    """``n`` hostile messages (lists of frames), the same for the same ``seed``."""
    rng = random.Random(seed)
    for i in range(n):
        mid = i + 1
        r = rng.random()
        if r < 0.12:
            yield [rng.randbytes(rng.randint(0, 600))]
        elif r < 0.17:
            yield [rng.randbytes(rng.randint(0, 64)) for _ in range(rng.randint(1, 50))]
        elif r < 0.32:
            frame = rng.choice(valid_requests(mid))[0]
            yield [frame[:rng.randrange(len(frame))]]
        elif r < 0.45:
            frame = bytearray(rng.choice(valid_requests(mid))[0])
            for _ in range(rng.randint(1, 4)):
                frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
            yield [bytes(frame)]
        elif r < 0.55:
            yield [rng.choice(_RAW_HEADERS)]
        elif r < 0.62:
            h = _header("status", mid)
            k = rng.choice(["schema", "version", "id", "type", "arrays"])
            h[k] = rng.choice(_BAD_VALUES + ["sweep_datum", 2, 1.0])
            yield [_frame(h)]
        elif r < 0.85:
            yield _bad_fields(rng, mid)
        else:
            yield _bad_arrays(rng, mid)


# -- run-log kill points ------------------------------------------------------------------

#: Where :func:`write_faults` strikes an append: "torn" (half its bytes written: a kill
#: or power loss mid-write), "line" (its first record written, the rest not: the point
#: between an abort and its result), "after" (all written and fsynced, the process killed
#: before it goes on), "enospc" (the write fails: a full disk).
KILL_MODES = ("torn", "line", "after", "enospc")


class Crash(BaseException):
    """The simulated kill (a BaseException: nothing in the runner catches it)."""


class write_faults:  # noqa: N801 - a context manager used like a function
    """Within the ``with`` block, the ``at``-th append of any :class:`hw.runlog.RunLog`
    (counted from 0) fails as ``mode`` says (:data:`KILL_MODES`): :class:`Crash` is
    raised, or ``OSError(ENOSPC)`` for "enospc". :attr:`appends` counts the appends seen
    (with ``at=None`` nothing fails: count a session's appends)."""

    def __init__(self, at: int | None, mode: str = "after"):
        if mode not in KILL_MODES:
            raise ValueError(f"mode: expected one of {KILL_MODES}, got {mode!r}")
        self.at, self.mode, self.appends = at, mode, 0

    def __enter__(self) -> write_faults:
        import errno

        from .runlog import RunLog

        self._real = real = RunLog._write
        fault = self

        def write(log, data: bytes) -> None:
            k = fault.appends
            fault.appends += 1
            if k != fault.at:
                return real(log, data)
            if fault.mode == "enospc":
                raise OSError(errno.ENOSPC, "No space left on device (injected)")
            if fault.mode == "torn":
                log._fh.write(data[:max(1, len(data) // 2)])
                log._fh.flush()
            elif fault.mode == "line":
                real(log, data[:data.index(b"\n") + 1])
            else:
                real(log, data)
            raise Crash(f"killed at append {k} ({fault.mode})")

        RunLog._write = write
        return self

    def __exit__(self, *exc) -> None:
        from .runlog import RunLog

        RunLog._write = self._real


class CountingRig:
    """A rig wrapper that records the sequence of every sweep it is asked for."""

    def __init__(self, rig):
        self.rig = rig
        self.swept: list[int] = []

    def sweep(self, command):
        self.swept.append(command.sequence)
        return self.rig.sweep(command)

    def __getattr__(self, name):
        return getattr(self.rig, name)
