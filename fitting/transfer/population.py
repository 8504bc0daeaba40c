"""The population prior of the tissue-level parameters: stored with a model, checked, and
kept in a JSON file with a schema version (``jaxpalp transfer --population``).

The prior itself (:class:`models.hierarchical.PopulationPrior`) lives in
:mod:`models.hierarchical`; :func:`fitting.transfer.learn_population` learns one.
"""

from __future__ import annotations

import dataclasses
import json
import os

from jaxpalp.grid import DIRECTIONS
from jaxpalp.io import check_schema
from jaxpalp.jsonio import JSONSyntaxError, read_json
from models.fitted import FittedModel
from models.hierarchical import PopulationPrior, default_population

__all__ = [
    "POPULATION_SCHEMA", "POPULATION_SCHEMA_VERSION", "check_populations", "load_population",
    "population_of", "save_population", "with_population",
]


def population_of(model: FittedModel, direction: str) -> PopulationPrior:
    """The population prior stored in ``model.meta["fit_info"]["population"]``, else the
    default (one source tissue)."""
    pops = (model.meta.get("fit_info") or {}).get("population") or {}
    if direction in pops:
        return PopulationPrior.from_dict(pops[direction])
    return default_population()


def with_population(model: FittedModel, populations: dict[str, PopulationPrior]):
    """A copy of ``model`` that carries ``populations`` (saved with it in the netCDF)."""
    meta = dict(model.meta)
    info = dict(meta.get("fit_info") or {})
    info["population"] = {d: p.to_dict() for d, p in populations.items()}
    meta["fit_info"] = info
    return dataclasses.replace(model, meta=meta)


def check_populations(populations) -> dict[str, PopulationPrior]:
    """Validate a population prior by direction (``None``: an empty dict).

    Raises:
        TypeError: not a dict of :class:`models.hierarchical.PopulationPrior`.
        ValueError: a direction outside ``models.calibration.DIRECTIONS``.
    """
    if populations is None:
        return {}
    if not isinstance(populations, dict):
        raise TypeError(
            f"population: expected a dict of PopulationPrior by direction, got "
            f"{type(populations).__name__}"
        )
    for d, p in populations.items():
        if d not in DIRECTIONS:
            raise ValueError(f"population: expected directions in {DIRECTIONS}, got {d!r}")
        if not isinstance(p, PopulationPrior):
            raise TypeError(
                f"population[{d!r}]: expected a PopulationPrior, got {type(p).__name__}"
            )
    return dict(populations)


#: Schema of a population file (:func:`save_population`).
POPULATION_SCHEMA, POPULATION_SCHEMA_VERSION = "jaxpalp.population", 1


def save_population(populations: dict[str, PopulationPrior], path: str | os.PathLike):
    """Write a population prior by direction as JSON (``jaxpalp transfer --population``):
    ``{"schema": "jaxpalp.population", "schema_version": 1, "populations": {direction:
    {names, loc, scale, n_tissues, df}}}``."""
    pops = check_populations(populations)
    doc = {"schema": POPULATION_SCHEMA, "schema_version": POPULATION_SCHEMA_VERSION,
           "populations": {d: p.to_dict() for d, p in pops.items()}}
    with open(path, "w") as fh:
        json.dump(doc, fh, indent=1)


def load_population(path: str | os.PathLike) -> dict[str, PopulationPrior]:
    """Read a population prior written by :func:`save_population`.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not JSON, another schema or version, not an object by direction, or a
            wrong field (named).
    """
    where = f"population file {os.fspath(path)!r}"
    try:
        raw = read_json(path, where)
    except JSONSyntaxError as e:
        raise ValueError(f"{where}: not JSON ({e})") from None
    check_schema(raw, POPULATION_SCHEMA, POPULATION_SCHEMA_VERSION, where)
    pops = raw.get("populations")
    if not isinstance(pops, dict) or not pops:
        raise ValueError(f"{where}: populations: expected an object by direction "
                         f"{DIRECTIONS}, got {type(pops).__name__}")
    out = {}
    for d, v in pops.items():
        if not isinstance(v, dict):
            raise ValueError(f"population.{d}: expected an object, got {type(v).__name__}")
        out[d] = PopulationPrior.from_dict(v)
    return check_populations(out)

