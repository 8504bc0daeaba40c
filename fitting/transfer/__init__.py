"""Transfer a fitted likelihood model to a new tissue from a few labelled sweeps.

The paper's likelihoods hold for one tissue thickness, nodule size and sweep speed
(Discussion). :func:`transfer` keeps the source model's shape over (depth, stiffness) and
re-learns the tissue-level parameters of :mod:`models.hierarchical` (prominence offset,
depth contrast, stiffness response, noise scale; per direction) from as few as
:data:`MIN_SWEEPS` labelled sweeps on the new tissue (known depth, or known to have no
nodule), by SVI or NUTS on the one inference runner (:mod:`fitting.inference`). The
posterior draws of the moved shape are an ordinary :class:`models.FittedModel`, so
``models.predictive_table`` carries the remaining uncertainty into the controller's
tables.

:func:`learn_population` learns the population prior of the tissue-level parameters from
several source tissues' calibrations (the hierarchical model with T tissues, or per-tissue
transfers summarised by moments; optionally Student-t tails); without it the prior is
:func:`models.hierarchical.default_population`. :func:`save_population` /
:func:`load_population` keep one in a JSON file (``jaxpalp transfer --population``).
benchmarks/eval_transfer.py learns it from simulated source phantoms that are none of
its targets and uses it for every target.

Modules, one concern each:

- :mod:`.inputs`: :func:`load_new_calibration`, :func:`check_compatible`.
- :mod:`.population`: the population prior stored with a model and in its JSON file.
- :mod:`.hierarchy`: the hierarchical model's rows, shape prior and fit on the runner.
- :mod:`.api`: :func:`transfer`, :func:`learn_population`.
- :mod:`.fewshot`: :func:`split_trials`, :func:`few_shot` (resampling simulated campaigns),
  :func:`few_shot_cells` (a campaign's sweeps at planned cells).
- :mod:`.evaluation`: :func:`controller_grid`, :func:`closed_loop` (on
  ``jaxpalp.studies.episodes``'s batched episodes).
- :mod:`.library`: :func:`library_design`, :func:`simulate_library` (simulated phantoms
  spanning the covariates).
- :mod:`.covariate`: the covariate-conditioned likelihood (:mod:`models.covariate`):
  :func:`fit_covariate_model`, :func:`zero_shot` (a described phantom, no sweeps),
  :func:`few_shot_transfer` (:func:`transfer` with the covariates' population prior),
  :func:`covariates_from_map`, :func:`save_covariate_model` / :func:`load_covariate_model`.
- :mod:`.active`: :func:`active_plan` (the first few sweeps that pin a described
  phantom's latent tissue effect fastest: greedy on the expected information),
  :func:`node_tables`, :func:`plan_information`.
"""

from __future__ import annotations

from ..inference import GUIDES
from .active import ActivePlan, active_plan, node_tables, plan_information
from .api import METHODS, POPULATION_METHODS, learn_population, transfer
from .covariate import (
    DEFAULT_COVARIATE_MODEL,
    DEFAULT_COVARIATES,
    CovariateFit,
    CovariateModel,
    covariate_model_of,
    covariates_from_map,
    few_shot_transfer,
    fit_covariate_model,
    load_covariate_model,
    load_default_covariate_model,
    phi_draws,
    population_for,
    save_covariate_model,
    zero_shot,
)
from .fewshot import FEW_SHOT_DESIGNS, few_shot, few_shot_cells, split_trials
from .hierarchy import PAD_SIZES, SHAPE_SD_FLOOR, shape_prior
from .holdout import PREDICTIVE_DRAWS, closed_loop, controller_grid
from .inputs import MIN_SWEEPS, MIN_SWEEPS_PER_DIRECTION, check_compatible, load_new_calibration
from .library import LIBRARY_SPAN, library_covariates, library_design, simulate_library
from .population import (
    POPULATION_SCHEMA,
    POPULATION_SCHEMA_VERSION,
    check_populations,
    load_population,
    population_of,
    save_population,
    with_population,
)

__all__ = [
    "FEW_SHOT_DESIGNS", "GUIDES", "METHODS", "MIN_SWEEPS", "MIN_SWEEPS_PER_DIRECTION",
    "PAD_SIZES", "POPULATION_METHODS", "POPULATION_SCHEMA", "POPULATION_SCHEMA_VERSION",
    "PREDICTIVE_DRAWS", "SHAPE_SD_FLOOR", "check_compatible", "check_populations",
    "closed_loop", "controller_grid", "few_shot", "learn_population", "load_new_calibration",
    "load_population", "population_of", "save_population", "shape_prior", "split_trials",
    "transfer", "with_population",
    "DEFAULT_COVARIATES", "DEFAULT_COVARIATE_MODEL", "LIBRARY_SPAN", "CovariateFit",
    "CovariateModel",
    "covariate_model_of", "covariates_from_map", "few_shot_transfer", "fit_covariate_model",
    "library_covariates", "library_design", "load_covariate_model",
    "load_default_covariate_model", "phi_draws",
    "population_for", "save_covariate_model", "simulate_library", "zero_shot",
    "ActivePlan", "active_plan", "few_shot_cells", "node_tables", "plan_information",
]
