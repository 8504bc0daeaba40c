"""The NumPyro distributions of the mixture, built on ``jaxpalp.families``.

Every density here calls the family's own ``log_prob`` / ``log_cdf`` / ``sample`` (the
functions the controller's ``MixtureTable`` calls too), so the density the fit scores
and the table the controller uses cannot drift apart:

- :class:`Component`: the components of one family, a NumPyro ``Distribution``.
- :func:`family_mixture` / :func:`mixture_distribution`: p(F | d, K), a
  ``MixtureSameFamily`` of :class:`Component`.
- :class:`ZeroBinned` / :func:`calibration_distribution`: what the fit scores, the
  mixture's density for F > 0 and the mean density over the zero bin [0, delta] for
  F = 0 (``docs/models.md``, "Zeros").
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpyro.distributions as dist
from jax.scipy.special import logsumexp
from numpyro.distributions import constraints

from jaxpalp import families

from .bases import Design
from .params import mixture_params
from .spec import MixtureSpec

#: NumPyro's constraint for each support a family can have (``jaxpalp.families.SUPPORTS``).
SUPPORT_CONSTRAINTS = {
    "real": constraints.real,
    "positive": constraints.positive,
    "nonnegative": constraints.nonnegative,
}
#: A prominence (N) inside every family's support: what a zero row is evaluated at before
#: its zero-bin value replaces it (keeps the discarded branch, and its gradient, finite).
_INSIDE_EVERY_SUPPORT = 1.0


class Component(dist.Distribution):
    """Components of one family, batch shape of broadcast(loc, scale).

    A NumPyro distribution whose log density, CDF, moments and draws are the family's
    (:mod:`jaxpalp.families`); its support does not depend on the parameters, so
    ``MixtureSameFamily`` accepts it for every family, the truncated normal included.

    Args:
        family: component family, one of ``jaxpalp.families.FAMILIES``.
        loc, scale: the family's parameters (of the working variable; scale > 0).
    """

    arg_constraints = {"loc": constraints.real, "scale": constraints.positive}
    reparametrized_params = ["loc", "scale"]
    pytree_data_fields = ("loc", "scale")
    pytree_aux_fields = ("family",)

    def __init__(self, family: str, loc, scale, *, validate_args=None):
        self.family = families.check(family)
        self.loc, self.scale = jnp.broadcast_arrays(jnp.asarray(loc), jnp.asarray(scale))
        super().__init__(batch_shape=jnp.shape(self.loc), validate_args=validate_args)

    @property
    def _ops(self) -> families.Family:
        return families.get(self.family)

    @property
    def support(self):
        return SUPPORT_CONSTRAINTS[self._ops.support]

    def log_prob(self, value):
        return self._ops.log_prob(value, self.loc, self.scale)

    def cdf(self, value):
        return jnp.exp(self._ops.log_cdf(value, self.loc, self.scale))

    def sample(self, key, sample_shape=()):
        shape = tuple(sample_shape) + self.batch_shape
        loc, scale = (jnp.broadcast_to(a, shape) for a in (self.loc, self.scale))
        return self._ops.sample(key, loc, scale)

    @property
    def mean(self):
        return self._ops.moments(self.loc, self.scale)[0]

    @property
    def variance(self):
        return self._ops.moments(self.loc, self.scale)[1]


def component_distribution(family: str, loc, scale) -> dist.Distribution:
    """The NumPyro distribution of one family's components (batch shape of loc)."""
    return Component(family, loc, scale)


def family_mixture(family: str, logits, loc, scale) -> dist.MixtureSameFamily:
    """The mixture sum_c softmax(logits)_c p_family(F; loc_c, scale_c), batch shape of
    ``logits[..., 0]`` (the three arrays broadcast; components on the last axis)."""
    logits, loc, scale = jnp.broadcast_arrays(logits, loc, scale)
    return dist.MixtureSameFamily(dist.Categorical(logits=logits), Component(family, loc, scale))


def TruncatedNormalMixture(logits, loc, scale, log_mass=None):  # noqa: N802 (old class name)
    """``family_mixture("truncnormal", ...)``, under the name older code imports.

    ``log_mass`` (log Phi(loc / scale)) is accepted for compatibility and not used: the
    family computes it.
    """
    del log_mass
    return family_mixture("truncnormal", logits, loc, scale)


def mixture_distribution(params: dict, x: Design, spec: MixtureSpec) -> dist.Distribution:
    """p(F | d, K) at every design point, batch shape (n,): a ``MixtureSameFamily`` of
    the spec family's :class:`Component`."""
    logits, loc, scale = mixture_params(params, x, spec)
    c = x.cell
    return family_mixture(spec.family, logits[c], loc[c], scale[c])


def log_mass_below(family: str, loc, scale, upper):
    """log P(F <= upper) of each component: the family's ``log_cdf`` (for the normal the
    mass below 0 counts: a clipped prominence of 0 N was a latent value <= 0)."""
    return families.get(family).log_cdf(upper, loc, scale)


def zero_bin_log_density(logits, loc, scale, zero_bin, family: str):
    """log(P(F <= delta) / delta) under the mixture (logits, loc, scale), shape (..., ).

    ``zero_bin`` (delta, N) <= 0 gives the density at 0 instead (no bin).
    """
    width = jnp.where(zero_bin > 0, zero_bin, 1.0)
    lw = jax.nn.log_softmax(logits, axis=-1)
    binned = logsumexp(lw + log_mass_below(family, loc, scale, width), axis=-1) - jnp.log(width)
    return binned


def _logsumexp_or_neginf(a, axis: int = -1):
    """logsumexp over ``axis``, -inf where every term is -inf, with a zero (not NaN)
    gradient there."""
    some = jnp.any(a > -jnp.inf, axis=axis, keepdims=True)
    out = logsumexp(jnp.where(some, a, 0.0), axis=axis)
    return jnp.where(jnp.squeeze(some, axis), out, -jnp.inf)


def _log_zero_per_cell(lw, loc, scale, zero_bin, family: families.Family):
    """What a row with F = 0 scores in each cell: the log mean density over the zero bin,
    or the log density at 0 when the spec has no bin (``zero_bin`` 0), shape (m,)."""
    at_zero = _logsumexp_or_neginf(lw + family.log_prob(0.0, loc, scale))
    binned = zero_bin_log_density(lw, loc, scale, zero_bin, family.name)
    return jnp.where(zero_bin > 0, binned, at_zero)


class ZeroBinned(dist.Distribution):
    """p(F | d, K) at calibration rows as the fit scores them (batch shape (n,)).

    For F > 0 the mixture's log density (the family's ``log_prob``), for F <= 0 the mean
    density over the zero bin (``docs/models.md``, "Zeros"). The per-cell quantities
    (log weights, locations, scales, the family's ``log_mass``, the zero-bin value) are
    computed once per cell and reach the rows in one gather (one scatter-add in the
    gradient, instead of one per quantity). Sampling is the mixture's
    (:func:`mixture_distribution`).
    """

    arg_constraints = {}
    reparametrized_params = []

    def __init__(self, params: dict, x: Design, spec: MixtureSpec, *, validate_args=None):
        self._sampler = functools.partial(mixture_distribution, params, x, spec)
        self.family = spec.family
        fam = families.get(spec.family)
        logits, loc, scale = mixture_params(params, x, spec)
        lw = jax.nn.log_softmax(logits, axis=-1)
        log_zero = _log_zero_per_cell(lw, loc, scale, x.zero_bin, fam)
        log_mass = jnp.broadcast_to(fam.log_mass(loc, scale), loc.shape)
        table = jnp.concatenate([lw, loc, scale, log_mass, log_zero[:, None]], axis=1)
        rows = table[x.cell]  # one gather of every per-cell quantity
        self.lw, self.loc, self.scale, self.log_mass, log_zero = jnp.split(
            rows, [(i + 1) * loc.shape[1] for i in range(4)], axis=1)
        self.log_zero = log_zero[:, 0]
        super().__init__(batch_shape=self.log_zero.shape, validate_args=validate_args)

    @property
    def support(self):
        return SUPPORT_CONSTRAINTS[families.get(self.family).support]

    def log_prob(self, value):
        f = jnp.asarray(value)
        zero = f <= 0
        safe = jnp.where(zero, _INSIDE_EVERY_SUPPORT, f)
        lp = families.get(self.family).log_prob(safe[..., None], self.loc, self.scale,
                                                self.log_mass)
        return jnp.where(zero, self.log_zero, logsumexp(self.lw + lp, axis=-1))

    def sample(self, key, sample_shape=()):
        return self._sampler().sample(key, sample_shape)


def calibration_distribution(params: dict, x: Design, spec: MixtureSpec) -> dist.Distribution:
    """The distribution the *fit* scores calibration rows with (a :class:`ZeroBinned`):
    :func:`mixture_distribution` with a prominence of 0 N read as the zero bin
    ``x.zero_bin`` (the mixture's density at 0 when ``zero_bin`` is 0)."""
    return ZeroBinned(params, x, spec)
