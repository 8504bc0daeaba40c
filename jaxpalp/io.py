"""Files of the core: the sensor tables (JSON with a schema version), the one schema /
version check every JSON file of the project makes (:func:`check_schema`), and the
machine description reports carry. (Sweep recordings are read and written by
:mod:`jaxpalp.recording`, campaigns by :mod:`jaxpalp.sim.campaign`.)

The file layout (``schema = "jaxpalp.sensor_tables"``, ``schema_version = 1``)::

    {"schema": "jaxpalp.sensor_tables", "schema_version": 1,
     "name": "...", "synthetic": true|false, "description": "...",
     "grid": {"depths_mm": [...], "stiffnesses_nm_per_rad": [...],
              "k_detect_nm_per_rad": 0.68, "stiffness_range_nm_per_rad": [0.65, 0.94]},
     "tables": {"lateral": {"family": "normal", "weights": [[[...]]], "means": ...,
                            "scales": ...},
                "longitudinal": {...}}}

Arrays are nested lists shaped (n_stiffness, n_depth + 1, n_components); the last cell
along the second axis is "no nodule".
"""

from __future__ import annotations

import json
import os
from importlib import resources
from pathlib import Path

import numpy as np

from .grid import DIRECTIONS, Grid
from .jsonio import JSONSyntaxError, read_json
from .sensor import MixtureTable

TABLES_SCHEMA = "jaxpalp.sensor_tables"
TABLES_SCHEMA_VERSION = 1
#: The shipped synthetic tables (see jaxpalp.synthetic).
SYNTHETIC_TABLES = "synthetic_table_v1.json"


def check_schema(doc, schema: str, version: int, where: str = "", *, sep: str = ": "):
    """Refuse a JSON header of another schema or version (the one check every JSON file
    of the project makes: sensor tables, run-log headers, population priors).

    Args:
        doc: the parsed JSON document (or header).
        schema, version: what its ``schema`` and ``schema_version`` must be.
        where: what to name in the error (a path, a file name); ``sep`` joins it to the
            field ("session.json" + "." gives "session.json.schema").

    Returns:
        ``doc``, checked.

    Raises:
        ValueError: not a JSON object, or another schema or version (named).
    """
    prefix = f"{where}{sep}" if where else ""
    if not isinstance(doc, dict):
        raise ValueError(f"{where or 'document'}: expected a JSON object, got "
                         f"{type(doc).__name__}")
    if doc.get("schema") != schema:
        raise ValueError(f"{prefix}schema: expected {schema!r}, got {doc.get('schema')!r}")
    if doc.get("schema_version") != version:
        raise ValueError(f"{prefix}schema_version: expected {version}, got "
                         f"{doc.get('schema_version')!r}")
    return doc


def save_tables(
    path: str | os.PathLike,
    grid: Grid,
    tables: dict[str, MixtureTable],
    *,
    name: str,
    synthetic: bool,
    description: str = "",
) -> None:
    """Write a grid and its per-direction tables as schema-versioned JSON."""
    doc = {
        "schema": TABLES_SCHEMA,
        "schema_version": TABLES_SCHEMA_VERSION,
        "name": name,
        "synthetic": bool(synthetic),
        "description": description,
        "grid": {
            "depths_mm": grid.depths.tolist(),
            "stiffnesses_nm_per_rad": grid.stiffnesses.tolist(),
            "k_detect_nm_per_rad": grid.k_detect,
            "stiffness_range_nm_per_rad": list(grid.stiffness_range),
        },
        "tables": {
            d: {
                "family": t.family,
                "weights": np.asarray(t.weights, np.float64).tolist(),
                "means": np.asarray(t.means, np.float64).tolist(),
                "scales": np.asarray(t.scales, np.float64).tolist(),
            }
            for d, t in tables.items()
        },
    }
    for d in tables:
        if d not in DIRECTIONS:
            raise ValueError(f"tables: expected directions {DIRECTIONS}, got {d!r}")
    tmp = Path(path).with_suffix(Path(path).suffix + ".tmp")
    tmp.write_text(json.dumps(doc))
    os.replace(tmp, path)


def load_tables(path: str | os.PathLike) -> tuple[Grid, dict[str, MixtureTable], dict]:
    """Read a file written by :func:`save_tables`.

    Returns:
        (grid, tables by direction, metadata with name / synthetic / description).

    Raises:
        ValueError: if the file is not valid JSON, is of another schema or version,
            or a table does not match the grid.
    """
    try:
        doc = read_json(path)
    except JSONSyntaxError as e:
        raise ValueError(f"{path}: not a jaxpalp sensor-table file (invalid JSON: {e})") \
            from None
    check_schema(doc, TABLES_SCHEMA, TABLES_SCHEMA_VERSION, str(path))
    try:
        g = doc["grid"]
        grid = Grid(
            g["depths_mm"], g["stiffnesses_nm_per_rad"], k_detect=g["k_detect_nm_per_rad"],
            stiffness_range=tuple(g["stiffness_range_nm_per_rad"]),
        )
        tables = {}
        for d, t in doc["tables"].items():
            if d not in DIRECTIONS:
                raise ValueError(f"{path}: tables: unknown direction {d!r}")
            table = MixtureTable(t["weights"], t["means"], t["scales"], family=t["family"])
            if table.n_stiffness != grid.n_stiffness or table.n_depth != grid.n_depth:
                raise ValueError(
                    f"{path}: tables.{d}: shape {table.weights.shape} does not match the grid "
                    f"({grid.n_stiffness}, {grid.n_depth + 1}, n_components)"
                )
            tables[d] = table
    except KeyError as e:
        raise ValueError(f"{path}: missing field {e}") from e
    meta = {k: doc.get(k) for k in ("name", "synthetic", "description")}
    return grid, tables, meta


def load_synthetic_tables() -> tuple[Grid, dict[str, MixtureTable], dict]:
    """The shipped synthetic tables on ``Grid.paper()`` (see :mod:`jaxpalp.synthetic`)."""
    ref = resources.files("jaxpalp") / "data" / SYNTHETIC_TABLES
    with resources.as_file(ref) as p:
        return load_tables(p)


def open_netcdf(path: str | os.PathLike, what: str):
    """The netCDF file at ``path`` as a loaded ``xarray.Dataset`` (closed again).

    Raises:
        FileNotFoundError: no such file (``what`` names the kind: "offset campaign").
        ValueError: not a netCDF file.
    """
    import xarray as xr

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such {what} file")
    try:
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            return ds.load()
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: not a netCDF file ({e})") from e


def machine_description() -> str:
    """One line on this machine: CPU model, cores, memory, JAX version and backend."""
    import platform

    import jax

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    mem = ""
    try:
        mem = f", {os.sysconf('SC_PHYS_PAGES') * os.sysconf('SC_PAGE_SIZE') / 2**30:.0f} GiB"
    except (ValueError, OSError, AttributeError):
        pass
    dev = jax.devices()[0]
    return f"{cpu}, {os.cpu_count()} cores{mem}, jax {jax.__version__} on {dev.platform}"
