"""The covariate-conditioned likelihood (:mod:`models.covariate`): its fit on a pooled
library of tissues, zero-shot models for a described phantom, few-shot transfer with
covariates, and its file. One module per concern:

- :mod:`.types`: :class:`CovariateFit`, :class:`CovariateModel`.
- :mod:`.fit`: :func:`fit_covariate_model`.
- :mod:`.predict`: :func:`phi_draws`, :func:`zero_shot`, :func:`population_for`,
  :func:`few_shot_transfer`.
- :mod:`.maps`: :func:`covariates_from_map`.
- :mod:`.store`: :func:`save_covariate_model`, :func:`load_covariate_model`,
  :func:`covariate_model_of`, the shipped model.
"""

from __future__ import annotations

from .fit import fit_covariate_model
from .maps import covariates_from_map
from .predict import few_shot_transfer, phi_draws, population_for, zero_shot
from .store import (
    DEFAULT_COVARIATE_MODEL,
    covariate_model_of,
    load_covariate_model,
    load_default_covariate_model,
    save_covariate_model,
)
from .types import DEFAULT_COVARIATES, STORED_DRAWS, CovariateFit, CovariateModel

__all__ = [
    "DEFAULT_COVARIATES", "DEFAULT_COVARIATE_MODEL", "STORED_DRAWS", "CovariateFit",
    "CovariateModel", "covariate_model_of", "covariates_from_map", "few_shot_transfer",
    "fit_covariate_model", "load_covariate_model", "load_default_covariate_model",
    "phi_draws", "population_for", "save_covariate_model", "zero_shot",
]
