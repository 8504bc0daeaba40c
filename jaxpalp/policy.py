"""Stiffness selection for longitudinal sweeps (Algorithm 1, line 6-9).

Rules, all pure and jittable:

- :func:`min_variance` — the paper's rule: argmin over K of Var(F_K) under the
  predictive mixture p_K(F) = sum_d P(d) p_K(F | d) (Eq. 2).
- :func:`expected_information_gain` — the mutual information I(F; d) in nats between
  the next prominence and the depth under the current belief, for every K; the
  ``"eig"`` rule takes its argmax.
- :func:`fixed` and :func:`random` — baselines for comparison.

Quadrature for I(F; d)
----------------------
I_K(F; d) = integral over F of sum_d P(d) p_K(F|d) [log p_K(F|d) - log p_K(F)], with
p_K(F) = sum_d P(d) p_K(F|d). The components of one stiffness level have very
different widths (a few hundredths of a newton deep, tenths shallow), so no single
component's Gauss rule resolves the others' peaks. The integral is therefore taken by
the trapezoid rule on the union of every nodule component's own points
loc + scale z, z in linspace(-6, 6, ``n_points``) (the family's ``quadrature_points`` in
:mod:`jaxpalp.families`: mapped through exp for lognormal components, clipped at 0, with
0 itself, for truncated normals).
With the default 25 points per component it agrees with a dense 400,001-point
trapezoid reference to 5e-4 nats on random three-component tables whose widths differ
fifteen-fold, and to 3e-5 on the synthetic tables (``tests/test_policy.py`` asserts 1e-3).

The grid and the densities of every cell on it do not depend on the belief, so
:func:`eig_nodes` computes them once per table (the controller caches them). Per
decision two matrix-vector products with P(d) remain (the predictive p_K(F) on the
grid, shifted so that it cannot underflow, and sum_d P(d) p log p); batched over
episodes they become matrix products.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.special import logsumexp
from jaxtyping import Array, Float, Int, PRNGKeyArray

from .belief import Belief
from .sensor import MixtureTable

#: Default number of grid points per nodule component for the I(F; d) quadrature.
EIG_POINTS = 25


def predictive_moments(
    belief: Belief, table: MixtureTable
) -> tuple[Float[Array, " n_stiffness"], Float[Array, " n_stiffness"]]:
    """Mean and variance of F_K under p_K(F) = sum_d P(d) p_K(F | d) (Eq. 2).

    Args:
        belief: current belief (only P(d) is used: the predictive is given a nodule).
        table: the longitudinal sensor table, (n_stiffness, n_depth + 1, n_components).

    Returns:
        (mean, variance), each (n_stiffness,), in N and N^2.
    """
    p_d = jnp.exp(belief.log_p_depth)
    m = table.mean()[:, :-1]
    v = table.variance()[:, :-1]
    mean = m @ p_d
    var = (v + (m - mean[:, None]) ** 2) @ p_d
    return mean, var


def min_variance(belief: Belief, table: MixtureTable) -> Int[Array, ""]:
    """The paper's rule: the stiffness index minimising Var(F_K) under Eq. 2."""
    _, var = predictive_moments(belief, table)
    return jnp.argmin(var)


class EIGNodes(NamedTuple):
    """Belief-independent quadrature data of one table for :func:`eig_from_nodes`.

    Attributes:
        pdf_log_pdf: p_K(F_i | d) log p_K(F_i | d) on the grid (0 where p = 0),
            (S, n_F, D).
        scaled: exp(log p_K(F_i | d) - row_max), (S, n_F, D).
        row_max: max over d of log p_K(F_i | d), (S, n_F).
        weights: trapezoid weights of the grid (N), (S, n_F).
    """

    pdf_log_pdf: Float[Array, "S F D"]
    scaled: Float[Array, "S F D"]
    row_max: Float[Array, "S F"]
    weights: Float[Array, "S F"]


_LOG_FLOOR = -1.0e4


def _trapezoid_weights(points: Array) -> Array:
    """Trapezoid weights of sorted points along the last axis."""
    gaps = jnp.diff(points, axis=-1)
    pad = jnp.zeros(points.shape[:-1] + (1,), points.dtype)
    return 0.5 * (jnp.concatenate([gaps, pad], -1) + jnp.concatenate([pad, gaps], -1))


def eig_nodes(table: MixtureTable, n_points: int = EIG_POINTS) -> EIGNodes:
    """The quadrature grid and densities of ``table`` for the information-gain rule.

    Args:
        table: sensor table, (n_stiffness, n_depth + 1, n_components).
        n_points: grid points per nodule component (static).
    """
    s, _, c = table.weights.shape
    means = table.means[:, :-1]
    scales = table.scales[:, :-1]
    family = table.component_family
    z = jnp.linspace(-6.0, 6.0, n_points)
    grid = family.quadrature_points(means.reshape(s, -1), scales.reshape(s, -1), z)
    # log p_K(F_i | d) for every level, grid point and depth cell: (S, n_F, D)
    lp = family.log_prob(grid[:, :, None, None], means[:, None], scales[:, None])
    log_pdf = logsumexp(jnp.log(table.weights[:, None, :-1]) + lp, axis=-1)
    row_max = jnp.max(log_pdf, axis=-1)
    row_max = jnp.where(jnp.isfinite(row_max), row_max, 0.0)
    scaled = jnp.exp(log_pdf - row_max[..., None])
    pdf = jnp.exp(log_pdf)
    return EIGNodes(
        pdf_log_pdf=jnp.where(pdf > 0, pdf * jnp.maximum(log_pdf, _LOG_FLOOR), 0.0),
        scaled=scaled,
        row_max=row_max,
        weights=_trapezoid_weights(grid),
    )


def eig_from_nodes(belief: Belief, nodes: EIGNodes) -> Float[Array, " n_stiffness"]:
    """I_K(F; d) in nats for every stiffness, from precomputed :class:`EIGNodes`.

    On the grid, sum_d P(d) p(F|d) [log p(F|d) - log p(F)] = A(F) - p(F) log p(F) with
    A = sum_d P(d) p(F|d) log p(F|d): two matrix-vector products with P(d).
    """
    log_p = belief.log_p_depth
    shift = jnp.max(log_p)
    p_d = jnp.exp(log_p)
    a = nodes.pdf_log_pdf @ p_d  # (S, n_F)
    pred_scaled = nodes.scaled @ jnp.exp(log_p - shift)
    tiny = jnp.finfo(pred_scaled.dtype).tiny
    log_pred = jnp.log(jnp.maximum(pred_scaled, tiny)) + nodes.row_max + shift
    integrand = a - jnp.exp(log_pred) * log_pred
    return jnp.maximum(jnp.sum(nodes.weights * integrand, axis=-1), 0.0)


def expected_information_gain(
    belief: Belief, table: MixtureTable, n_points: int = EIG_POINTS
) -> Float[Array, " n_stiffness"]:
    """Mutual information I(F_K; d) in nats for every stiffness level.

    The expected reduction of the depth entropy by the next sweep at stiffness K, under
    the current P(d) and the nodule cells of ``table`` (see the module docstring for the
    quadrature). Its argmax is the ``"eig"`` rule.

    Args:
        belief: current belief.
        table: sensor table, (n_stiffness, n_depth + 1, n_components).
        n_points: grid points per nodule component (static).

    Returns:
        (n_stiffness,) values in nats.
    """
    return eig_from_nodes(belief, eig_nodes(table, n_points))


def max_information_gain(belief: Belief, nodes: EIGNodes) -> Int[Array, ""]:
    """The ``"eig"`` rule: the stiffness index maximising I(F_K; d)."""
    return jnp.argmax(eig_from_nodes(belief, nodes))


def fixed(index: int | Int[Array, ""]) -> Int[Array, ""]:
    """A fixed stiffness index (the paper's comparison keeps K = 0.68 throughout)."""
    return jnp.asarray(index, jnp.int32)


def random(key: PRNGKeyArray, n_stiffness: int) -> Int[Array, ""]:
    """A stiffness index drawn uniformly from the n_stiffness levels."""
    return jax.random.randint(key, (), 0, n_stiffness)
