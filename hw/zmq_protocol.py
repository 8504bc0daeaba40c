"""Old path of :mod:`hw.zmq.protocol` (the rig wire protocol); re-exports its names."""

from .zmq.protocol import (
    DEFAULT_ENDPOINT,
    MAX_ARRAYS,
    MAX_HEADER_BYTES,
    REPLY_TYPES,
    REQUEST_TYPES,
    STREAMS,
    WIRE_DTYPES,
    WIRE_SCHEMA,
    WIRE_VERSION,
    WireError,
    decode,
    encode,
    recording_from_payload,
    recording_payload,
)

__all__ = [
    "DEFAULT_ENDPOINT",
    "MAX_ARRAYS",
    "MAX_HEADER_BYTES",
    "REPLY_TYPES",
    "REQUEST_TYPES",
    "STREAMS",
    "WIRE_DTYPES",
    "WIRE_SCHEMA",
    "WIRE_VERSION",
    "WireError",
    "decode",
    "encode",
    "recording_from_payload",
    "recording_payload",
]
