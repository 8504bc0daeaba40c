"""The normal family: F ~ N(loc, scale), F real (a prominence clipped at 0 N below it)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.scipy.special import log_ndtr

from ._base import Family, no_mass_lost, normal_log_pdf, standard_points, zeros_like_f


def log_prob(f, loc, scale, log_mass=None):
    """log N(F; loc, scale) (1/N); ``log_mass`` is 0 for this family (``Family``)."""
    lm = no_mass_lost(loc, scale) if log_mass is None else log_mass
    return normal_log_pdf(f, loc, scale) - lm


def log_cdf(upper, loc, scale):
    """log P(F <= upper) = log Phi((upper - loc) / scale); for upper = 0 N this is the mass
    the clip at 0 N turned into a zero."""
    return log_ndtr((upper - loc) / scale)


def moments(loc, scale):
    """Mean loc (N) and variance scale^2 (N^2)."""
    loc, scale = jnp.broadcast_arrays(loc, scale)
    return loc, scale * scale


def sample(key, loc, scale):
    """loc + scale eps, eps ~ N(0, 1), shape of broadcast(loc, scale)."""
    loc, scale = jnp.broadcast_arrays(loc, scale)
    return loc + scale * jax.random.normal(key, loc.shape, loc.dtype)


def quadrature_points(loc, scale, z):
    """The points loc + scale z of every component, sorted (see ``Family``)."""
    return jnp.sort(standard_points(loc, scale, z), axis=-1)


def working(f):
    """y = F."""
    return jnp.asarray(f)


def in_support(f):
    """Every finite or infinite real F (False only for NaN)."""
    return ~jnp.isnan(f)


FAMILY = Family(
    name="normal",
    support="real",
    log_prob=log_prob,
    log_mass=no_mass_lost,
    log_cdf=log_cdf,
    moments=moments,
    sample=sample,
    quadrature_points=quadrature_points,
    working=working,
    log_jacobian=zeros_like_f,
    in_support=in_support,
)
