"""The parametrisation: named blocks of ``theta`` -> mixture logits, locations and scales
per cell (``models.mixture``'s docstring), pure JAX."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from .bases import Design
from .spec import MixtureSpec


def _head_params(p: dict, prefix: str, basis, wbasis, scaling, spec: MixtureSpec):
    """(logits, loc, scale) of every cell, shape (m, C), for one head: the nodule density
    (``prefix=""``) or the no-nodule density (``prefix="nn_"``)."""
    center, spread = (scaling[2], scaling[3]) if prefix else (scaling[0], scaling[1])
    loc0 = center + spread * (basis @ p[prefix + "loc_coef"])
    log_s0 = jnp.log(spread) + basis @ p[prefix + "log_scale_coef"]
    n = basis.shape[0]
    if spec.n_components == 1:
        return jnp.zeros((n, 1)), loc0[:, None], jnp.exp(log_s0)[:, None]
    if spec.component_form == "shared":
        shift = spread * p[prefix + "loc_shift"][None, :]
        gaps = jnp.broadcast_to(
            spec.scale_gap_floor + jax.nn.softplus(p[prefix + "scale_gap_raw"]),
            (n, shift.shape[1]))
    else:
        shift = jnp.exp(log_s0)[:, None] * (wbasis @ p[prefix + "loc_shift"].T)
        gaps = spec.scale_gap_floor + jax.nn.softplus(wbasis @ p[prefix + "scale_gap_raw"].T)
    loc = jnp.concatenate([loc0[:, None], loc0[:, None] + shift], axis=1)
    log_s = log_s0[:, None] + jnp.concatenate(
        [jnp.zeros((n, 1)), jnp.cumsum(gaps, axis=1)], axis=1)
    logits = jnp.concatenate([jnp.zeros((n, 1)), wbasis @ p[prefix + "logit_coef"].T], axis=1)
    return logits, loc, jnp.exp(log_s)


def mixture_params(
    params: dict, x: Design, spec: MixtureSpec
) -> tuple[Float[Array, "n C"], Float[Array, "n C"], Float[Array, "n C"]]:
    """Mixture logits, component locations and scales at every design point (pure JAX).

    Args:
        params: the named blocks of :func:`unpack` (one draw; no batch dims).
        x: the design points.
        spec: the mixture's spec.

    Returns:
        (logits, loc, scale) per *cell*, each of shape (m, n_components); loc / scale are
        those of the family's working variable (``models.mixture``'s docstring). Index with
        ``x.cell`` for the points (:func:`row_params`).
    """
    nod = _head_params(params, "", x.basis, x.weight_basis, x.scaling, spec)
    nn = _head_params(params, "nn_", x.nn_basis, x.nn_weight_basis, x.scaling, spec)
    m = jnp.asarray(x.nodule)[:, None]
    return tuple(jnp.where(m, a, b) for a, b in zip(nod, nn, strict=True))


def row_params(params: dict, x: Design, spec: MixtureSpec):
    """:func:`mixture_params` gathered to the n points, each of shape (n, n_components)."""
    return tuple(a[x.cell] for a in mixture_params(params, x, spec))
