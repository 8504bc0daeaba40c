"""The truncated normal family: N(loc, scale) truncated to F >= 0 (N).

``loc`` and ``scale`` are those of the untruncated normal; the kept mass is
Phi(loc / scale), so log p(F) = log N(F; loc, scale) - log Phi(loc / scale) for F >= 0.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.scipy.special import log_ndtr, ndtr, ndtri

from ._base import LOG_SQRT_2PI, Family, normal_log_pdf, standard_points, zeros_like_f


def log_mass(loc, scale):
    """log Phi(loc / scale), the log of the untruncated normal's mass on F >= 0."""
    return log_ndtr(loc / scale)


_log_mass = log_mass  # log_prob's argument of the same name shadows it


def log_prob(f, loc, scale, log_mass=None):
    """log N(F; loc, scale) - log Phi(loc / scale) (1/N); -inf for F < 0.

    ``log_mass``: :func:`log_mass` of (loc, scale) if the caller computed it already.
    """
    lm = _log_mass(loc, scale) if log_mass is None else log_mass
    lp = normal_log_pdf(f, loc, scale) - lm
    return jnp.where(f >= 0, lp, -jnp.inf)


def log_cdf(upper, loc, scale):
    """log P(0 <= X <= upper | X >= 0) for X ~ N(loc, scale); -inf for upper < 0.

    The difference of two normal tails is taken on the side where it does not cancel:
    lower tails when loc >= 0, upper tails when loc < 0 (log(e^a - e^b) for b < a is
    written a + log(-expm1(b - a)), with b - a kept below -1e-6, where float32 cannot
    tell the two tails apart).
    """
    z0, z1 = -loc / scale, (upper - loc) / scale
    a, b = log_ndtr(z1), log_ndtr(z0)
    top, bot = log_ndtr(-z0), log_ndtr(-z1)
    lower_form = a + jnp.log(-jnp.expm1(jnp.minimum(b - a, -1e-6))) - top
    upper_form = jnp.log(-jnp.expm1(jnp.minimum(bot - top, -1e-6)))
    return jnp.where(upper >= 0, jnp.where(loc >= 0, lower_form, upper_form), -jnp.inf)


def moments(loc, scale):
    """Mean loc + scale lam and variance scale^2 (1 + alpha lam - lam^2) (N, N^2), with
    alpha = -loc / scale and the inverse Mills ratio lam = phi(alpha) / (1 - Phi(alpha))
    (computed in log space)."""
    alpha = -loc / scale
    log_phi = -0.5 * alpha * alpha - LOG_SQRT_2PI
    lam = jnp.exp(log_phi - log_ndtr(-alpha))
    mean = loc + scale * lam
    var = scale * scale * (1.0 + alpha * lam - lam * lam)
    return mean, jnp.maximum(var, 0.0)


def sample(key, loc, scale):
    """An inverse-CDF draw on the kept tail [Phi(-loc / scale), 1), shape of
    broadcast(loc, scale); never below 0 N."""
    loc, scale = jnp.broadcast_arrays(loc, scale)
    lo = ndtr(-loc / scale)
    u = jax.random.uniform(key, loc.shape, loc.dtype, minval=0.0, maxval=1.0)
    p = lo + u * (1.0 - lo)
    p = jnp.clip(p, jnp.finfo(jnp.result_type(p)).tiny, 1.0 - 1e-7)
    return jnp.maximum(loc + scale * ndtri(p), 0.0)


def quadrature_points(loc, scale, z):
    """loc + scale z of every component clipped at 0 N, and 0 N itself (the density
    jumps there), sorted (see ``Family``)."""
    pts = jnp.maximum(standard_points(loc, scale, z), 0.0)
    zero = jnp.zeros(pts.shape[:-1] + (1,), pts.dtype)
    return jnp.sort(jnp.concatenate([pts, zero], axis=-1), axis=-1)


def working(f):
    """y = F."""
    return jnp.asarray(f)


def in_support(f):
    """F >= 0."""
    return f >= 0


FAMILY = Family(
    name="truncnormal",
    support="nonnegative",
    log_prob=log_prob,
    log_mass=log_mass,
    log_cdf=log_cdf,
    moments=moments,
    sample=sample,
    quadrature_points=quadrature_points,
    working=working,
    log_jacobian=zeros_like_f,
    in_support=in_support,
)
