"""The netCDF format of a recording (xarray + h5netcdf).

Dimensions ``force_sample``, ``position_sample``, ``tactile_frame``, ``taxel``; variables
``force_time_s``, ``force_n``, ``indentation_mm`` (optional), ``position_time_s``,
``x_mm``, ``y_mm``, ``tactile_time_s``, ``tactile`` (tactile_frame, taxel), ``taxel_x_mm``,
``taxel_y_mm`` (optional, together); the schema header and the metadata in global
attributes (:data:`~jaxpalp.recording.constants.NETCDF_ATTRS`), extra user attributes as
``extra_<name>`` (``extra_bool_keys`` lists the boolean ones, stored as 0 / 1).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .constants import NETCDF_ATTRS, RECORDING_SCHEMA, RECORDING_SCHEMA_VERSION
from .header import check_header, single
from .sweep_recording import SweepRecording


def to_xarray(rec: SweepRecording):
    """The recording as an ``xarray.Dataset`` (the netCDF layout of this module)."""
    import xarray as xr

    single(rec)
    data_vars = {
        "force_time_s": ("force_sample", rec.force_time, {"units": "s"}),
        "force_n": ("force_sample", rec.force, {"units": "N"}),
        "position_time_s": ("position_sample", rec.position_time, {"units": "s"}),
        "x_mm": ("position_sample", rec.x, {"units": "mm"}),
        "y_mm": ("position_sample", rec.y, {"units": "mm"}),
    }
    if rec.indentation is not None:
        data_vars["indentation_mm"] = ("force_sample", rec.indentation, {"units": "mm"})
    if rec.tactile is not None:
        data_vars["tactile_time_s"] = ("tactile_frame", rec.tactile_time, {"units": "s"})
        data_vars["tactile"] = (("tactile_frame", "taxel"), rec.tactile,
                                {"units": "tactile units"})
        data_vars["taxel_x_mm"] = ("taxel", rec.taxel_positions[:, 0], {"units": "mm"})
        data_vars["taxel_y_mm"] = ("taxel", rec.taxel_positions[:, 1], {"units": "mm"})
    attrs = {
        "schema": RECORDING_SCHEMA,
        "schema_version": RECORDING_SCHEMA_VERSION,
        "direction": rec.direction,
        "stiffness_nm_per_rad": float(rec.stiffness),
        "commanded_start_x_mm": float(rec.commanded_start_mm[0]),
        "commanded_start_y_mm": float(rec.commanded_start_mm[1]),
        "commanded_length_mm": float(rec.commanded_length_mm),
        "commanded_speed_mm_per_s": float(rec.commanded_speed_mm_per_s),
        "commanded_indentation_mm": float(rec.commanded_indentation_mm),
        "tissue_id": rec.tissue_id,
        "force_rate_hz": rec.force_rate_hz,
        "position_rate_hz": rec.position_rate_hz,
        "tactile_rate_hz": rec.tactile_rate_hz,
        "tactile_full_scale": rec.tactile_full_scale,
    }
    for key, value in rec.extra:
        attrs[f"extra_{key}"] = int(value) if isinstance(value, bool) else value
    attrs["extra_bool_keys"] = ",".join(k for k, v in rec.extra if isinstance(v, bool))
    return xr.Dataset(data_vars=data_vars, attrs=attrs)


def from_xarray(ds) -> SweepRecording:
    """Build a recording from a Dataset in this module's netCDF layout (validated)."""
    attrs = dict(ds.attrs)
    check_header(attrs)
    missing = [a for a in NETCDF_ATTRS if a not in attrs]
    if missing:
        raise ValueError(f"attrs: expected attributes {missing} in a {RECORDING_SCHEMA} file")

    def var(name):
        return None if name not in ds else np.asarray(ds[name].values)

    taxels = None
    if "taxel_x_mm" in ds:
        taxels = np.stack([var("taxel_x_mm"), var("taxel_y_mm")], axis=1)
    return SweepRecording.from_arrays(
        direction=str(attrs["direction"]),
        stiffness=float(attrs["stiffness_nm_per_rad"]),
        force_time=var("force_time_s"),
        force=var("force_n"),
        indentation=var("indentation_mm"),
        position_time=var("position_time_s"),
        x=var("x_mm"),
        y=var("y_mm"),
        tactile_time=var("tactile_time_s"),
        tactile=var("tactile"),
        taxel_positions=taxels,
        commanded_start_mm=(float(attrs["commanded_start_x_mm"]),
                            float(attrs["commanded_start_y_mm"])),
        commanded_length_mm=float(attrs["commanded_length_mm"]),
        commanded_speed_mm_per_s=float(attrs["commanded_speed_mm_per_s"]),
        commanded_indentation_mm=float(attrs["commanded_indentation_mm"]),
        tissue_id=str(attrs["tissue_id"]),
        force_rate_hz=float(attrs["force_rate_hz"]),
        position_rate_hz=float(attrs["position_rate_hz"]),
        tactile_rate_hz=float(attrs["tactile_rate_hz"]),
        tactile_full_scale=float(attrs["tactile_full_scale"]),
        extra=_extra_attrs(attrs),
    )


def _extra_attrs(attrs) -> dict:
    """The ``extra_<name>`` attributes, booleans restored from ``extra_bool_keys``."""
    bool_keys = {k for k in str(attrs.get("extra_bool_keys", "")).split(",") if k}
    extra = {}
    for key, value in attrs.items():
        if key.startswith("extra_") and key != "extra_bool_keys":
            name = key[len("extra_"):]
            value = value.item() if isinstance(value, np.generic) else value
            extra[name] = bool(value) if name in bool_keys else value
    return extra


def netcdf_bytes(rec: SweepRecording) -> bytes:
    """The recording's netCDF-4 file (this module's layout) as bytes.

    Written with h5netcdf's own API rather than ``Dataset.to_netcdf``: the same file for
    ``xarray.open_dataset`` (float variables without a ``_FillValue``: a recording's NaN is
    a NaN), in 0.6x the time (measured on a 2 MB sweep: 22 against 36 ms), which a run log
    pays for every sweep it keeps.
    """
    import io

    import h5netcdf

    ds = to_xarray(rec)
    buf = io.BytesIO()
    with h5netcdf.File(buf, "w") as f:
        f.dimensions.update(ds.sizes)
        for name, v in ds.data_vars.items():
            f.create_variable(name, v.dims, data=np.asarray(v.values)).attrs.update(v.attrs)
        f.attrs.update(ds.attrs)
    return buf.getvalue()


def save_netcdf(rec: SweepRecording, path: str | os.PathLike) -> None:
    """Write a recording as netCDF-4 (:func:`netcdf_bytes`), atomically."""
    tmp = Path(path).with_suffix(Path(path).suffix + ".tmp")
    tmp.write_bytes(netcdf_bytes(rec))
    os.replace(tmp, path)


def load_netcdf(path: str | os.PathLike) -> SweepRecording:
    """Read a recording written by :func:`save_netcdf` (validated on load)."""
    import xarray as xr

    with xr.open_dataset(path, engine="h5netcdf") as ds:
        ds.load()
        return from_xarray(ds)
