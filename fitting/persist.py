"""Saving and loading fitted likelihood models: netCDF with a schema version, never pickle.

The layout is documented (and implemented, so that ``models.load_default`` needs no
``fitting``) in :mod:`models.fitted`: schema ``"jaxpalp.likelihood_model"`` version 1,
the controller grid, per direction the mixture spec and the posterior draws.
"""

from __future__ import annotations

import os

from models.fitted import SCHEMA, SCHEMA_VERSION, FittedModel, read_netcdf, write_netcdf

__all__ = ["SCHEMA", "SCHEMA_VERSION", "load", "save"]


def save(fitted: FittedModel, path: str | os.PathLike) -> None:
    """Write a fitted model (``fit_svi`` / ``fit_nuts``) to a netCDF file, atomically."""
    if not isinstance(fitted, FittedModel):
        raise TypeError(f"fitted: expected a models.FittedModel, got {type(fitted)!r}")
    write_netcdf(fitted, path)


def load(path: str | os.PathLike) -> FittedModel:
    """Read a model saved by :func:`save` or ``jaxpalp fit``.

    Raises:
        FileNotFoundError: if there is no such file.
        ValueError: if it is not a netCDF likelihood model, or of another schema version.
    """
    return read_netcdf(path)
