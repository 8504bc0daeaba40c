"""The campaign Dataset's schema, its check, and its netCDF file (h5netcdf).

Schema (``schema = "jaxpalp.campaign"``, ``schema_version = 1``): dims ``direction``
("lateral", "longitudinal"), ``stiffness`` (Nm/rad), ``condition`` ("d2", "d4", "d6",
"d8", "none"), ``trial`` (int); coordinate ``depth_mm`` on ``condition`` (NaN for
"none"); data variables ``prominence`` (N), ``t_peak_s``, ``x_n_mm``, ``y_n_mm``
(direction, stiffness, condition, trial; NaN where undefined), ``valid`` (bool, same
dims; stored as int8), ``shift_mm`` (direction, trial) and ``site_y_mm`` (condition,
trial); attributes ``schema``, ``schema_version``, ``tissue``, ``synthetic`` (1),
``seed``, ``n_raw_kept``.
"""

from __future__ import annotations

import os

import numpy as np

from ..grid import DIRECTIONS
from ..io import check_schema
from ..recording.header import netcdf_header

CAMPAIGN_SCHEMA = "jaxpalp.campaign"
CAMPAIGN_SCHEMA_VERSION = 1
CONDITIONS = ("d2", "d4", "d6", "d8", "none")
CONDITION_DEPTHS_MM = (2.0, 4.0, 6.0, 8.0, float("nan"))
#: The per-sweep data variables and their dims.
DATA_VARS = ("prominence", "t_peak_s", "x_n_mm", "y_n_mm", "valid")
CELL_DIMS = ("direction", "stiffness", "condition", "trial")
#: The attributes besides the schema header.
ATTRS = ("tissue", "synthetic", "seed", "n_raw_kept")


def save_campaign(ds, path: str | os.PathLike) -> None:
    """Write a campaign Dataset to netCDF (h5netcdf), checking its schema first."""
    check_campaign(ds)
    out = ds.copy()
    out["valid"] = out["valid"].astype(np.int8)
    out.to_netcdf(path, engine="h5netcdf")


def load_campaign(path: str | os.PathLike):
    """Read a campaign Dataset from netCDF and check its schema.

    Raises:
        ValueError: naming the field, if the file is not a version-1 campaign.
    """
    import xarray as xr

    with xr.open_dataset(path, engine="h5netcdf") as f:
        ds = f.load()
    if "valid" in ds:
        ds["valid"] = ds["valid"].astype(bool)
    check_campaign(ds)
    return ds


def check_campaign(ds) -> None:
    """Check a Dataset against the campaign schema; raise ``ValueError`` naming the field."""
    check_schema(netcdf_header(ds.attrs), CAMPAIGN_SCHEMA, CAMPAIGN_SCHEMA_VERSION,
                 "campaign.attrs", sep=".")
    for a in ATTRS:
        if a not in ds.attrs:
            raise ValueError(f"campaign.attrs[{a!r}]: expected it to be present")
    for v in DATA_VARS:
        if v not in ds:
            raise ValueError(f"campaign.{v}: expected a data variable with dims {CELL_DIMS}")
        if tuple(ds[v].dims) != CELL_DIMS:
            raise ValueError(f"campaign.{v}: expected dims {CELL_DIMS}, got {tuple(ds[v].dims)}")
    if "shift_mm" not in ds or tuple(ds["shift_mm"].dims) != ("direction", "trial"):
        raise ValueError("campaign.shift_mm: expected a data variable with dims "
                         "('direction', 'trial')")
    if "depth_mm" not in ds.coords or tuple(ds["depth_mm"].dims) != ("condition",):
        raise ValueError("campaign.depth_mm: expected a coordinate on 'condition'")
    bad = [c for c in ds["condition"].values.tolist() if c not in CONDITIONS]
    if bad:
        raise ValueError(f"campaign.condition: expected names from {CONDITIONS}, got {bad}")
    bad = [d for d in ds["direction"].values.tolist() if d not in DIRECTIONS]
    if bad:
        raise ValueError(f"campaign.direction: expected names from {DIRECTIONS}, got {bad}")
