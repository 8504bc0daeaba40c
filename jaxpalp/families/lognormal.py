"""The log-normal family: log F ~ N(loc, scale), support F > 0 (N)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.scipy.special import log_ndtr

from ._base import Family, no_mass_lost, normal_log_pdf, standard_points


def _safe_log(f):
    """(log F where F > 0, else 0; F > 0): the log without NaN outside the support."""
    pos = f > 0
    return jnp.log(jnp.where(pos, f, 1.0)), pos


def log_prob(f, loc, scale, log_mass=None):
    """log N(log F; loc, scale) - log F (1/N); -inf for F <= 0 (``log_mass`` is 0 for
    this family, see ``Family``)."""
    lm = no_mass_lost(loc, scale) if log_mass is None else log_mass
    logf, pos = _safe_log(f)
    return jnp.where(pos, normal_log_pdf(logf, loc, scale) - lm - logf, -jnp.inf)


def log_cdf(upper, loc, scale):
    """log P(F <= upper) = log Phi((log upper - loc) / scale); -inf for upper <= 0."""
    logu, pos = _safe_log(upper)
    return jnp.where(pos, log_ndtr((logu - loc) / scale), -jnp.inf)


def moments(loc, scale):
    """Mean exp(loc + scale^2 / 2) (N), variance (exp(scale^2) - 1) exp(2 loc + scale^2)."""
    s2 = scale * scale
    mean = jnp.exp(loc + 0.5 * s2)
    var = jnp.expm1(s2) * jnp.exp(2.0 * loc + s2)
    return mean, var


def sample(key, loc, scale):
    """exp(loc + scale eps), eps ~ N(0, 1), shape of broadcast(loc, scale)."""
    loc, scale = jnp.broadcast_arrays(loc, scale)
    return jnp.exp(loc + scale * jax.random.normal(key, loc.shape, loc.dtype))


def quadrature_points(loc, scale, z):
    """exp(loc + scale z) of every component, sorted (see ``Family``)."""
    return jnp.sort(jnp.exp(standard_points(loc, scale, z)), axis=-1)


def working(f):
    """y = log F (-inf at 0 N, NaN below)."""
    return jnp.log(f)


def log_jacobian(f):
    """log |d log F / dF| = -log F."""
    return -jnp.log(f)


def in_support(f):
    """F > 0."""
    return f > 0


FAMILY = Family(
    name="lognormal",
    support="positive",
    log_prob=log_prob,
    log_mass=no_mass_lost,
    log_cdf=log_cdf,
    moments=moments,
    sample=sample,
    quadrature_points=quadrature_points,
    working=working,
    log_jacobian=log_jacobian,
    in_support=in_support,
)
