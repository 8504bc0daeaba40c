"""The stacked likelihood of a sweep: both directions' sensor tables in one array program
(Eq. 3's p_K(F | cell) as one gather and one family density)."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax.scipy.special import logsumexp
from jaxtyping import Array, Float, Int

from .. import families
from ..sensor import MixtureTable


class SweepLikelihood(NamedTuple):
    """The sensor tables of both directions, stacked, with each component's log weight
    and log mass folded into one constant: the per-sweep likelihood as one gather and one
    family density (:func:`sweep_log_lik`). Computed once per controller.

    Attributes:
        log_weight: log w - log Z (Z: the family's ``log_mass``), -inf for padding,
            (2, n_stiffness, n_depth + 1, C): lateral, then longitudinal.
        loc, scale: the components' parameters, same shape (padding: 0 and 1).
    """

    log_weight: Float[Array, "2 S n_cell C"]
    loc: Float[Array, "2 S n_cell C"]
    scale: Float[Array, "2 S n_cell C"]


def sweep_likelihood(lateral: MixtureTable, longitudinal: MixtureTable) -> SweepLikelihood:
    """Stack two tables of one family into a :class:`SweepLikelihood` (components padded
    with zero weight to the larger count).

    Raises:
        ValueError: if the two tables' families or leading shapes differ.
    """
    if lateral.family != longitudinal.family:
        raise ValueError(
            f"longitudinal.family: expected the lateral table's {lateral.family!r} to stack "
            f"them, got {longitudinal.family!r}"
        )
    if lateral.weights.shape[:2] != longitudinal.weights.shape[:2]:
        raise ValueError(
            f"longitudinal: expected the lateral table's leading shape "
            f"{tuple(lateral.weights.shape[:2])}, got {tuple(longitudinal.weights.shape[:2])}"
        )
    c = max(lateral.n_components, longitudinal.n_components)
    family = lateral.component_family
    parts = []
    for t in (lateral, longitudinal):
        pad = [(0, 0), (0, 0), (0, c - t.n_components)]
        lw = jnp.log(t.weights) - family.log_mass(t.means, t.scales)
        parts.append((
            jnp.pad(lw, pad, constant_values=-jnp.inf),
            jnp.pad(t.means, pad, constant_values=0.0),
            jnp.pad(t.scales, pad, constant_values=1.0),
        ))
    return SweepLikelihood(*(jnp.stack(p) for p in zip(*parts, strict=True)))


def sweep_log_lik(
    lik: SweepLikelihood, family: str, f: Float[Array, ""], direction: Int[Array, ""],
    stiffness_index: Int[Array, ""],
) -> Float[Array, " n_cell"]:
    """log p_K(F | cell) of one sweep (the direction's table at one stiffness index),
    every cell: :meth:`jaxpalp.MixtureTable.log_prob_at` of that table."""
    d = jnp.clip(direction, 0, 1)
    fam = families.get(family)
    lp = fam.log_prob(f, lik.loc[d, stiffness_index], lik.scale[d, stiffness_index],
                      log_mass=0.0)
    return logsumexp(lik.log_weight[d, stiffness_index] + lp, axis=-1)
