"""numpy float64 reference of the survey planner's computation (cell information and the
score of every candidate line), for the planner's tests and its benchmark."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from scipy.special import expit

from jaxpalp.survey.likelihood import OffsetLikelihood


def cell_information(logit, log_pd, lik, active, gh_nodes=10):
    """(2, n_k, n_u, c) expected information, as jaxpalp.survey.planner.cell_information."""
    L = {k: np.asarray(v, np.float64) for k, v in lik._asdict().items()}
    g = L["offsets_mm"]
    pd = np.exp(np.asarray(log_pd, np.float64))
    lo = np.asarray(logit, np.float64)
    idx = np.clip(np.searchsorted(g, np.abs(g)), 0, g.size - 1)
    mean = np.stack([L["z_mean"][0], L["z_mean"][1][..., idx]])
    sd = np.stack([L["z_sd"][0], L["z_sd"][1][..., idx]])
    u_eff = np.stack([g, np.abs(g)])
    reach = (u_eff >= L["reach_mm"][:, :1]) & (u_eff <= L["reach_mm"][:, 1:])
    x, w = np.polynomial.hermite_e.hermegauss(gh_nodes)
    w = w / w.sum()
    n_k, n_u = mean.shape[1], mean.shape[3]
    out = np.zeros((2, n_k, n_u, lo.size))
    p = expit(lo)
    lp = -np.logaddexp(0, -lo)[:, None]
    lq = -np.logaddexp(0, lo)[:, None]
    ln = lambda z, m, v: -0.5 * (z - m) ** 2 / v - 0.5 * np.log(2 * np.pi * v)  # noqa: E731
    for a in range(2):
        for k in range(n_k):
            bm, bv = L["bg_mean"][a, k], L["bg_sd"][a, k] ** 2
            for u in range(n_u):
                if not reach[a, u]:
                    continue
                m = pd @ mean[a, k, :, u]
                s2 = pd @ (mean[a, k, :, u] ** 2 + sd[a, k, :, u] ** 2) - m**2
                elv = pd @ np.log(sd[a, k, :, u] ** 2)
                var = np.maximum(s2, np.exp(elv))[:, None]
                i_d = 0.5 * np.maximum(np.log(var[:, 0]) - elv, 0.0)
                m = m[:, None]
                zb = bm + np.sqrt(bv) * x[None]
                zg = m + np.sqrt(var) * x[None]
                mix = lambda z, _m=m, _v=var, _bm=bm, _bv=bv: np.logaddexp(  # noqa: E731
                    lq + ln(z, _bm, _bv), lp + ln(z, _m, _v))
                i_p = ((1 - p) * np.sum(w * (ln(zb, bm, bv) - mix(zb)), axis=1)
                       + p * np.sum(w * (ln(zg, m, var) - mix(zg)), axis=1))
                out[a, k, u] = np.where(active, np.maximum(i_p, 0.0) + p * i_d, 0.0)
    return out


def line_scores(info, grid_shape, u0, cands):
    """{direction: (n_k, n_j, n_s)} information of every candidate line."""
    ny, nx = grid_shape
    n_k, n_u = info.shape[1], info.shape[2]
    out = {}
    for a, name in enumerate(("lateral", "longitudinal")):
        g = info[a].reshape(n_k, n_u, ny, nx)
        js, lo, hi = cands.offset_index[name], cands.seg_lo[name], cands.seg_hi[name]
        sc = np.zeros((n_k, js.size, lo.size))
        for jj, j in enumerate(js):
            for si, (a0, b0) in enumerate(zip(lo, hi, strict=True)):
                tot = np.zeros(n_k)
                if a == 0:
                    for ix in range(nx):
                        u = u0 + j - ix
                        if 0 <= u < n_u:
                            tot += g[:, u, a0:b0 + 1, ix].sum(axis=1)
                else:
                    for iy in range(ny):
                        u = u0 + j - iy
                        if 0 <= u < n_u:
                            tot += g[:, u, iy, a0:b0 + 1].sum(axis=1)
                sc[:, jj, si] = tot
        out[name] = sc
    return out


def random_lik(rng, n_k=2, n_d=3, offsets=None):
    """A random but valid survey likelihood (float32)."""
    g = np.arange(-4.0, 9.0, 2.0) if offsets is None else np.asarray(offsets, float)
    n_u = g.size
    f = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    return OffsetLikelihood(
        offsets_mm=f(g), stiffnesses=f(np.linspace(0.65, 0.94, n_k)),
        depths_mm=f(np.linspace(2, 8, n_d)),
        z_mean=f(rng.uniform(-3, 0, (2, n_k, n_d, n_u))),
        z_sd=f(rng.uniform(0.1, 0.6, (2, n_k, n_d, n_u))),
        pi_loc=f(rng.uniform(0.1, 0.95, (2, n_d, n_u))),
        bg_mean=f(rng.uniform(-4, -3, (2, n_k))), bg_sd=f(rng.uniform(0.3, 0.6, (2, n_k))),
        near_mean=f(rng.uniform(-3, -1, (2, n_k))), near_sd=f(rng.uniform(0.5, 1, (2, n_k))),
        delta_bias_mm=f(rng.uniform(-0.5, 0.5, 2)), delta_sd_mm=f(rng.uniform(0.5, 1.0, 2)),
        reach_mm=f([[g[0], g[-1]], [0.0, 0.5 * g[-1]]]), symmetric=f([0.0, 1.0]),
        half_window_mm=f(6.0), eps_n=f(0.01), q_near=f(0.1), outlier=f(0.02))
