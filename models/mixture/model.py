"""The NumPyro model of one direction's calibration rows, and jitted log densities at
rows for one or many parameter draws."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpyro

from .bases import Design, _jnp_design
from .distributions import calibration_distribution, mixture_distribution
from .priors import sample_params
from .spec import MixtureSpec


def likelihood_model(x: Design, prominence_n=None, *, spec: MixtureSpec) -> None:
    """The NumPyro model of one direction's calibration rows.

    Args:
        x: the rows' design (see :func:`design`).
        prominence_n: observed F (N), shape (n,), or None to sample from the prior
            predictive.
        spec: the mixture's spec (static).
    """
    params = sample_params(spec)
    mix = calibration_distribution(params, x, spec)
    with numpyro.plate("obs", x.cell.shape[0]):
        numpyro.sample("F", mix, obs=prominence_n)


@functools.partial(jax.jit, static_argnames="spec")
def _log_prob(params: dict, x: Design, f, spec: MixtureSpec):
    return mixture_distribution(params, x, spec).log_prob(f)


@functools.partial(jax.jit, static_argnames="spec")
def _batched_log_prob(draws: dict, x: Design, f, spec: MixtureSpec):
    return jax.lax.map(lambda p: mixture_distribution(p, x, spec).log_prob(f), draws)


def log_prob(params: dict, spec: MixtureSpec, f, depth_mm, stiffness_nm_per_rad) -> jax.Array:
    """log p(F | d, K) at rows (d NaN: no nodule) for one parameter draw, shape (n,)."""
    x = _jnp_design(depth_mm, stiffness_nm_per_rad, spec)
    p = {k: jnp.asarray(v) for k, v in params.items()}
    return _log_prob(p, x, jnp.atleast_1d(jnp.asarray(f)), spec)


def batched_log_prob(draws: dict, spec: MixtureSpec, f, depth_mm, stiffness_nm_per_rad):
    """log p(F | d, K, theta_s) for each of S draws (leading dim S of every block), (S, n)."""
    x = _jnp_design(depth_mm, stiffness_nm_per_rad, spec)
    p = {k: jnp.asarray(v) for k, v in draws.items()}
    return _batched_log_prob(p, x, jnp.atleast_1d(jnp.asarray(f)), spec)
