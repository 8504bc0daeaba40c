"""The covariate model's types: one direction's covariate part, the whole model.

A :class:`CovariateModel` pairs the shared shape's posterior draws (a plain likelihood
model) with, per direction, a :class:`CovariateFit`: the covariates' spec and the joint
draws of the intercept b, the weights W and the latent effect's sd tau
(:mod:`models.covariate`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxpalp.grid import DIRECTIONS
from models.covariate import CovariateSpec
from models.fitted import FittedModel
from models.hierarchical import N_TISSUE, check_spec

__all__ = ["DEFAULT_COVARIATES", "DEFAULT_OPTIONAL", "STORED_DRAWS", "CovariateFit",
           "CovariateModel"]

#: The covariates a library fit uses by default, and those that may be unknown later.
DEFAULT_COVARIATES = ("shear_modulus_kpa", "thickness_mm", "nodule_diameter_mm",
                      "speed_mm_s", "indentation_mm")
DEFAULT_OPTIONAL = ("shear_modulus_kpa",)
#: Joint posterior draws kept in a covariate model's file (thinned evenly).
STORED_DRAWS = 128


@dataclasses.dataclass(frozen=True)
class CovariateFit:
    """One direction's covariate part: spec and joint draws (S = draws).

    Args:
        covariates: the :class:`models.covariate.CovariateSpec`.
        intercept: draws of b, shape (S, 7).
        weights: draws of W, shape (S, n_basis, 7).
        tau: draws of the latent effect's sd, shape (S, 7).
        n_tissues: tissues it was learnt from.
    """

    covariates: CovariateSpec
    intercept: np.ndarray
    weights: np.ndarray
    tau: np.ndarray
    n_tissues: int

    def __post_init__(self):
        s = np.asarray(self.intercept).shape[0]
        want = {"intercept": (s, N_TISSUE), "weights": (s, self.covariates.n_basis, N_TISSUE),
                "tau": (s, N_TISSUE)}
        for name, shape in want.items():
            a = np.asarray(getattr(self, name), np.float64)
            if a.shape != shape or not np.all(np.isfinite(a)):
                raise ValueError(f"covariate fit.{name}: expected finite values of shape "
                                 f"{shape}, got {a.shape}")
            object.__setattr__(self, name, a)
        if np.any(self.tau < 0):
            raise ValueError("covariate fit.tau: expected values >= 0")

    @property
    def n_draws(self) -> int:
        return self.intercept.shape[0]


@dataclasses.dataclass(frozen=True)
class CovariateModel:
    """A covariate-conditioned likelihood: the shared shape and, per direction, the
    covariates' effect on the tissue parameters.

    Args:
        shape: the shared shape's draws (a plain likelihood model: phi = 0, no phantom in
            particular); draw s of a direction pairs with draw s of its covariate fit.
        fits: direction -> :class:`CovariateFit`.
    """

    shape: FittedModel
    fits: dict

    def __post_init__(self):
        for d, cf in self.fits.items():
            if d not in self.shape.fits:
                raise ValueError(f"covariate model: a covariate fit for {d!r} but no shape")
            if self.shape.fit(d).n_draws != cf.n_draws:
                raise ValueError(
                    f"covariate model.{d}: {self.shape.fit(d).n_draws} shape draws but "
                    f"{cf.n_draws} covariate draws (they are joint draws, paired by index)")
            check_spec(self.shape.fit(d).spec)

    def needs(self) -> dict[str, tuple[str, ...]]:
        """The covariates each direction needs (required ones)."""
        return {d: tuple(n for n in cf.covariates.names if n not in cf.covariates.optional)
                for d, cf in self.fits.items()}


def _by_direction(covariates: dict, directions, where: str) -> dict[str, dict]:
    """``{direction: {name: value}}`` from per-direction or shared covariates."""
    if not isinstance(covariates, dict):
        raise TypeError(f"{where}: expected a dict of covariates, got "
                        f"{type(covariates).__name__}")
    if any(k in DIRECTIONS for k in covariates):
        missing = [d for d in directions if d not in covariates]
        if missing:
            raise ValueError(f"{where}: expected covariates for {list(directions)}, "
                             f"missing {missing}")
        return {d: dict(covariates[d]) for d in directions}
    return {d: dict(covariates) for d in directions}


def _jsonable(c):
    if isinstance(c, dict):
        return {str(k): _jsonable(v) for k, v in c.items()}
    return None if c is None else float(c)
