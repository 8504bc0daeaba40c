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
                          {"type": "abort", ...}   a refused / aborted sweep and its cause
                          {"type": "resume", ...}  a session resumed after a crash
                          {"type": "result", ...}  the final estimate
                        every line carries "crc32", the CRC-32 of its canonical JSON
                        (sorted keys, compact separators) without that field
    sweeps/sweep_NNNN.nc  the raw SweepRecording of sweep NNNN (netCDF-4, the layout of
                        :mod:`jaxpalp.recording`)

Durability: a recording is written to a temporary file, fsynced, renamed into place and
the directory fsynced *before* its record line is appended; every line is flushed and
fsynced before the runner updates the belief. A crash can therefore only leave (a) a
recording without a record (ignored; it is rewritten when the sweep is repeated) or
(b) a truncated or corrupt last line, which :func:`read_log` detects (no newline,
invalid JSON or a CRC mismatch), discards with a :class:`RunLogWarning`, and which
:meth:`RunLog.open` cuts off before appending. A bad line that is not the last one is
corruption of committed data and raises instead of being skipped.

Floats are written with Python's shortest round-trip repr, so a float32 value stored as
``float(np.float32(v))`` reads back to the identical float32 (the bit-for-bit resume relies
on it); NaN is written as null.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
import warnings
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from jaxpalp.io import check_schema
from jaxpalp.recording import SweepRecording, from_xarray, to_xarray

LOG_SCHEMA = "jaxpalp.run_log"
LOG_SCHEMA_VERSION = 1
HEADER_FILE = "session.json"
RECORDS_FILE = "records.jsonl"
SWEEPS_DIR = "sweeps"
RECORD_TYPES = ("sweep", "belief", "abort", "resume", "result")


class RunLogWarning(UserWarning):
    """A truncated or corrupt last record was discarded."""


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
    try:
        record = json.loads(line.decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"record: expected one JSON object per line ({e})") from None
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
    try:
        header = json.loads(hp.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{HEADER_FILE}: expected JSON ({e})") from None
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


class RunLog:
    """An open run log (append-only). Build it with :meth:`create` or :meth:`open`."""

    def __init__(self, path: Path, header: dict, records: list[dict]):
        self.path = path
        self.header = header
        self.records = records
        self._fh = open(path / RECORDS_FILE, "ab")  # noqa: SIM115 - closed by close()

    @classmethod
    def create(cls, path: str | os.PathLike, header: dict) -> RunLog:
        """Start a new session's log (the directory must not hold one already)."""
        d = Path(path)
        if (d / HEADER_FILE).exists():
            raise ValueError(f"log: {d} already holds a run log; resume it or choose another "
                             "directory")
        (d / SWEEPS_DIR).mkdir(parents=True, exist_ok=True)
        full = {"schema": LOG_SCHEMA, "schema_version": LOG_SCHEMA_VERSION,
                "created_unix_s": time.time(), **jsonable(header)}
        _write_durable(d / HEADER_FILE, (json.dumps(full, indent=1) + "\n").encode())
        _write_durable(d / RECORDS_FILE, b"")
        return cls(d, full, [])

    @classmethod
    def open(cls, path: str | os.PathLike) -> RunLog:
        """Open an existing log to continue it, cutting off a truncated last record."""
        d = Path(path)
        header, records, good = read_log(d)
        rp = d / RECORDS_FILE
        if rp.exists() and rp.stat().st_size != good:
            with open(rp, "r+b") as fh:
                fh.truncate(good)
                fh.flush()
                os.fsync(fh.fileno())
        (d / SWEEPS_DIR).mkdir(exist_ok=True)
        return cls(d, header, records)

    def append(self, record: dict) -> dict:
        """Append one record durably (written, flushed and fsynced before returning)."""
        record = jsonable(record)
        self._fh.write(encode_record(record))
        self._fh.flush()
        os.fsync(self._fh.fileno())
        self.records.append(record)
        return record

    def save_recording(self, sequence: int, recording: SweepRecording,
                       suffix: str = "") -> dict:
        """Write a raw recording durably; returns {"file", "sha256"} for its record."""
        rel = f"{SWEEPS_DIR}/sweep_{int(sequence):04d}{suffix}.nc"
        data = to_xarray(recording).to_netcdf(None, engine="h5netcdf")
        data = bytes(data) if not isinstance(data, bytes) else data
        _write_durable(self.path / rel, data)
        return {"file": rel, "sha256": hashlib.sha256(data).hexdigest()}

    def load_recording(self, ref: dict) -> SweepRecording:
        """Read a recording referenced by a record, verifying its SHA-256."""
        return load_recording(self.path, ref)

    def of_type(self, kind: str) -> list[dict]:
        return [r for r in self.records if r["type"] == kind]

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def load_recording(path: str | os.PathLike, ref: dict) -> SweepRecording:
    """Read a recording of a run log directory from its {"file", "sha256"} reference."""
    import io

    import xarray as xr

    p = Path(path) / ref["file"]
    data = p.read_bytes()
    digest = hashlib.sha256(data).hexdigest()
    if digest != ref["sha256"]:
        raise ValueError(f"{ref['file']}: expected SHA-256 {ref['sha256']}, got {digest} "
                         "(recording changed or corrupt)")
    with xr.open_dataset(io.BytesIO(data), engine="h5netcdf") as ds:
        ds.load()
        return from_xarray(ds)
