"""The campaign Dataset's schema, its check, and its netCDF file (h5netcdf).

Schema (``schema = "jaxpalp.campaign"``, ``schema_version = 1``): dims ``direction``
("lateral", "longitudinal"), ``stiffness`` (Nm/rad), ``condition`` ("d2", "d4", "d6",
"d8", "none"), ``trial`` (int); coordinate ``depth_mm`` on ``condition`` (NaN for
"none"); data variables ``prominence`` (N), ``t_peak_s``, ``x_n_mm``, ``y_n_mm``
(direction, stiffness, condition, trial; NaN where undefined), ``valid`` (bool, same
dims; stored as int8), ``shift_mm`` (direction, trial) and ``site_y_mm`` (condition,
trial); attributes ``schema``, ``schema_version``, ``tissue``, ``synthetic`` (1),
``seed``, ``n_raw_kept``.

Optional, checked where present (both writers, ``jaxpalp.sim.campaign`` and
``hw.calibrate``, write the first two): coordinates ``site`` and ``repeat`` (int, on
(direction, trial)): the sweep line of a (direction, condition) a trial sweeps, and the
repeat on it, so that a model can separate the error shared by the repeated sweeps of
one site from the sweep-to-sweep error; and per sweep (cell dims) ``quality`` (int16
bit mask of :data:`QUALITY_FLAGS`, CF ``flag_masks`` / ``flag_meanings`` attributes),
``nan_fraction`` (the largest fraction of missing samples of a stream), ``sequence``
(the sweep's place in the rig's order, -1: not measured) and ``recording`` (the raw
recording's file, relative to the ``run_log`` attribute; "" where none).

:func:`build_campaign` is the one constructor of the Dataset, :func:`save_campaign` /
:func:`load_campaign` its one writer and reader.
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
#: The per-sweep quality flags, bit i of ``quality`` for flag i: the signal pipeline's
#: peak at the edge of the sweeping period (no peak found in P3), a prominence clipped at
#: 0 N, saturated taxels, missing samples interpolated, a sweep aborted by a safety limit
#: (no features), and a recording the pipeline refused (no features).
QUALITY_FLAGS = ("no_peak", "clipped", "tactile_saturated", "nan_interpolated", "aborted",
                 "failed")
#: Optional per-sweep variables (cell dims) and their fill values.
OPTIONAL_CELL_VARS = {"quality": 0, "nan_fraction": float("nan"), "sequence": -1,
                      "recording": "", "peak_width_mm": float("nan"),
                      "nodule_x_mm": float("nan")}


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
    for c in ("site", "repeat"):
        if c in ds.coords and tuple(ds[c].dims) != ("direction", "trial"):
            raise ValueError(f"campaign.{c}: expected a coordinate on ('direction', 'trial'), "
                             f"got {tuple(ds[c].dims)}")
    for v in OPTIONAL_CELL_VARS:
        if v in ds and tuple(ds[v].dims) != CELL_DIMS:
            raise ValueError(f"campaign.{v}: expected dims {CELL_DIMS}, got "
                             f"{tuple(ds[v].dims)}")


def quality_bits(**flags) -> int:
    """The ``quality`` mask of the flags set (keyword names from :data:`QUALITY_FLAGS`)."""
    bad = sorted(set(flags) - set(QUALITY_FLAGS))
    if bad:
        raise ValueError(f"quality.{bad[0]}: expected flags from {QUALITY_FLAGS}")
    return sum(1 << i for i, f in enumerate(QUALITY_FLAGS) if flags.get(f))


def quality_names(bits: int) -> list[str]:
    """The flags set in a ``quality`` mask."""
    return [f for i, f in enumerate(QUALITY_FLAGS) if int(bits) >> i & 1]


def build_campaign(data: dict, *, stiffnesses, conditions, shift_mm, site_y_mm, attrs: dict,
                   site=None, repeat=None, extra: dict | None = None):
    """The campaign Dataset (both writers build it here).

    Args:
        data: {name: (n_direction, n_stiffness, n_condition, n_trial) array} for name in
            ``DATA_VARS`` (both directions of ``DIRECTIONS``, in order).
        stiffnesses: the levels (Nm/rad); conditions: names from ``CONDITIONS``.
        shift_mm: (n_direction, n_trial) lateral shift (mm); site_y_mm: (n_condition,
            n_trial) site y (mm).
        attrs: ``ATTRS`` (and any other attributes).
        site, repeat: optional (n_direction, n_trial) int coordinates.
        extra: optional per-sweep variables of ``OPTIONAL_CELL_VARS`` (cell dims).

    Returns:
        The Dataset, checked by :func:`check_campaign`.
    """
    import xarray as xr

    conds = list(conditions)
    shift = np.asarray(shift_mm, float)
    coords = {
        "direction": list(DIRECTIONS),
        "stiffness": ("stiffness", np.asarray(stiffnesses, float), {"units": "Nm/rad"}),
        "condition": conds,
        "trial": np.arange(shift.shape[1]),
        "depth_mm": ("condition", np.asarray(
            [CONDITION_DEPTHS_MM[CONDITIONS.index(c)] for c in conds]), {"units": "mm"}),
    }
    if site is not None:
        coords["site"] = (("direction", "trial"), np.asarray(site, np.int64))
        coords["repeat"] = (("direction", "trial"), np.asarray(repeat, np.int64))
    units = {"prominence": "N", "t_peak_s": "s", "x_n_mm": "mm", "y_n_mm": "mm"}
    variables = {v: (CELL_DIMS, data[v], {"units": units[v]} if v in units else {})
                 for v in DATA_VARS}
    variables["shift_mm"] = (("direction", "trial"), shift, {"units": "mm"})
    variables["site_y_mm"] = (("condition", "trial"), np.asarray(site_y_mm, float),
                              {"units": "mm"})
    for v, a in (extra or {}).items():
        if v not in OPTIONAL_CELL_VARS:
            raise ValueError(f"campaign.{v}: expected an optional variable from "
                             f"{tuple(OPTIONAL_CELL_VARS)}")
        meta = {}
        if v == "quality":
            a = np.asarray(a, np.int16)
            meta = {"flag_masks": [1 << i for i in range(len(QUALITY_FLAGS))],
                    "flag_meanings": " ".join(QUALITY_FLAGS)}
        if v in ("peak_width_mm", "nodule_x_mm"):
            meta = {"units": "mm"}
        variables[v] = (CELL_DIMS, a, meta)
    ds = xr.Dataset(variables, coords=coords, attrs={
        "schema": CAMPAIGN_SCHEMA, "schema_version": CAMPAIGN_SCHEMA_VERSION, **attrs})
    check_campaign(ds)
    return ds

