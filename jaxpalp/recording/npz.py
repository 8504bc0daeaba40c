"""The NumPy ``.npz`` format of a recording: the streams as arrays named like the
arguments of :meth:`SweepRecording.from_arrays` (absent optional streams are left out)
plus ``metadata_json``, the JSON metadata document (:mod:`jaxpalp.recording.header`).
Read with ``allow_pickle=False``."""

from __future__ import annotations

import json
import os

import numpy as np

from ..jsonio import loads
from .constants import STREAM_FIELDS
from .header import from_metadata_document, metadata_document, single
from .sweep_recording import SweepRecording


def save_npz(rec: SweepRecording, path: str | os.PathLike) -> None:
    """Write a recording as ``.npz``: arrays named like from_arrays + ``metadata_json``."""
    meta = metadata_document(single(rec))
    arrays = {k: np.asarray(v) for k, v in rec.arrays().items() if v is not None}
    with open(path, "wb") as fh:
        np.savez(fh, metadata_json=np.asarray(json.dumps(meta)), **arrays)


def load_npz(path: str | os.PathLike) -> SweepRecording:
    """Read a recording written by :func:`save_npz` (no pickle; validated on load)."""
    with np.load(path, allow_pickle=False) as z:
        if "metadata_json" not in z:
            raise ValueError("metadata_json: expected a JSON metadata entry in the .npz file")
        meta = loads(str(z["metadata_json"]), "metadata_json")
        arrays = {k: (np.asarray(z[k]) if k in z else None) for k in STREAM_FIELDS}
    return from_metadata_document(meta, arrays)
