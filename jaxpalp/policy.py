"""Stiffness selection for longitudinal sweeps (Algorithm 1, line 6-9).

Rules, all pure and jittable:

- :func:`min_variance` — the paper's rule: argmin over K of Var(F_K) under the
  predictive mixture p_K(F) = sum_d P(d) p_K(F | d) (Eq. 2).
- :func:`information_gain` — the mutual information I(F; d) in nats between the next
  prominence and the depth under the current belief, for every K, on a quadrature of
  ``EIG_NODES`` nodes per level (:func:`eig_quadrature`); the ``"eig"`` rule takes its
  argmax. :func:`expected_information_gain` is its dense reference.
- :func:`presence_information` — the mutual information I(F; N) in nats between a
  lateral sweep's prominence and the nodule's presence, for every K, on the same
  quadrature over every cell of the lateral table (``eig_quadrature(..., presence=True)``);
  the controller's ``lateral_rule="info"`` takes its argmax (:func:`max_presence_information`)
  instead of the paper's fixed K_detect.
- :func:`fixed` and :func:`random` — baselines for comparison.

Quadrature for I(F; d)
----------------------
I_K(F; d) = integral over F of sum_d P(d) p_K(F|d) [log p_K(F|d) - log p_K(F)], with
p_K(F) = sum_d P(d) p_K(F|d). The components of one stiffness level have very
different widths (0.006-0.04 N on the shipped model, 0.01-0.3 N on random tables), so no single
component's Gauss rule resolves the others' peaks.

The rule (:func:`eig_quadrature`, :func:`information_gain`) writes the integral against the
flat-belief predictive r_K(F) = (1/D) sum_d p_K(F|d): with q_d = p_K(F|d) / r_K(F) (at most
D) and s = sum_d P(d) q_d = p_K(F) / r_K(F),

    I_K = integral r_K(F) [sum_d P(d) q_d log q_d - s log s] dF,

and takes it by the midpoint rule in t = Lambda_K(F), the distribution function of a node
density lambda_K on [F_lo, F_hi] (8 scales beyond every nodule component): 75 % an
equal-weight mixture of every nodule component broadened ``NODE_BROADENING``-fold, 25 %
uniform. The nodes F_i = Lambda_K^{-1}((i + 1/2) / n) sit densest where the narrowest
components are, the broadening and the uniform share keep F(t) smooth (the integrand
vanishes, with its derivatives, at both ends), so the rule converges fast: with the default
n = 64 nodes per level it agrees with a dense trapezoid to 1e-4 nats on the shipped model,
and with 128 (the default for more than ``MANY_COMPONENTS`` components per cell) to 3e-4
on the KDE route, whose 50 kernels per cell are as narrow as 0.0017 N
(``tests/test_eig_fast.py``). With the weights m_i = r_K(F_i) / (n lambda_K(F_i)),

    I_K ~ sum_d P(d) B_Kd - sum_i m_i s_i log s_i,   s_i = sum_d P(d) q_d(F_i),
    B_Kd = sum_i m_i q_d(F_i) log q_d(F_i),

so per decision one (n x D) matrix-vector product per level, n logs, and a (S x D) one;
batched over episodes they are matrix products. A point-mass belief gives exactly 0.

Quadrature for I(F; N)
----------------------
The presence N is two classes: a nodule, whose density is the mixture over the current
P(d), p_K(F | N) = sum_d P(d) p_K(F | d) (Eq. 2), and none, p_K(F | no nodule). With
P(N) = pi and p_K(F) = pi p_K(F|N) + (1 - pi) p_K(F|no nodule),

    I_K(F; N) = integral pi p(F|N) log(p(F|N) / p(F)) + (1 - pi) p(F|none) log(p(F|none)
                / p(F)) dF,

taken by the same rule with r_K the flat predictive over every cell of the lateral table
(the depths and no nodule; ``eig_quadrature(table, presence=True)``): with a = sum_d P(d)
q_d, b = q_none and s = pi a + (1 - pi) b at the nodes,

    I_K ~ sum_i m_i [pi a_i log a_i + (1 - pi) b_i log b_i - s_i log s_i].

The dense reference (:func:`expected_information_gain`, :func:`eig_nodes`) keeps the
trapezoid on the union of every nodule component's own points loc + scale z,
z in linspace(-6, 6, ``n_points``) (the family's ``quadrature_points``): with 25 points per
component it agrees with a dense 400,001-point trapezoid to 5e-4 nats on random
three-component tables whose widths differ fifteen-fold (``tests/test_policy.py``), at
D C n_points points per level (2,326 on the shipped model).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import logsumexp, xlogy
from jaxtyping import Array, Float, Int, PRNGKeyArray

from .belief import Belief
from .sensor import MixtureTable

#: Grid points per nodule component of the dense I(F; d) reference (:func:`eig_nodes`).
EIG_POINTS = 25
#: Nodes per stiffness level of the information-gain rule's quadrature (:func:`eig_quadrature`),
#: and for tables of many narrow components (the KDE route: one kernel per calibration
#: trial, more than ``MANY_COMPONENTS`` per cell), whose density has more features.
EIG_NODES = 64
EIG_NODES_MANY = 128
MANY_COMPONENTS = 8
#: Broadening of the components in the node density lambda_K, and its uniform share.
NODE_BROADENING = 2.0
NODE_UNIFORM = 0.25
#: Points of the fine grid on which Lambda_K is inverted, and the bracket (scales).
_FINE_POINTS = 4096
_SPAN = 8.0


def cell_moments(
    table: MixtureTable,
) -> tuple[Float[Array, "n_stiffness n_depth"], Float[Array, "n_stiffness n_depth"]]:
    """Mean (N) and variance (N^2) of F_K given each depth cell: the belief-independent
    part of :func:`predictive_moments` (the controller computes it once)."""
    return table.mean()[:, :-1], table.variance()[:, :-1]


def moments_from_cells(
    belief: Belief, cell_mean: Float[Array, "S D"], cell_var: Float[Array, "S D"]
) -> tuple[Float[Array, " n_stiffness"], Float[Array, " n_stiffness"]]:
    """Mean and variance of F_K under Eq. 2 from the cells' moments (law of total
    variance): two matrix-vector products with P(d)."""
    p_d = jnp.exp(belief.log_p_depth)
    mean = cell_mean @ p_d
    var = (cell_var + (cell_mean - mean[:, None]) ** 2) @ p_d
    return mean, var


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
    return moments_from_cells(belief, *cell_moments(table))


def min_variance(belief: Belief, table: MixtureTable) -> Int[Array, ""]:
    """The paper's rule: the stiffness index minimising Var(F_K) under Eq. 2."""
    return min_variance_from_cells(belief, *cell_moments(table))


def min_variance_from_cells(
    belief: Belief, cell_mean: Float[Array, "S D"], cell_var: Float[Array, "S D"]
) -> Int[Array, ""]:
    """:func:`min_variance` from :func:`cell_moments` computed once."""
    return jnp.argmin(moments_from_cells(belief, cell_mean, cell_var)[1])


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
    """Mutual information I(F_K; d) in nats for every stiffness level: the dense reference.

    The expected reduction of the depth entropy by the next sweep at stiffness K, under
    the current P(d) and the nodule cells of ``table`` (see the module docstring for the
    quadrature). The ``"eig"`` rule takes the argmax of :func:`information_gain`, which
    ranks the levels as this does at a fraction of the cost (``tests/test_eig_fast.py``).

    Args:
        belief: current belief.
        table: sensor table, (n_stiffness, n_depth + 1, n_components).
        n_points: grid points per nodule component (static).

    Returns:
        (n_stiffness,) values in nats.
    """
    return eig_from_nodes(belief, eig_nodes(table, n_points))


class EIGQuadrature(NamedTuple):
    """Belief-independent data of the information-gain rule (:func:`information_gain`).

    Attributes:
        ratio: q_d(F_i) = p_K(F_i | d) / r_K(F_i), (S, n, D); at most D.
        mass: the weights m_i = r_K(F_i) / (n lambda_K(F_i)), (S, n); they sum to ~1.
        self_info: B_Kd = sum_i m_i q_d log q_d, (S, D).
        nodes: the nodes F_i (N), (S, n).
    """

    ratio: Float[Array, "S n D"]
    mass: Float[Array, "S n"]
    self_info: Float[Array, "S D"]
    nodes: Float[Array, "S n"]


def _bracket(table: MixtureTable, w, loc, scale):
    """[F_lo, F_hi] per level (N): ``_SPAN`` scales beyond every weighted nodule component,
    in the family's working variable, within the support."""
    lo = jnp.min(jnp.where(w > 0, loc - _SPAN * scale, jnp.inf), axis=(1, 2))
    hi = jnp.max(jnp.where(w > 0, loc + _SPAN * scale, -jnp.inf), axis=(1, 2))
    if table.family == "lognormal":
        return jnp.exp(lo), jnp.exp(hi), True
    if table.family == "truncnormal":
        lo = jnp.maximum(lo, 0.0)
    return lo, hi, False


def default_nodes(table: MixtureTable) -> int:
    """Nodes per level for ``table``: ``EIG_NODES``, or ``EIG_NODES_MANY`` for more than
    ``MANY_COMPONENTS`` components per cell."""
    return EIG_NODES_MANY if table.n_components > MANY_COMPONENTS else EIG_NODES


def eig_quadrature(
    table: MixtureTable, n_nodes: int | None = None, *, presence: bool = False
) -> EIGQuadrature:
    """The nodes and weights of the information-gain rule for ``table`` (module docstring).

    Args:
        table: sensor table, (n_stiffness, n_depth + 1, n_components); its nodule cells
            are used (``presence=False``: I(F; d), :func:`information_gain`), or every
            cell, no nodule last (``presence=True``: I(F; N),
            :func:`presence_information`; the arrays then have n_depth + 1 cells).
        n_nodes: nodes per stiffness level, >= 2; None: :func:`default_nodes`.

    Returns:
        The :class:`EIGQuadrature`; computed once per table (the controller caches it).

    Raises:
        ValueError: for fewer than 2 nodes.
    """
    n_nodes = default_nodes(table) if n_nodes is None else int(n_nodes)
    if n_nodes < 2:
        raise ValueError(f"n_nodes: expected >= 2 nodes per stiffness level, got {n_nodes}")
    return _eig_quadrature(table, n_nodes, bool(presence))


@partial(jax.jit, static_argnames=("n_nodes", "presence"))
def _eig_quadrature(table: MixtureTable, n_nodes: int, presence: bool = False) -> EIGQuadrature:
    family = table.component_family
    cells = slice(None) if presence else slice(None, -1)
    w, loc, scale = table.weights[:, cells], table.means[:, cells], table.scales[:, cells]
    dtype = loc.dtype
    n_depth = w.shape[1]
    log_w = jnp.log(w)
    # node density: equal weight on every weighted component, broadened, plus a floor
    log_eq = jnp.where(w > 0, 0.0, -jnp.inf)
    log_eq = log_eq - logsumexp(log_eq, axis=(1, 2), keepdims=True)
    f_lo, f_hi, geometric = _bracket(table, w, loc, scale)
    t = jnp.linspace(0.0, 1.0, _FINE_POINTS, dtype=dtype)
    if geometric:  # log-normal: fine grid uniform in log F
        fine = jnp.exp(jnp.log(f_lo)[:, None] + jnp.log(f_hi / f_lo)[:, None] * t)
    else:
        fine = f_lo[:, None] + (f_hi - f_lo)[:, None] * t

    # the truncation's log mass once per component (not once per point)
    log_mass = family.log_mass(loc, scale) + jnp.zeros_like(loc)
    log_mass_wide = family.log_mass(loc, NODE_BROADENING * scale) + jnp.zeros_like(loc)

    def density(f, lq, m, sd, lmw, lo, hi):  # lambda_K at points f (1/N), (n,)
        lp = family.log_prob(f[:, None, None], m, NODE_BROADENING * sd, log_mass=lmw)
        mix = jnp.exp(logsumexp(lq + lp, axis=(1, 2)))
        # the floor is uniform in the working variable (log F for the log-normal)
        floor = 1.0 / (f * jnp.log(hi / lo)) if geometric else 1.0 / (hi - lo)
        return (1.0 - NODE_UNIFORM) * mix + NODE_UNIFORM * floor

    def per_level(args):
        g, lq, lw, m, sd, lm, lmw, lo, hi = args
        lam = density(g, lq, m, sd, lmw, lo, hi)
        cum = jnp.concatenate(
            [jnp.zeros((1,), dtype), jnp.cumsum(0.5 * (lam[1:] + lam[:-1]) * jnp.diff(g))]
        )
        u = (jnp.arange(n_nodes, dtype=dtype) + 0.5) / n_nodes
        nodes = jnp.interp(u * cum[-1], cum, g)
        lam_nodes = density(nodes, lq, m, sd, lmw, lo, hi) / cum[-1]
        lp = family.log_prob(nodes[:, None, None], m, sd, log_mass=lm)
        lp = logsumexp(lw + lp, axis=-1)  # (n, D)
        log_r = logsumexp(lp, axis=-1) - jnp.log(n_depth)
        ratio = jnp.where(jnp.isfinite(log_r)[:, None], jnp.exp(lp - log_r[:, None]), 0.0)
        mass = jnp.exp(log_r) / (n_nodes * lam_nodes)
        return ratio, mass, nodes

    # levels in batches that keep the fine grid's (points x components) block near 32 MB
    per_level_block = _FINE_POINTS * int(np.prod(loc.shape[1:]))
    batch = max(1, min(int(loc.shape[0]), (1 << 23) // per_level_block))
    args = (fine, log_eq, log_w, loc, scale, log_mass, log_mass_wide, f_lo, f_hi)
    if batch >= loc.shape[0]:
        ratio, mass, nodes = jax.vmap(lambda *a: per_level(a))(*args)
    else:
        ratio, mass, nodes = jax.lax.map(per_level, args, batch_size=batch)
    self_info = jnp.einsum("sn,snd->sd", mass, xlogy(ratio, ratio))
    return EIGQuadrature(ratio=ratio, mass=mass, self_info=self_info, nodes=nodes)


def information_gain(belief: Belief, quad: EIGQuadrature) -> Float[Array, " n_stiffness"]:
    """I_K(F; d) in nats for every stiffness, by the rule's quadrature (module docstring).

    Args:
        belief: current belief (only P(d) is used; the rule sees the calibrated marginal
            densities, with or without a site effect in the belief).
        quad: :func:`eig_quadrature` of the longitudinal table.

    Returns:
        (n_stiffness,) values in nats, >= 0.
    """
    p_d = jnp.exp(belief.log_p_depth)
    s = quad.ratio @ p_d  # (S, n): p_K(F_i) / r_K(F_i)
    return jnp.maximum(quad.self_info @ p_d - jnp.sum(quad.mass * xlogy(s, s), axis=-1), 0.0)


def max_information_gain(belief: Belief, quad: EIGQuadrature) -> Int[Array, ""]:
    """The ``"eig"`` rule: the stiffness index maximising I(F_K; d) (:func:`information_gain`)."""
    return jnp.argmax(information_gain(belief, quad))


def presence_information(belief: Belief, quad: EIGQuadrature) -> Float[Array, " n_stiffness"]:
    """I_K(F; N) in nats for every stiffness: what a lateral sweep's prominence tells about
    the nodule's presence under the current P(N) and P(d) (module docstring).

    Args:
        belief: current belief (P(N) and P(d); a lateral sweep does not see the site
            effect).
        quad: ``eig_quadrature(lateral_table, presence=True)``.

    Returns:
        (n_stiffness,) values in nats, in [0, log 2].
    """
    p_d = jnp.exp(belief.log_p_depth)
    pi, pi_bar = jax.nn.sigmoid(belief.logit_nodule), jax.nn.sigmoid(-belief.logit_nodule)
    # p_K(F_i | N) / r_K(F_i), (S, n): over every cell with no weight on "no nodule" (a
    # slice of the depth cells would copy the quadrature's table on every decision)
    a = quad.ratio @ jnp.concatenate([p_d, jnp.zeros((1,), p_d.dtype)])
    b = quad.ratio[..., -1]  # p_K(F_i | no nodule) / r_K(F_i)
    s = pi * a + pi_bar * b
    integrand = pi * xlogy(a, a) + pi_bar * xlogy(b, b) - xlogy(s, s)
    return jnp.maximum(jnp.sum(quad.mass * integrand, axis=-1), 0.0)


def max_presence_information(belief: Belief, quad: EIGQuadrature) -> Int[Array, ""]:
    """The ``lateral_rule="info"`` choice: the stiffness index maximising I(F_K; N)
    (:func:`presence_information`)."""
    return jnp.argmax(presence_information(belief, quad))


def fixed(index: int | Int[Array, ""]) -> Int[Array, ""]:
    """A fixed stiffness index (the paper's comparison keeps K = 0.68 throughout)."""
    return jnp.asarray(index, jnp.int32)


def random(key: PRNGKeyArray, n_stiffness: int) -> Int[Array, ""]:
    """A stiffness index drawn uniformly from the n_stiffness levels."""
    return jax.random.randint(key, (), 0, n_stiffness)
