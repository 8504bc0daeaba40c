"""The belief over nodule presence and depth, and its Bayes update (paper Eq. 3, 4, 5).

The belief is carried in log space:

- P(N), the probability that a nodule is present, as its log-odds ``logit_nodule``.
  After one lateral sweep P(N) is typically 0.99999, where P(N) and 1 - P(N) lose
  their digits in float32; log-odds keep both ends exact.
- P(d) on the depth grid as normalised log-probabilities ``log_p_depth``.
- P(z | cell), the site effect of repeated sweeps (:mod:`jaxpalp.site`) given each cell
  (the depths, then no nodule), as normalised log-probabilities ``log_p_site`` on the
  site nodes; one node (log-probability 0) when the belief has no site effect.
- With a peak-width model (:mod:`jaxpalp.width`), the sufficient statistics of the
  session's widths given each (cell, node): ``width_sum`` and ``width_precision``.

The update implements Eq. 3 as Bayes intends (docs/equations.md)::

    p_K(F | N)  = sum_d P(d) p_K(F | d)                              (Eq. 2)
    P(N | F)    = P(N) p_K(F|N) / (P(N) p_K(F|N) + (1 - P(N)) p_K(F|no nodule))
    P(d | F)    = P(d) p_K(F | d) / p_K(F | N)

Observations outside every density's support
---------------------------------------------
An update is **rejected** — the belief is returned unchanged and ``info.valid`` is
False, with zero KL terms and ``log_evidence = -inf`` — when the log-likelihood vector
holds a NaN or a +inf (a NaN prominence, or a degenerate density), or when the
evidence P(N) p(F|N) + (1 - P(N)) p(F|no nodule) is zero (every cell's density is zero
at F). When only the depth part is impossible (p(F|N) = 0 but p(F|no nodule) > 0) the
update is valid: P(N | F) goes to its floor and P(d) is kept, since P(d | F) is 0/0;
``info.depth_updated`` is False. Log-odds are clipped to +-``LOGIT_CLIP`` so that no
finite sequence of observations drives the belief to an exact 0 or 1 (where a later
observation would meet inf - inf). A belief therefore never holds NaN.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.nn import log_sigmoid
from jax.scipy.special import logsumexp
from jaxtyping import Array, Bool, Float

#: Bound on |log-odds of P(N)|. sigmoid(-60) = 8.8e-27: far beyond any decision
#: threshold, and far from float32 underflow of the log terms.
LOGIT_CLIP = 60.0


class Belief(NamedTuple):
    """P(N) as log-odds and P(d) as normalised log-probabilities.

    Attributes:
        logit_nodule: log(P(N) / (1 - P(N))), scalar.
        log_p_depth: log P(d) on the depth grid, shape (n_depth,), logsumexp = 0.
        log_p_site: log P(z | cell) on the site nodes, shape (n_depth + 1, n_site),
            logsumexp over the last axis = 0; None (a belief built by hand with two
            fields) is a belief without site effect.
        width_sum: S of :mod:`jaxpalp.width` per (cell, node), (n_depth + 1, n_site); None
            without a width model.
        width_precision: L of :mod:`jaxpalp.width` per cell, (n_depth + 1,); None
            without a width model.
    """

    logit_nodule: Float[Array, ""]
    log_p_depth: Float[Array, " n_depth"]
    log_p_site: Float[Array, "n_cell n_site"] | None = None
    width_sum: Float[Array, "n_cell n_site"] | None = None
    width_precision: Float[Array, " n_cell"] | None = None


class UpdateInfo(NamedTuple):
    """What one update measured.

    Attributes:
        kl_nodule: D_KL(P(N|F) || P(N)) in nats (Eq. 4); 0 if rejected.
        kl_depth: D_KL(P(d|F) || P(d)) in nats (Eq. 4 over D); 0 if rejected or
            the depth part was not updated.
        log_evidence: log p(F) = log(P(N) p(F|N) + (1 - P(N)) p(F|no nodule)) under the
            prior belief; -inf if rejected.
        log_lik_nodule: log p_K(F | N) (Eq. 2 evaluated at F).
        valid: False if the update was rejected (belief unchanged).
        depth_updated: False if P(d) was kept (rejected, or p(F|N) = 0).
    """

    kl_nodule: Float[Array, ""]
    kl_depth: Float[Array, ""]
    log_evidence: Float[Array, ""]
    log_lik_nodule: Float[Array, ""]
    valid: Bool[Array, ""]
    depth_updated: Bool[Array, ""]


def init(n_depth: int, p_nodule: float = 0.5, dtype=None, site_log_prior=None) -> Belief:
    """The paper's initial belief (Algorithm 1, line 1): P(N) = p_nodule, flat P(d).

    Args:
        n_depth: number of depth cells.
        p_nodule: prior probability of a nodule, in (0, 1).
        dtype: float dtype (default: JAX's default float).
        site_log_prior: normalised log prior weights of the site nodes, (n_site,)
            (``jaxpalp.site.SiteEffect.log_prior``), the same given every cell; None: no
            site effect (one node).

    Raises:
        ValueError: if ``n_depth`` < 1 or ``p_nodule`` is not in (0, 1).
    """
    if int(n_depth) < 1:
        raise ValueError(f"n_depth: expected >= 1, got {n_depth}")
    p = float(p_nodule)
    if not 0.0 < p < 1.0:
        raise ValueError(f"p_nodule: expected a probability in (0, 1), got {p_nodule}")
    dtype = dtype or jnp.result_type(float)
    logit = jnp.log(p) - jnp.log1p(-p)
    lw = jnp.zeros((1,), dtype) if site_log_prior is None else jnp.asarray(site_log_prior, dtype)
    return Belief(
        logit_nodule=jnp.asarray(logit, dtype),
        log_p_depth=jnp.full((int(n_depth),), -jnp.log(n_depth), dtype),
        log_p_site=jnp.broadcast_to(lw, (int(n_depth) + 1, lw.shape[0])),
    )


def _kl_bernoulli_logits(post: Array, prior: Array) -> Array:
    """D_KL(Bern(sigmoid(post)) || Bern(sigmoid(prior))) from log-odds (Eq. 4).

    Written with log-sigmoids so that both P and 1 - P keep their digits.
    """
    q = jax.nn.sigmoid(post)
    q_bar = jax.nn.sigmoid(-post)
    kl = q * (log_sigmoid(post) - log_sigmoid(prior)) + q_bar * (
        log_sigmoid(-post) - log_sigmoid(-prior)
    )
    return jnp.maximum(kl, 0.0)


def kl_categorical(log_q: Array, log_p: Array) -> Array:
    """D_KL(q || p) = sum q log(q / p) in nats, from log-probabilities; 0 log 0 = 0."""
    q = jnp.exp(log_q)
    terms = jnp.where(q > 0, q * (log_q - jnp.where(q > 0, log_p, 0.0)), 0.0)
    return jnp.maximum(jnp.sum(terms), 0.0)


def update(
    belief: Belief, log_lik: Float[Array, " n_cell"]
) -> tuple[Belief, UpdateInfo]:
    """Bayes update of the belief with one sweep's likelihoods (Eq. 2, 3, 4).

    Args:
        belief: the prior belief.
        log_lik: log p_K(F | cell) at the measured prominence for the sweep's direction
            and stiffness, shape (n_depth + 1,): the depth cells, then no nodule.

    Returns:
        (posterior, info). See the module docstring for rejected observations.
    """
    log_lik = jnp.asarray(log_lik, belief.log_p_depth.dtype)
    bad_input = jnp.any(jnp.isnan(log_lik) | (log_lik == jnp.inf))
    safe = jnp.where(bad_input, 0.0, log_lik)
    # Shift by the largest finite value: Eq. 3 is invariant to it, and it keeps the
    # depth posterior's digits when the log-likelihoods are huge.
    shift = jnp.max(jnp.where(jnp.isfinite(safe), safe, -jnp.inf))
    shift = jnp.where(jnp.isfinite(shift), shift, 0.0)
    safe = safe - shift
    lp_depth_cells, lp_none = safe[:-1], safe[-1]

    log_joint = belief.log_p_depth + lp_depth_cells
    lp_nodule = logsumexp(log_joint)  # log p(F | N), Eq. 2
    log_evidence = jnp.logaddexp(
        log_sigmoid(belief.logit_nodule) + lp_nodule,
        log_sigmoid(-belief.logit_nodule) + lp_none,
    )
    valid = (~bad_input) & jnp.isfinite(log_evidence)
    depth_ok = valid & jnp.isfinite(lp_nodule)

    # Eq. 3, in log-odds: logit P(N|F) = logit P(N) + log p(F|N) - log p(F|no nodule).
    # (+-inf differences are finite after the clip; both -inf is excluded by `valid`.)
    diff = jnp.where(
        jnp.isfinite(lp_nodule) & jnp.isfinite(lp_none),
        lp_nodule - lp_none,
        jnp.where(jnp.isfinite(lp_nodule), 2 * LOGIT_CLIP, -2 * LOGIT_CLIP),
    )
    logit_post = jnp.clip(belief.logit_nodule + diff, -LOGIT_CLIP, LOGIT_CLIP)
    # Eq. 3 for the depth: log P(d|F) = log P(d) + log p(F|d) - log p(F|N).
    log_p_depth_post = log_joint - jnp.where(depth_ok, lp_nodule, 0.0)
    log_p_depth_post = log_p_depth_post - jnp.where(
        depth_ok, logsumexp(jnp.where(depth_ok, log_p_depth_post, 0.0)), 0.0
    )  # removes rounding drift over many updates

    new_logit = jnp.where(valid, logit_post, belief.logit_nodule)
    new_log_p_depth = jnp.where(depth_ok, log_p_depth_post, belief.log_p_depth)
    posterior = belief._replace(logit_nodule=new_logit, log_p_depth=new_log_p_depth)
    info = UpdateInfo(
        kl_nodule=jnp.where(valid, _kl_bernoulli_logits(new_logit, belief.logit_nodule), 0.0),
        kl_depth=jnp.where(depth_ok, kl_categorical(new_log_p_depth, belief.log_p_depth), 0.0),
        log_evidence=jnp.where(valid, log_evidence + shift, -jnp.inf),
        log_lik_nodule=jnp.where(bad_input, jnp.nan, lp_nodule + shift),
        valid=valid,
        depth_updated=depth_ok,
    )
    return posterior, info


def update_site(
    belief: Belief, log_lik: Float[Array, "n_cell n_site"]
) -> tuple[Belief, UpdateInfo]:
    """Bayes update on the joint (cell, site effect) grid (Eq. 3 on the joint).

    The likelihood of each cell is the site effect integrated over its current posterior,
    p(F | cell) = sum_j P(z_j | cell) p(F | cell, z_j), which :func:`update` applies to
    P(N) and P(d) (so rejection, KL terms and evidence are as there); each cell's
    P(z | cell) then becomes its posterior P(z | cell, F) where p(F | cell) > 0 (kept
    elsewhere, and everywhere when the update is rejected).

    Args:
        belief: the prior belief, with ``log_p_site`` of shape (n_depth + 1, n_site).
        log_lik: log p_K(F | cell, z_j), shape (n_depth + 1, n_site)
            (:func:`jaxpalp.site.log_lik`).

    Returns:
        (posterior, info) as :func:`update`.
    """
    log_lik = jnp.asarray(log_lik, belief.log_p_depth.dtype)
    joint = belief.log_p_site + log_lik
    marg = logsumexp(joint, axis=-1)
    post, info = update(belief, marg)
    row_ok = info.valid & jnp.isfinite(marg)
    site_post = joint - jnp.where(row_ok, marg, 0.0)[:, None]
    site_post = site_post - logsumexp(jnp.where(row_ok[:, None], site_post, 0.0), axis=-1,
                                      keepdims=True)
    log_p_site = jnp.where(row_ok[:, None], site_post, belief.log_p_site)
    return post._replace(log_p_site=log_p_site), info


def probabilities(belief: Belief) -> tuple[Float[Array, ""], Float[Array, " n_depth"]]:
    """(P(N), P(d)) as probabilities."""
    return jax.nn.sigmoid(belief.logit_nodule), jnp.exp(belief.log_p_depth)


def p_nodule(belief: Belief) -> Float[Array, ""]:
    """P(N)."""
    return jax.nn.sigmoid(belief.logit_nodule)


def depth_estimate(belief: Belief, depths: Float[Array, " n_depth"]) -> Float[Array, ""]:
    """The expected depth d_est = sum_d P(d) d (Eq. 5), in the unit of ``depths`` (mm)."""
    return jnp.sum(jnp.exp(belief.log_p_depth) * jnp.asarray(depths, belief.log_p_depth.dtype))


def entropy(belief: Belief) -> tuple[Float[Array, ""], Float[Array, ""]]:
    """(H(N), H(d)) in nats, with 0 log 0 = 0."""
    a = belief.logit_nodule
    h_n = -(jax.nn.sigmoid(a) * log_sigmoid(a) + jax.nn.sigmoid(-a) * log_sigmoid(-a))
    p = jnp.exp(belief.log_p_depth)
    h_d = -jnp.sum(jnp.where(p > 0, p * belief.log_p_depth, 0.0))
    return h_n, h_d
