"""The inference settings as records: one for SVI, one for NUTS, validated once.

Every fit of :mod:`fitting` (``fit_svi``, ``fit_nuts``, ``transfer``, ``learn_population``,
``fit_covariate_model``, ``fit_site_effect``) takes its optimiser or sampler settings as one
of these records (as optax bundles an optimiser's hyper-parameters and numpyro's
``MCMC`` its sampler's), passes it through to the one inference runner
(:mod:`fitting.inference`) unchanged, and records it in the model's ``fit_info``. The
command line builds them from its options; a bad value is refused where the record is
made, naming the field.

Each fit has its own defaults (the module constants below), because what converges
differs: a whole campaign's mixture fit runs a longer budget at a tighter tolerance than a
few-shot transfer, whose loss is noisier than any fixed tolerance.
"""

from __future__ import annotations

import dataclasses
import math

import optax

from .inference import LEARNING_RATE, check_guide, default_optimizer

__all__ = ["FIT_NUTS", "FIT_SVI", "POPULATION_SVI", "SITE_NUTS", "TRANSFER_NUTS",
           "TRANSFER_SVI", "CHAIN_METHODS", "NUTSConfig", "SVIConfig"]

#: NumPyro's ways of running several chains.
CHAIN_METHODS = ("sequential", "vectorized", "parallel")


def _int_at_least(name: str, v, lo: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int | float) or int(v) != v or int(v) < lo:
        raise ValueError(f"{name}: expected an integer >= {lo}, got {v!r}")
    return int(v)


def _positive(name: str, v, allow_zero: bool = False) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        f = math.nan
    if not math.isfinite(f) or f < 0 or (f == 0 and not allow_zero):
        raise ValueError(f"{name}: expected a finite number {'>=' if allow_zero else '>'} 0, "
                         f"got {v!r}")
    return f


@dataclasses.dataclass(frozen=True)
class SVIConfig:
    """The settings of one SVI fit (:func:`fitting.inference.run_svi`).

    Attributes:
        guide: the autoguide, a key of :data:`fitting.inference.GUIDES` ("normal":
            mean-field, "mvn": full covariance, "delta": MAP, one draw).
        max_steps: step budget per fit (whole chunks).
        chunk: optimiser steps per jitted chunk (the stop rule's window).
        tol: the stop rule's fixed part, nats per observation and chunk
            (:func:`fitting.inference.chunk_converged`).
        learning_rate: the default optimiser's step (Adam with clipping,
            :func:`fitting.inference.default_optimizer`).
        num_draws: guide draws kept as the posterior sample.
        optimizer: an optax ``GradientTransformation`` replacing the default one
            (``learning_rate`` is then unused).

    Raises:
        ValueError: naming the field, for an unknown guide or a value out of range.
    """

    guide: str = "normal"
    max_steps: int = 6000
    chunk: int = 250
    tol: float = 2e-4
    learning_rate: float = LEARNING_RATE
    num_draws: int = 400
    optimizer: optax.GradientTransformation | None = None

    def __post_init__(self):
        check_guide(self.guide)
        for name in ("max_steps", "chunk", "num_draws"):
            object.__setattr__(self, name, _int_at_least(f"svi.{name}", getattr(self, name), 1))
        object.__setattr__(self, "tol", _positive("svi.tol", self.tol, allow_zero=True))
        object.__setattr__(self, "learning_rate",
                           _positive("svi.learning_rate", self.learning_rate))

    def replace(self, **changes) -> SVIConfig:
        """A copy with ``changes`` (validated again)."""
        return dataclasses.replace(self, **changes)

    def opt(self) -> optax.GradientTransformation:
        """The optimiser: ``optimizer`` if given, else the (cached) default at
        ``learning_rate``."""
        return self.optimizer if self.optimizer is not None else default_optimizer(
            self.learning_rate)

    def to_dict(self) -> dict:
        """The settings as JSON values (the optimiser by name only)."""
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        d["optimizer"] = "default" if self.optimizer is None else "custom"
        return d


@dataclasses.dataclass(frozen=True)
class NUTSConfig:
    """The settings of one NUTS run (:func:`fitting.inference.nuts_sampler`).

    Attributes:
        num_warmup: adaptation steps per chain.
        num_samples: kept draws per chain.
        num_chains: chains (>= 2 for R-hat).
        chain_method: NumPyro's "sequential", "vectorized" or "parallel" (:data:`CHAIN_METHODS`).
        target_accept: the step-size adaptation's target acceptance probability, in (0, 1).
        max_tree_depth: tree-depth cap (2^depth leapfrog steps per draw).

    Raises:
        ValueError: naming the field, for a value out of range.
    """

    num_warmup: int = 500
    num_samples: int = 500
    num_chains: int = 1
    chain_method: str = "sequential"
    target_accept: float = 0.85
    max_tree_depth: int = 10

    def __post_init__(self):
        for name in ("num_warmup", "num_samples", "num_chains", "max_tree_depth"):
            object.__setattr__(self, name, _int_at_least(f"nuts.{name}", getattr(self, name), 1))
        if self.chain_method not in CHAIN_METHODS:
            raise ValueError(f"nuts.chain_method: expected one of {CHAIN_METHODS}, got "
                             f"{self.chain_method!r}")
        ta = _positive("nuts.target_accept", self.target_accept)
        if not ta < 1:
            raise ValueError(f"nuts.target_accept: expected a value in (0, 1), got "
                             f"{self.target_accept!r}")
        object.__setattr__(self, "target_accept", ta)

    def replace(self, **changes) -> NUTSConfig:
        """A copy with ``changes`` (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


#: ``fit_svi``'s (and ``fit_nuts(init="svi")``'s start): a whole campaign.
FIT_SVI = SVIConfig()
#: ``fit_nuts``'s: 4 chains for R-hat, a short warm-up (the Laplace metric is fixed).
FIT_NUTS = NUTSConfig(num_warmup=200, num_samples=1000, num_chains=4, max_tree_depth=8)
#: ``transfer``'s and ``fit_covariate_model``'s: the full-covariance guide (the tissue
#: parameters trade off on a few sweeps), a looser tolerance for a noisier loss.
TRANSFER_SVI = SVIConfig(guide="mvn", max_steps=4000, tol=1e-3)
#: ``learn_population``'s joint fit (mean field over T tissues and the population).
POPULATION_SVI = SVIConfig(guide="normal", max_steps=4000, tol=1e-3)
#: The hierarchical and covariate fits' NUTS (the latent scale's funnel: a higher target).
TRANSFER_NUTS = NUTSConfig(num_warmup=500, num_samples=500, num_chains=1, target_accept=0.9)
#: ``fit_site_effect``'s (one chain on the site model).
SITE_NUTS = NUTSConfig(num_warmup=500, num_samples=500, num_chains=1)
