"""Crash-safe run logs: one palpation session per directory, schema-versioned.

Layout of a run log directory::

    session.json        header: schema "jaxpalp.run_log", schema_version 1, creation time,
                        the controller's fingerprint, the exploration plan, the rig's
                        description, the seed and free-form options (e.g. the CLI's)
    records.jsonl       one JSON object per line, appended in order:
                          {"type": "sweep", ...}   a sweep: command, 0 mm height, action
                                                   (the decision), features, the exact
                                                   float32 observation fed to the
                                                   controller, the recording's file and
                                                   SHA-256
                          {"type": "belief", ...}  the belief after that sweep
                          {"type": "survey", ...}  a survey's belief summary after a sweep
                          {"type": "abort", ...}   a refused / aborted sweep and its cause
                                                   (a safety abort is written in the same
                                                   append as the result that ends the
                                                   session)
                          {"type": "resume", ...}  a session resumed after a crash (with the
                                                   limits it continued under)
                          {"type": "result", ...}  the final estimate
                        every line carries "crc32", the CRC-32 of its canonical JSON
                        (sorted keys, compact separators) without that field
    sweeps/sweep_NNNN.nc  the raw SweepRecording of sweep NNNN (netCDF-4, the layout of
                        :mod:`jaxpalp.recording`); ``sweep_NNNN_aborted.nc`` the partial
                        recording of an aborted sweep
    pending.json        the last raw recording written (file, SHA-256), with its command
                        and 0 mm height, before its features are computed: a recording
                        whose sweep record a crash (or a failed feature extraction) left
                        out is processed on resume instead of being swept again; stale
                        once its sequence has a sweep record
    lock                held with an exclusive ``flock`` by the one process that has the
                        log open for appending (:class:`RunLogBusy` for a second one)

Durability: a recording is written to a temporary file, fsynced, renamed into place and
the directory fsynced *before* its record line is appended; every append (one line, or
several lines in one ``write``) is flushed and fsynced before it returns, so before the
runner processes a recording or updates the belief. A crash can therefore only leave (a) a
recording without a record (ignored; it is rewritten when the sweep is repeated) or
(b) a truncated or corrupt last line, which :func:`read_log` detects (no newline,
invalid JSON or a CRC mismatch), discards with a :class:`RunLogWarning`, and which
:meth:`RunLog.open` cuts off before appending. A bad line that is not the last one is
corruption of committed data and raises instead of being skipped.

A record names its recording by a path that must be ``sweeps/sweep_NNNN[_aborted].nc``
(no other directory, no ``..``, no link out of ``sweeps/``) and is read only when its
SHA-256 matches (:func:`load_recording`, :func:`verify_recording`).

Floats are written with Python's shortest round-trip repr, so a float32 value stored as
``float(np.float32(v))`` reads back to the identical float32 (the bit-for-bit resume relies
on it); NaN is written as null.
"""

from __future__ import annotations

import errno
import hashlib
import json
import math
import os
import re
import time
import warnings
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from jaxpalp.io import check_schema
from jaxpalp.jsonio import loads, read_json
from jaxpalp.recording import SweepRecording, from_xarray, netcdf_bytes

LOG_SCHEMA = "jaxpalp.run_log"
LOG_SCHEMA_VERSION = 1
HEADER_FILE = "session.json"
PENDING_FILE = "pending.json"
RECORDS_FILE = "records.jsonl"
SWEEPS_DIR = "sweeps"
LOCK_FILE = "lock"
RECORD_TYPES = ("sweep", "belief", "abort", "resume", "result", "survey")
#: What a record's recording file may be called (relative to the log directory).
RECORDING_NAME = re.compile(r"sweeps/sweep_[0-9]{4,9}(_aborted)?\.nc")
_SHA256 = re.compile(r"[0-9a-f]{64}")


class RunLogWarning(UserWarning):
    """A truncated or corrupt last record was discarded."""


class RunLogBusy(RuntimeError):
    """Another process has the run log open for appending (its lock is held)."""


def jsonable(obj: Any) -> Any:
    """Plain JSON data from numpy / JAX scalars and arrays, NamedTuples, dicts (NaN -> None)."""
    if obj is None or isinstance(obj, str | bool):
        return obj
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        v = float(obj)
        return None if not math.isfinite(v) else v
    if hasattr(obj, "_asdict"):
        return {k: jsonable(v) for k, v in obj._asdict().items()}
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if hasattr(obj, "__dataclass_fields__"):
        return {k: jsonable(getattr(obj, k)) for k in obj.__dataclass_fields__}
    a = np.asarray(obj)
    if a.dtype == bool:
        return a.tolist()
    if a.ndim == 0:
        return jsonable(a.item())
    return [jsonable(v) for v in a.tolist()]


def _canonical(record: dict) -> str:
    return json.dumps(record, sort_keys=True, separators=(",", ":"), allow_nan=False)


def _crc(text: str) -> str:
    return f"{zlib.crc32(text.encode()) & 0xFFFFFFFF:08x}"


def encode_record(record: dict) -> bytes:
    """One log line: the record with its "crc32" field, newline-terminated."""
    if not isinstance(record, dict) or record.get("type") not in RECORD_TYPES:
        raise ValueError(f"record.type: expected one of {RECORD_TYPES}, got "
                         f"{record.get('type') if isinstance(record, dict) else record!r}")
    if "crc32" in record:
        raise ValueError("record.crc32: reserved for the log's checksum")
    body = _canonical(record)
    return (body[:-1] + f',"crc32":"{_crc(body)}"}}\n').encode()


def decode_record(line: bytes) -> dict:
    """Parse and verify one log line (raises ValueError naming what is wrong)."""
    if not line.endswith(b"\n"):
        raise ValueError("record: expected a newline-terminated line (truncated)")
    record = loads(line, "record")
    if not isinstance(record, dict) or "crc32" not in record:
        raise ValueError("record.crc32: expected a checksum field")
    crc = record.pop("crc32")
    if crc != _crc(_canonical(record)):
        raise ValueError(f"record.crc32: expected {_crc(_canonical(record))}, got {crc!r}")
    if record.get("type") not in RECORD_TYPES:
        raise ValueError(f"record.type: expected one of {RECORD_TYPES}, got {record.get('type')!r}")
    return record


def check_header(header: dict) -> dict:
    """Validate a run log header's schema and version."""
    return check_schema(header, LOG_SCHEMA, LOG_SCHEMA_VERSION, HEADER_FILE, sep=".")


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_durable(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def read_log(path: str | os.PathLike) -> tuple[dict, list[dict], int]:
    """Read a run log directory.

    Returns:
        (header, records, good_bytes): the validated header, the records in order, and
        the byte length of the records file up to the last good line.

    Raises:
        FileNotFoundError: no run log there.
        ValueError: wrong schema / version, or a corrupt record before the last one.

    Warns:
        RunLogWarning: a truncated or corrupt last record was discarded.
    """
    d = Path(path)
    hp = d / HEADER_FILE
    if not hp.exists():
        raise FileNotFoundError(f"{d}: expected a run log directory with {HEADER_FILE}")
    header = read_json(hp, HEADER_FILE)
    check_header(header)
    rp = d / RECORDS_FILE
    data = rp.read_bytes() if rp.exists() else b""
    records, good, pos = [], 0, 0
    lines = data.splitlines(keepends=True)
    for i, line in enumerate(lines):
        pos += len(line)
        try:
            records.append(decode_record(line))
        except ValueError as e:
            if i == len(lines) - 1:
                warnings.warn(f"{rp.name}: discarded a truncated or corrupt last record "
                              f"(line {i + 1}, {len(line)} bytes): {e}", RunLogWarning,
                              stacklevel=2)
                break
            raise ValueError(f"{rp.name} line {i + 1}: {e}; the log is corrupt before its "
                             "last record") from None
        good = pos
    return header, records, good


def _lock(d: Path) -> int:
    """Take the log directory's exclusive lock (a file descriptor, released on close).

    Raises:
        RunLogBusy: another process (or another open RunLog) holds it.
    """
    fd = os.open(d / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        import fcntl
    except ImportError:  # pragma: no cover - no flock on this platform: unlocked
        return fd
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as e:
        os.close(fd)
        if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            raise RunLogBusy(f"log: {d} is open in another process (its {LOCK_FILE} is "
                             "locked); expected one session writing it at a time") from None
        raise
    return fd


class RunLog:
    """An open run log (append-only), holding the directory's lock until :meth:`close`.
    Build it with :meth:`create` or :meth:`open`."""

    def __init__(self, path: Path, header: dict, records: list[dict], lock_fd: int | None = None):
        self.path = path
        self.header = header
        self.records = records
        self._lock_fd = _lock(path) if lock_fd is None else lock_fd
        try:
            self._fh = open(path / RECORDS_FILE, "ab")  # noqa: SIM115 - closed by close()
        except BaseException:
            os.close(self._lock_fd)
            raise

    @classmethod
    def create(cls, path: str | os.PathLike, header: dict) -> RunLog:
        """Start a new session's log (the directory must not hold one already).

        Raises:
            ValueError: the directory holds a run log.
            RunLogBusy: another process is creating one there.
        """
        d = Path(path)
        if (d / HEADER_FILE).exists():
            raise ValueError(f"log: {d} already holds a run log; resume it or choose another "
                             "directory")
        (d / SWEEPS_DIR).mkdir(parents=True, exist_ok=True)
        fd = _lock(d)
        try:
            if (d / HEADER_FILE).exists():
                raise ValueError(f"log: {d} already holds a run log; resume it or choose "
                                 "another directory")
            full = {"schema": LOG_SCHEMA, "schema_version": LOG_SCHEMA_VERSION,
                    "created_unix_s": time.time(), **jsonable(header)}
            _write_durable(d / HEADER_FILE, (json.dumps(full, indent=1) + "\n").encode())
            _write_durable(d / RECORDS_FILE, b"")
            return cls(d, full, [], fd)
        except BaseException:
            os.close(fd)
            raise

    @classmethod
    def open(cls, path: str | os.PathLike) -> RunLog:
        """Open an existing log to continue it (taking its lock first), cutting off a
        truncated last record.

        Raises:
            FileNotFoundError: no run log there.
            ValueError: another schema, or corruption before the last record.
            RunLogBusy: another process has it open.
        """
        d = Path(path)
        if not (d / HEADER_FILE).exists():
            raise FileNotFoundError(f"{d}: expected a run log directory with {HEADER_FILE}")
        fd = _lock(d)
        try:
            header, records, good = read_log(d)
            rp = d / RECORDS_FILE
            if rp.exists() and rp.stat().st_size != good:
                with open(rp, "r+b") as fh:
                    fh.truncate(good)
                    fh.flush()
                    os.fsync(fh.fileno())
            (d / SWEEPS_DIR).mkdir(exist_ok=True)
            return cls(d, header, records, fd)
        except BaseException:
            os.close(fd)
            raise

    def _write(self, data: bytes) -> None:
        """Write, flush and fsync bytes at the end of the records file (the one place
        records reach the disk)."""
        self._fh.write(data)
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def append(self, record: dict) -> dict:
        """Append one record durably (written, flushed and fsynced before returning)."""
        return self.append_all([record])[0]

    def append_all(self, records: list[dict]) -> list[dict]:
        """Append records in one write and one fsync: after a crash either all are in the
        log, or the last of them is a torn line that :meth:`open` cuts off."""
        records = [jsonable(r) for r in records]
        self._write(b"".join(encode_record(r) for r in records))
        self.records.extend(records)
        return records

    def save_recording(self, sequence: int, recording: SweepRecording,
                       suffix: str = "") -> dict:
        """Write a raw recording durably; returns {"file", "sha256"} for its record."""
        rel = f"{SWEEPS_DIR}/sweep_{int(sequence):04d}{suffix}.nc"
        data = netcdf_bytes(recording)
        _write_durable(self.path / rel, data)
        return {"file": rel, "sha256": hashlib.sha256(data).hexdigest()}

    def save_pending(self, pending: dict) -> dict:
        """Write :data:`PENDING_FILE` durably: the raw recording about to be processed
        ({"sequence", "command", "zero_mm", "recording": {"file", "sha256"}})."""
        pending = jsonable(pending)
        _write_durable(self.path / PENDING_FILE, _canonical(pending).encode() + b"\n")
        return pending

    def pending(self) -> dict | None:
        """The pending raw recording (see :meth:`save_pending`), or None.

        Raises:
            ValueError: a pending file that is not such a JSON object.
        """
        p = self.path / PENDING_FILE
        if not p.exists():
            return None
        doc = read_json(p, PENDING_FILE)
        if not isinstance(doc, dict) or not {"sequence", "command", "zero_mm",
                                             "recording"} <= set(doc):
            raise ValueError(f"{PENDING_FILE}: expected sequence, command, zero_mm and "
                             "recording")
        return doc

    def load_recording(self, ref: dict) -> SweepRecording:
        """Read a recording referenced by a record, verifying its SHA-256."""
        return load_recording(self.path, ref)

    def of_type(self, kind: str) -> list[dict]:
        return [r for r in self.records if r["type"] == kind]

    def close(self) -> None:
        """Close the records file and release the directory's lock (idempotent)."""
        if not self._fh.closed:
            self._fh.close()
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def verify_recording(path: str | os.PathLike, ref: dict) -> bytes:
    """The bytes of a run log's recording from its {"file", "sha256"} reference, after
    checking its name (``sweeps/sweep_NNNN[_aborted].nc``, inside ``sweeps/`` once links
    are resolved) and its SHA-256.

    Raises:
        ValueError: naming the reference's field, for a name outside ``sweeps/``, a
            malformed digest, or a file whose SHA-256 differs.
        FileNotFoundError: the file is missing.
    """
    if not isinstance(ref, dict):
        raise ValueError(f"recording: expected {{'file', 'sha256'}}, got {ref!r}")
    name, sha = ref.get("file"), ref.get("sha256")
    if not isinstance(name, str) or not RECORDING_NAME.fullmatch(name):
        raise ValueError(f"recording.file: expected sweeps/sweep_NNNN[_aborted].nc inside "
                         f"the log, got {str(name)[:200]!r}")
    if not isinstance(sha, str) or not _SHA256.fullmatch(sha):
        raise ValueError(f"recording.sha256: expected 64 hex digits, got {str(sha)[:80]!r}")
    d = Path(path)
    p = d / name
    if p.resolve().parent != (d / SWEEPS_DIR).resolve():
        raise ValueError(f"recording.file: {name} resolves outside {SWEEPS_DIR}/ (a link); "
                         "expected a file of the log")
    data = p.read_bytes()
    digest = hashlib.sha256(data).hexdigest()
    if digest != sha:
        raise ValueError(f"{name}: expected SHA-256 {sha}, got {digest} "
                         "(recording changed or corrupt)")
    return data


def load_recording(path: str | os.PathLike, ref: dict) -> SweepRecording:
    """Read a recording of a run log directory from its {"file", "sha256"} reference
    (name and SHA-256 checked by :func:`verify_recording`)."""
    import io

    import xarray as xr

    data = verify_recording(path, ref)
    with xr.open_dataset(io.BytesIO(data), engine="h5netcdf") as ds:
        ds.load()
        return from_xarray(ds)
