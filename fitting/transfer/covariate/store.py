"""The covariate model's file: one netCDF likelihood-model file (schema
``jaxpalp.likelihood_model``) whose draws are the shared shape's and whose
``fit_info["covariate"]`` block (schema ``jaxpalp.covariate_model``) holds the
covariates' spec and the draws of (b, W, tau); and the shipped covariate model.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np

from jaxpalp.io import check_schema
from models.covariate import COVARIATE_SCHEMA, COVARIATE_SCHEMA_VERSION, CovariateSpec
from models.fitted import FittedModel, read_netcdf, write_netcdf
from models.hierarchical import TISSUE_PARAMS

from .types import CovariateFit, CovariateModel

__all__ = ["DEFAULT_COVARIATE_MODEL", "covariate_model_of", "load_covariate_model",
           "load_default_covariate_model", "save_covariate_model"]


def _with_block(model: CovariateModel) -> CovariateModel:
    """The model with its covariate block written into the shape's ``fit_info``."""
    block = {"schema": COVARIATE_SCHEMA, "schema_version": COVARIATE_SCHEMA_VERSION,
             "tissue_params": list(TISSUE_PARAMS), "directions": {}}
    for d, cf in model.fits.items():
        block["directions"][d] = {
            "covariates": cf.covariates.to_dict(), "n_tissues": cf.n_tissues,
            "intercept": _round(cf.intercept), "weights": _round(cf.weights),
            "tau": _round(cf.tau)}
    meta = dict(model.shape.meta)
    fi = dict(meta.get("fit_info") or {})
    fi["covariate"] = block
    meta["fit_info"] = fi
    return CovariateModel(dataclasses.replace(model.shape, meta=meta), model.fits)


def _round(a: np.ndarray) -> list:
    return np.asarray([float(f"{v:.6g}") for v in np.ravel(a)]).reshape(a.shape).tolist()


def covariate_model_of(model: FittedModel, where: str = "model") -> CovariateModel:
    """The :class:`CovariateModel` stored in a likelihood model's ``fit_info``.

    Raises:
        ValueError: the model has no covariate block (a plain fit or transfer), another
            schema / version, or a wrong field (named).
    """
    block = (model.meta.get("fit_info") or {}).get("covariate")
    if block is None:
        raise ValueError(
            f"{where}: not a covariate model (no fit_info.covariate block): fit one with "
            f"fitting.transfer.fit_covariate_model on a library of phantoms")
    check_schema(block, COVARIATE_SCHEMA, COVARIATE_SCHEMA_VERSION, f"{where}.covariate")
    if list(block.get("tissue_params", [])) != list(TISSUE_PARAMS):
        raise ValueError(f"{where}.covariate.tissue_params: expected {list(TISSUE_PARAMS)}")
    fits = {}
    for d, v in (block.get("directions") or {}).items():
        w = f"{where}.covariate.directions.{d}"
        try:
            spec = CovariateSpec.from_dict(v["covariates"], f"{w}.covariates")
            fits[d] = CovariateFit(spec, np.asarray(v["intercept"], np.float64),
                                   np.asarray(v["weights"], np.float64),
                                   np.asarray(v["tau"], np.float64), int(v["n_tissues"]))
        except KeyError as e:
            raise ValueError(f"{w}: missing field {e}") from e
    if not fits:
        raise ValueError(f"{where}.covariate.directions: expected a fit per direction, got "
                         f"none")
    return CovariateModel(model, fits)


def save_covariate_model(model: CovariateModel, path: str | os.PathLike) -> None:
    """Write a covariate model as one likelihood-model netCDF file."""
    write_netcdf(_with_block(model).shape, path)


def load_covariate_model(path: str | os.PathLike) -> CovariateModel:
    """Read a covariate model written by :func:`save_covariate_model`."""
    return covariate_model_of(read_netcdf(path), os.fspath(path))


#: The shipped covariate model (``models`` package data; synthetic): fitted by
#: ``benchmarks/eval_transfer.py --covariate`` (full sizes) on 16 simulated library
#: phantoms and the source phantom (degree 1; its span is in its ``CovariateSpec``;
#: docs/transfer.md).
DEFAULT_COVARIATE_MODEL = "synthetic_covariate_v2.nc"


def load_default_covariate_model() -> CovariateModel:
    """The shipped covariate model (:data:`DEFAULT_COVARIATE_MODEL`)."""
    from importlib import resources

    ref = resources.files("models") / "data" / DEFAULT_COVARIATE_MODEL
    with resources.as_file(ref) as p:
        return load_covariate_model(p)
