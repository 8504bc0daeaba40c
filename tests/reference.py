"""Independent float64 numpy re-derivations of the paper's equations (test references)."""

from __future__ import annotations

import numpy as np
from scipy import special, stats


def scipy_component(family, loc, scale):
    """The frozen scipy.stats distribution of a family's components (broadcasting):
    norm, lognorm (log F normal) or truncnorm (the normal truncated to F >= 0)."""
    loc, scale = np.asarray(loc, np.float64), np.asarray(scale, np.float64)
    if family == "normal":
        return stats.norm(loc, scale)
    if family == "lognormal":
        return stats.lognorm(scale, scale=np.exp(loc))
    if family == "truncnormal":
        return stats.truncnorm(-loc / scale, np.inf, loc=loc, scale=scale)
    raise ValueError(family)


def mixture_pdf(family, f, w, m, s):
    """p(F) of one cell's mixture, f any shape, (w, m, s) shape (C,)."""
    f = np.asarray(f, np.float64)[..., None]
    return (w * scipy_component(family, m, s).pdf(f)).sum(-1)


def mixture_logpdf(family, f, w, m, s):
    """log p(F) of one mixture, f any shape, (w, m, s) shape (C,), in log space."""
    f = np.asarray(f, np.float64)[..., None]
    return special.logsumexp(np.log(w) + scipy_component(family, m, s).logpdf(f), axis=-1)


def table_log_prob(table, f):
    """log p_K(F | cell) for every (K, cell), shape (S, D + 1)."""
    w, m, s = (np.asarray(a, np.float64) for a in (table.weights, table.means, table.scales))
    out = np.empty(w.shape[:2])
    for i in range(w.shape[0]):
        for j in range(w.shape[1]):
            with np.errstate(divide="ignore"):
                out[i, j] = np.log(mixture_pdf(table.family, f, w[i, j], m[i, j], s[i, j]))
    return out


def bayes_update(p_n, p_d, lik):
    """Eq. 2-4 in probability space: returns (P(N|F), P(d|F), KL_N, KL_d, evidence)."""
    lik_d, lik_none = lik[:-1], lik[-1]
    p_f_n = np.sum(p_d * lik_d)  # Eq. 2
    evidence = p_n * p_f_n + (1 - p_n) * lik_none
    p_n_post = p_n * p_f_n / evidence  # Eq. 3
    p_d_post = p_d * lik_d / p_f_n  # Eq. 3
    kl_n = p_n_post * np.log(p_n_post / p_n) + (1 - p_n_post) * np.log(
        (1 - p_n_post) / (1 - p_n)
    )  # Eq. 4
    nz = p_d_post > 0
    kl_d = np.sum(p_d_post[nz] * np.log(p_d_post[nz] / p_d[nz]))
    return p_n_post, p_d_post, kl_n, kl_d, evidence


def bayes_update_odds(logit_n, p_d, lik):
    """Eq. 2-4 with P(N) as float64 log-odds (P(N) -> 1 exhausts float64 itself).

    Bayes's rule in odds form: odds(N | F) = odds(N) p(F|N) / p(F|no nodule).
    Returns (logit P(N|F), P(d|F), KL_N, KL_d).
    """
    lik_d, lik_none = lik[:-1], lik[-1]
    p_f_n = np.sum(p_d * lik_d)
    logit_post = logit_n + np.log(p_f_n) - np.log(lik_none)
    p_d_post = p_d * lik_d / p_f_n
    q, q_bar = special.expit(logit_post), special.expit(-logit_post)
    kl_n = q * (special.log_expit(logit_post) - special.log_expit(logit_n)) + q_bar * (
        special.log_expit(-logit_post) - special.log_expit(-logit_n)
    )
    nz = p_d_post > 0
    kl_d = np.sum(p_d_post[nz] * np.log(p_d_post[nz] / p_d[nz]))
    return logit_post, p_d_post, kl_n, kl_d


def _nodule_cells(table):
    """(weights, means, scales) of the nodule cells as float64 arrays."""
    return (np.asarray(a, np.float64)[:, :-1] for a in (table.weights, table.means, table.scales))


def component_moments(family, m, s):
    """Per-component mean and variance from scipy.stats."""
    return scipy_component(family, m, s).stats(moments="mv")


def predictive_variance(p_d, table):
    """Var(F_K) under sum_d P(d) p_K(F|d) (Eq. 2): moments of the depth x component mixture."""
    w, m, s = _nodule_cells(table)
    cm, cv = component_moments(table.family, m, s)
    joint = p_d[None, :, None] * w  # P(d) w_c: one mixture over (d, c) per stiffness
    mean = (joint * cm).sum((1, 2))
    second = (joint * (cv + cm**2)).sum((1, 2))
    return second - mean**2


def dense_cell_pdfs(family, w, m, s, n=8001):
    """(F grid, each cell's density on it) of one stiffness level's cells, (C,) arrays per
    cell in ``w, m, s`` of shape (cells, C): a dense grid over +-10 sd of every component
    (in log F for the log-normal, from 0 for the truncated normal)."""
    lo, hi = (m - 10 * s).min(), (m + 10 * s).max()
    if family == "lognormal":
        f = np.exp(np.linspace(lo, hi, n))
    else:
        f = np.linspace(max(lo, 0) if family == "truncnormal" else lo, hi, n)
    pdf = np.stack([mixture_pdf(family, f, w[c], m[c], s[c]) for c in range(w.shape[0])], -1)
    return f, pdf


def mutual_information(p_d, table, n=8001):
    """I(F; d) per stiffness by a dense trapezoid over F (nats)."""
    w, m, s = _nodule_cells(table)
    out = []
    for k in range(w.shape[0]):
        f, pdf = dense_cell_pdfs(table.family, w[k], m[k], s[k], n)
        pred = pdf @ p_d
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(pdf > 0, np.log(pdf) - np.log(pred)[:, None], 0.0)
        out.append(np.trapezoid((pdf * p_d * ratio).sum(1), f))
    return np.array(out)


def random_table(rng, n_stiffness=5, n_depth=7, n_components=3, family="normal"):
    """A random, valid table's arrays (weights, means, scales)."""
    shape = (n_stiffness, n_depth + 1, n_components)
    w = rng.dirichlet(np.ones(n_components), size=shape[:2])
    if family == "lognormal":
        m = rng.normal(-1.5, 0.7, shape)
        s = rng.uniform(0.1, 0.6, shape)
    else:
        m = rng.uniform(0.05, 1.0, shape)
        s = rng.uniform(0.02, 0.3, shape)
    return w, m, s
