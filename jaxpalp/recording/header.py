"""The schema header every recording file carries, and the JSON metadata document that
the npz and CSV formats share.

The header is ``schema = "jaxpalp.sweep_recording"``, ``schema_version = 1``; the JSON
document adds ``direction``, ``stiffness_nm_per_rad`` and the keyword arguments of
:meth:`SweepRecording.from_arrays` given by :meth:`SweepRecording.metadata`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ..io import check_schema
from .constants import RECORDING_SCHEMA, RECORDING_SCHEMA_VERSION
from .sweep_recording import SweepRecording


def netcdf_header(attrs: Mapping[str, Any]) -> dict[str, Any]:
    """The ``schema`` / ``schema_version`` of a netCDF file's global attributes, numpy
    scalars as the Python values they hold (for ``jaxpalp.io.check_schema``)."""
    return {k: (v.item() if isinstance(v, np.generic) else v) for k, v in attrs.items()
            if k in ("schema", "schema_version")}


def check_header(attrs: Mapping[str, Any]) -> None:
    """Refuse a file whose ``schema`` / ``schema_version`` is not this module's.

    ``attrs`` is a file's header: the JSON metadata, or a netCDF file's global attributes.

    Raises:
        ValueError: naming ``schema`` or ``schema_version`` and the expected value.
    """
    check_schema(netcdf_header(attrs), RECORDING_SCHEMA, RECORDING_SCHEMA_VERSION)


def single(rec: SweepRecording) -> SweepRecording:
    """``rec`` if it is one recording; a stacked batch cannot be written to one file."""
    if np.ndim(rec.force_time) != 1:
        raise ValueError("rec: expected a single recording, got a stacked batch")
    return rec


def metadata_document(rec: SweepRecording) -> dict[str, Any]:
    """The JSON metadata of one recording: the header, direction, stiffness and the rest
    of its metadata (``SweepRecording.metadata``)."""
    return {"schema": RECORDING_SCHEMA, "schema_version": RECORDING_SCHEMA_VERSION,
            "direction": rec.direction, "stiffness_nm_per_rad": float(rec.stiffness),
            **rec.metadata()}


def from_metadata_document(meta: Mapping[str, Any], arrays: Mapping[str, Any]
                           ) -> SweepRecording:
    """The validated recording of a JSON metadata document and its streams.

    Raises:
        ValueError: another schema or version, ``direction`` or ``stiffness_nm_per_rad``
            missing, or any check of ``from_arrays``.
    """
    meta = dict(meta)
    check_header(meta)
    meta.pop("schema", None)
    meta.pop("schema_version", None)
    for key in ("direction", "stiffness_nm_per_rad"):
        if key not in meta:
            raise ValueError(f"metadata.{key}: expected in the metadata, missing")
    direction = meta.pop("direction")
    stiffness = meta.pop("stiffness_nm_per_rad")
    return SweepRecording.from_arrays(direction=direction, stiffness=stiffness, **arrays,
                                      **meta)
