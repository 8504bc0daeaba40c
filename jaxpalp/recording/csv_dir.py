"""The CSV directory format of a recording, for a lab's own data.

``force.csv`` (header ``time_s,force_n[,indentation_mm]``), ``position.csv``
(``time_s,x_mm,y_mm``), optional ``tactile.csv`` (``time_s,taxel_0,...,taxel_<n-1>``) and
``taxels.csv`` (``x_mm,y_mm``, one row per taxel), and ``metadata.json`` (``schema``,
``schema_version``, ``direction``, ``stiffness_nm_per_rad`` and any of the optional
metadata keys of :meth:`SweepRecording.from_arrays`). Missing samples are written ``nan``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from ..jsonio import read_json
from .header import from_metadata_document, metadata_document, single
from .sweep_recording import SweepRecording


def save_csv_dir(rec: SweepRecording, directory: str | os.PathLike) -> None:
    """Write a recording as a CSV directory (the lab layout in this module's docstring)."""
    single(rec)
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    cols, header = [rec.force_time, rec.force], "time_s,force_n"
    if rec.indentation is not None:
        cols.append(rec.indentation)
        header += ",indentation_mm"
    _write_csv(d / "force.csv", header, np.stack(cols, axis=1))
    _write_csv(d / "position.csv", "time_s,x_mm,y_mm",
               np.stack([rec.position_time, rec.x, rec.y], axis=1))
    if rec.tactile is not None:
        n = rec.tactile.shape[1]
        _write_csv(d / "tactile.csv", "time_s," + ",".join(f"taxel_{i}" for i in range(n)),
                   np.concatenate([rec.tactile_time[:, None], rec.tactile], axis=1))
        _write_csv(d / "taxels.csv", "x_mm,y_mm", rec.taxel_positions)
    (d / "metadata.json").write_text(json.dumps(metadata_document(rec), indent=1))


def load_csv_dir(directory: str | os.PathLike) -> SweepRecording:
    """Read a CSV directory (see the module docstring for the layout); validated."""
    d = Path(directory)
    meta_path = d / "metadata.json"
    if not meta_path.exists():
        raise ValueError(f"metadata.json: expected in {d.name}/, missing")
    meta = read_json(meta_path, "metadata.json")
    fh, force = _read_csv(d / "force.csv", None)
    if fh[:2] != ["time_s", "force_n"] or fh[2:] not in ([], ["indentation_mm"]):
        raise ValueError(f"force.csv: expected header time_s,force_n[,indentation_mm], got "
                         f"{','.join(fh)}")
    _, pos = _read_csv(d / "position.csv", ["time_s", "x_mm", "y_mm"])
    arrays: dict[str, Any] = {
        "force_time": force[:, 0], "force": force[:, 1],
        "indentation": force[:, 2] if force.shape[1] == 3 else None,
        "position_time": pos[:, 0], "x": pos[:, 1], "y": pos[:, 2],
        "tactile_time": None, "tactile": None, "taxel_positions": None,
    }
    if (d / "tactile.csv").exists():
        th, tac = _read_csv(d / "tactile.csv", None)
        expected = ["time_s"] + [f"taxel_{i}" for i in range(len(th) - 1)]
        if th != expected or len(th) < 2:
            raise ValueError(f"tactile.csv: expected header {','.join(expected)}, got "
                             f"{','.join(th)}")
        arrays["tactile_time"], arrays["tactile"] = tac[:, 0], tac[:, 1:]
        if (d / "taxels.csv").exists():
            arrays["taxel_positions"] = _read_csv(d / "taxels.csv", ["x_mm", "y_mm"])[1]
    return from_metadata_document(meta, arrays)


def _write_csv(path: Path, header: str, table: np.ndarray) -> None:
    np.savetxt(path, table, delimiter=",", header=header, comments="", fmt="%.17g")


def _read_csv(path: Path, expected: list[str] | None) -> tuple[list[str], np.ndarray]:
    with open(path) as fh:
        header = [h.strip() for h in fh.readline().strip().split(",")]
    if expected is not None and header != expected:
        raise ValueError(f"{path.name}: expected header {','.join(expected)}, got "
                         f"{','.join(header)}")
    table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2, dtype=np.float64)
    if table.shape[1] != len(header):
        raise ValueError(f"{path.name}: expected {len(header)} columns, got {table.shape[1]}")
    return header, table
