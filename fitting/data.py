"""Calibration inputs: the campaign Dataset and a tidy CSV, both to ``models.Calibration``.

Two ways in, one internal representation (long form, validated by
:func:`models.calibration.validate`):

- the campaign ``xarray.Dataset`` (``attrs["schema"] = "jaxpalp.campaign"``,
  ``schema_version = 1``): data var ``prominence`` (N) with dims ``direction``,
  ``stiffness`` (Nm/rad), ``condition`` ("d2", "d4", "d6", "d8", "none") and ``trial``,
  the non-dim coord ``depth_mm`` on ``condition`` (NaN = no nodule), an optional bool
  ``valid`` of the same dims (invalid trials are excluded and reported) and an optional
  coord ``site`` on (direction, trial), the sweep line of each trial
  (``Calibration.site``), and the variable ``peak_width_mm``, each sweep's peak width
  (``Calibration.width_mm``);
- a tidy CSV with exactly the columns ``direction,stiffness_nm_per_rad,depth_mm,
  prominence_n`` (any order; an empty ``depth_mm`` = no nodule), so that a lab can bring
  its own measurements.

:func:`synthetic_campaign` builds a Dataset of the campaign schema from the shipped
synthetic sensor tables (``jaxpalp.io.load_synthetic_tables``) for tests and notebooks
that must not depend on the simulator.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from jaxpalp.grid import DIRECTIONS, PROBE_STIFFNESS_RANGE, Grid
from jaxpalp.sensor import MixtureTable
from models.calibration import MIN_TRIALS_PER_CELL, Calibration, condition_label, validate

CAMPAIGN_SCHEMA = "jaxpalp.campaign"
CAMPAIGN_SCHEMA_VERSION = 1
CSV_COLUMNS = ("direction", "stiffness_nm_per_rad", "depth_mm", "prominence_n")
#: The calibrated depths of the paper's phantoms (mm).
PAPER_DEPTHS_MM = (2.0, 4.0, 6.0, 8.0)


def from_campaign(
    ds: xr.Dataset, *, stiffness_range: tuple[float, float] = PROBE_STIFFNESS_RANGE,
    min_trials: int = MIN_TRIALS_PER_CELL, source: str = "campaign",
) -> Calibration:
    """The long-form calibration of a campaign Dataset (schema in the module docstring).

    Trials marked invalid, and NaN prominences, are excluded and reported; cells with
    fewer than ``min_trials`` trials are excluded and reported (1 keeps single sweeps, as
    a few-shot transfer takes them).

    Raises:
        ValueError: naming the attribute, variable or dimension that is wrong.
    """
    if ds.attrs.get("schema") != CAMPAIGN_SCHEMA:
        raise ValueError(
            f"campaign: schema: expected {CAMPAIGN_SCHEMA!r}, got {ds.attrs.get('schema')!r}"
        )
    version = ds.attrs.get("schema_version")
    if version is None or int(version) != CAMPAIGN_SCHEMA_VERSION:
        raise ValueError(
            f"campaign: schema_version: expected {CAMPAIGN_SCHEMA_VERSION}, got {version!r}"
        )
    if "prominence" not in ds:
        raise ValueError("campaign: expected a data variable 'prominence' (N), found none")
    dims = ("direction", "stiffness", "condition", "trial")
    p = ds["prominence"]
    if set(p.dims) != set(dims):
        raise ValueError(f"campaign: prominence: expected dims {dims}, got {p.dims}")
    if "depth_mm" not in ds.coords or ds["depth_mm"].dims != ("condition",):
        raise ValueError("campaign: expected a coordinate depth_mm (mm) on dim 'condition'")
    p = p.transpose(*dims)
    valid = (ds["valid"].transpose(*dims).values.astype(bool) if "valid" in ds
             else np.ones(p.shape, bool))
    shape = p.shape
    direction = np.broadcast_to(ds["direction"].values.astype(str)[:, None, None, None], shape)
    stiff = np.broadcast_to(ds["stiffness"].values.astype(float)[None, :, None, None], shape)
    depth = np.broadcast_to(ds["depth_mm"].values.astype(float)[None, None, :, None], shape)
    notes = []
    n_invalid = int((~valid).sum())
    if n_invalid:
        notes.append(f"excluded {n_invalid} trial(s) marked invalid in the campaign")
    finite = np.isfinite(p.values)
    n_nan = int((valid & ~finite).sum())
    if n_nan:
        notes.append(f"excluded {n_nan} trial(s) with a NaN prominence (not measured)")
    keep = (valid & finite).ravel()
    site = None
    if "site" in ds.coords:  # the sweep line of each (direction, trial): shared errors
        s = ds["site"].transpose("direction", "trial").values.astype(np.int64)
        site = np.broadcast_to(s[:, None, None, :], shape).ravel()[keep]
    width = None
    if "peak_width_mm" in ds:  # each sweep's peak width (models.width)
        w = ds["peak_width_mm"].transpose(*dims).values.astype(float).ravel()[keep]
        width = np.where(np.isfinite(w) & (w > 0), w, np.nan)
    return validate(
        direction.ravel()[keep], stiff.ravel()[keep], depth.ravel()[keep],
        p.values.ravel()[keep], source=source,
        synthetic=bool(int(ds.attrs.get("synthetic", 0))), tissue=str(ds.attrs.get("tissue", "")),
        stiffness_range=stiffness_range, exclusions=tuple(notes), min_trials=min_trials,
        site=site, width_mm=width,
    )


def read_csv(
    path: str | os.PathLike, *, stiffness_range: tuple[float, float] = PROBE_STIFFNESS_RANGE,
    synthetic: bool = False, tissue: str = "", min_trials: int = MIN_TRIALS_PER_CELL,
) -> Calibration:
    """Read a tidy calibration CSV (columns :data:`CSV_COLUMNS`; empty depth = no nodule).

    Raises:
        ValueError: on missing or unknown columns, or a cell that is not a number (naming
            the line and column), and on every refusal of :func:`models.calibration.validate`.
    """
    path = Path(path)
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        header = [c.strip() for c in (reader.fieldnames or [])]
        missing = [c for c in CSV_COLUMNS if c not in header]
        unknown = [c for c in header if c not in CSV_COLUMNS]
        if missing or unknown:
            raise ValueError(
                f"{path}: columns: expected exactly {list(CSV_COLUMNS)}, missing {missing}, "
                f"unknown {unknown}"
            )
        cols = {c: [] for c in CSV_COLUMNS}
        for line, row in enumerate(reader, start=2):
            row = {k.strip(): (v or "").strip() for k, v in row.items() if k is not None}
            cols["direction"].append(row["direction"])
            for c in CSV_COLUMNS[1:]:
                text = row[c]
                if c == "depth_mm" and text == "":
                    cols[c].append(np.nan)
                    continue
                try:
                    cols[c].append(float(text))
                except ValueError:
                    raise ValueError(
                        f"{path}: line {line}: {c}: expected a number"
                        f"{' (or empty for no nodule)' if c == 'depth_mm' else ''}, got {text!r}"
                    ) from None
    if not cols["direction"]:
        raise ValueError(f"{path}: expected calibration rows after the header, found none")
    return validate(
        *(np.asarray(cols[c]) for c in CSV_COLUMNS), source=str(path), synthetic=synthetic,
        tissue=tissue, stiffness_range=stiffness_range, min_trials=min_trials,
    )


def write_csv(calibration: Calibration, path: str | os.PathLike) -> None:
    """Write a calibration as the tidy CSV :func:`read_csv` reads."""
    with Path(path).open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        for row in zip(
            calibration.direction, calibration.stiffness_nm_per_rad, calibration.depth_mm,
            calibration.prominence_n, strict=True,
        ):
            d = "" if not np.isfinite(row[2]) else repr(float(row[2]))
            w.writerow([row[0], repr(float(row[1])), d, repr(float(row[3]))])


def load_calibration(
    path: str | os.PathLike, *, min_trials: int = MIN_TRIALS_PER_CELL
) -> Calibration:
    """A calibration from a ``.csv`` (tidy CSV) or ``.nc`` (campaign Dataset) file.

    ``min_trials``: cells with fewer trials are excluded and reported (1 keeps them all).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such calibration file")
    if path.suffix.lower() == ".csv":
        return read_csv(path, min_trials=min_trials)
    if path.suffix.lower() in (".nc", ".nc4", ".h5"):
        try:
            with xr.open_dataset(path, engine="h5netcdf") as ds:
                return from_campaign(ds.load(), min_trials=min_trials, source=str(path))
        except OSError as e:
            raise ValueError(f"{path}: not a netCDF campaign file ({e})") from e
    raise ValueError(
        f"{path}: expected a .csv (columns {','.join(CSV_COLUMNS)}) or a .nc campaign file"
    )


def synthetic_campaign(
    key: jax.Array,
    *,
    n_trials: int = 25,
    depths_mm: tuple[float, ...] = PAPER_DEPTHS_MM,
    tables: dict[str, MixtureTable] | None = None,
    grid: Grid | None = None,
) -> xr.Dataset:
    """A campaign Dataset of prominences drawn from sensor tables (default: the shipped
    synthetic tables, ``jaxpalp.io.load_synthetic_tables``).

    A prominence is a peak height above a baseline and so >= 0: draws below 0 N (the
    synthetic tables are Gaussian) are redrawn, i.e. the table is truncated to F >= 0.
    Only ``prominence`` and ``valid`` (all true) are filled: the sweeps are not simulated,
    so there is no peak time or position.

    Args:
        key: PRNG key.
        n_trials: trials per (direction, stiffness, condition).
        depths_mm: calibrated depths (mm); each must be a depth of ``grid``.
        tables, grid: sensor tables by direction and their grid (both or neither).

    Returns:
        The Dataset (dims direction, stiffness, condition, trial); attrs ``synthetic=1``.
    """
    if (tables is None) != (grid is None):
        raise ValueError("tables, grid: expected both or neither")
    if tables is None:
        from jaxpalp.io import load_synthetic_tables

        grid, tables, _ = load_synthetic_tables()
    cells = []
    for d in depths_mm:
        cells.append(grid.depth_index(d, exact=True))
    cells.append(grid.n_depth)
    n_k, n_c, n_try = grid.n_stiffness, len(cells), 16
    out = np.zeros((len(DIRECTIONS), n_k, n_c, n_trials))
    for a, direction in enumerate(DIRECTIONS):
        table = tables[direction]
        keys = jax.random.split(jax.random.fold_in(key, a), n_k * n_c * n_trials * n_try)
        ki = jnp.repeat(jnp.arange(n_k), n_c * n_trials * n_try)
        ci = jnp.tile(jnp.repeat(jnp.asarray(cells), n_trials * n_try), n_k)
        draws = jax.vmap(table.sample)(keys, ki, ci)
        draws = np.asarray(draws, np.float64).reshape(n_k, n_c, n_trials, n_try)
        ok = draws >= 0
        first = np.argmax(ok, axis=-1)
        pick = np.take_along_axis(draws, first[..., None], axis=-1)[..., 0]
        out[a] = np.where(ok.any(axis=-1), pick, np.abs(draws[..., 0]))
    depth = np.array([*depths_mm, np.nan])
    return xr.Dataset(
        {
            "prominence": (("direction", "stiffness", "condition", "trial"), out),
            "valid": (("direction", "stiffness", "condition", "trial"), np.ones(out.shape, bool)),
        },
        coords={
            "direction": list(DIRECTIONS),
            "stiffness": np.asarray(grid.stiffnesses),
            "condition": [condition_label(d) for d in depth],
            "depth_mm": ("condition", depth),
            "trial": np.arange(n_trials),
        },
        attrs={
            "schema": CAMPAIGN_SCHEMA, "schema_version": CAMPAIGN_SCHEMA_VERSION,
            "tissue": "synthetic Ecoflex 00-10 (sampled from jaxpalp synthetic tables)",
            "synthetic": 1,
        },
    )
