"""The area belief against a brute-force float64 joint posterior, and the survey
likelihood against a numpy re-derivation."""

from __future__ import annotations

import itertools

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.special import logsumexp
from scipy.stats import norm
from survey_reference import random_lik as _random_lik

from jaxpalp.survey import belief as area
from jaxpalp.survey.likelihood import cell_log_lik, check_offset_likelihood


def _np_log_lik(lik, direction, k, u, fval, delta):
    """numpy float64 re-derivation of cell_log_lik (one cell)."""
    L = {k_: np.asarray(v, np.float64) for k_, v in lik._asdict().items()}
    ue = abs(u) if L["symmetric"][direction] > 0 else u
    reach = L["reach_mm"][direction, 0] <= ue <= L["reach_mm"][direction, 1]
    interp = lambda t: np.array([np.interp(ue, L["offsets_mm"], r) for r in t])  # noqa: E731
    mean = interp(L["z_mean"][direction, k])
    sd = interp(L["z_sd"][direction, k])
    pi = interp(L["pi_loc"][direction])
    z = np.log(max(fval, 0) + L["eps_n"])
    o = L["outlier"]
    mix = lambda m, s: np.log((1 - o) * norm.pdf(z, m, s) + o * norm.pdf(z, m, 3 * s))  # noqa: E731
    w2 = 2 * L["half_window_mm"]
    loc = norm.pdf(delta, L["delta_bias_mm"][direction], L["delta_sd_mm"][direction])
    ll_d = mix(mean, sd) + np.log(pi * loc * w2 + 1 - pi)
    q = L["q_near"]
    ll_none = np.log((1 - q) * np.exp(mix(L["bg_mean"][direction, k], L["bg_sd"][direction, k]))
                     + q * np.exp(mix(L["near_mean"][direction, k], L["near_sd"][direction, k])))
    return ll_d, ll_none, reach


@pytest.mark.parametrize("seed", range(4))
def test_cell_log_lik_matches_numpy(seed):
    rng = np.random.default_rng(seed)
    lik = _random_lik(rng)
    u = rng.uniform(-8, 12, 30)
    fv = rng.uniform(0, 1.2, 30)
    dl = rng.uniform(-6, 6, 30)
    for direction in (0, 1):
        ll_d, ll_n, reach = cell_log_lik(lik, jnp.asarray(direction), jnp.asarray(1),
                                         jnp.asarray(u, jnp.float32), jnp.asarray(fv, jnp.float32),
                                         jnp.asarray(dl, jnp.float32))
        for i in range(30):
            rd, rn, rr = _np_log_lik(lik, direction, 1, u[i], fv[i], dl[i])
            assert bool(reach[i]) == rr
            np.testing.assert_allclose(np.asarray(ll_d[i]), rd, rtol=2e-4, atol=2e-4)
            np.testing.assert_allclose(float(ll_n[i]), rn, rtol=2e-4, atol=2e-4)


@pytest.mark.parametrize("seed", range(3))
def test_area_update_equals_brute_force_joint_posterior(seed):
    """Four cells x three depths: the joint over 4^4 configurations in float64, updated by
    five random sweeps (each reaching some cells), against the jitted cell-wise Eq. 3."""
    rng = np.random.default_rng(10 + seed)
    lik = _random_lik(rng)
    grid = area.area_grid((0.0, 2.0, 0.0, 2.0), 2.0)  # 2 x 2 cells
    n_c, n_d = grid.cx_mm.size, 3
    b = area.init(grid, n_d, expected_nodules=0.8)
    p0 = 0.8 / n_c
    states = list(itertools.product(range(n_d + 1), repeat=n_c))  # n_d: no nodule
    log_prior_cell = np.r_[np.full(n_d, np.log(p0 / n_d)), np.log1p(-p0)]
    log_joint = np.array([sum(log_prior_cell[s] for s in st) for st in states])
    for _ in range(5):
        direction = int(rng.integers(2))
        off = float(rng.uniform(-2, 6))
        u, _s = area.line_coordinates(grid, ("lateral", "longitudinal")[direction], off)
        fv = rng.uniform(0, 1, n_c)
        dl = rng.uniform(-4, 4, n_c)
        cov = rng.random(n_c) < 0.8
        ev = area.SweepEvidence(jnp.asarray(direction), jnp.asarray(0),
                                jnp.asarray(u, jnp.float32), jnp.asarray(fv, jnp.float32),
                                jnp.asarray(dl, jnp.float32), jnp.asarray(cov))
        b, kl = area.update(b, lik, ev)
        assert np.isfinite(float(kl)) and float(kl) >= 0
        per_cell = []
        for c in range(n_c):
            rd, rn, rr = _np_log_lik(lik, direction, 0, u[c], fv[c], dl[c])
            per_cell.append(np.r_[rd, rn] if (rr and cov[c]) else np.zeros(n_d + 1))
        log_joint = log_joint + np.array([sum(per_cell[c][s] for c, s in enumerate(st))
                                          for st in states])
    post = log_joint - logsumexp(log_joint)
    for c in range(n_c):
        marg = np.array([logsumexp([post[i] for i, st in enumerate(states) if st[c] == v])
                         for v in range(n_d + 1)])
        p_n = 1 - np.exp(marg[n_d])
        logit_ref = logsumexp(marg[:n_d]) - marg[n_d]
        np.testing.assert_allclose(float(b.logit_nodule[c]), logit_ref, atol=2e-3, rtol=1e-4)
        pd_ref = np.exp(marg[:n_d] - logsumexp(marg[:n_d]))
        np.testing.assert_allclose(np.exp(np.asarray(b.log_p_depth[c])), pd_ref, atol=1e-4)
        assert 0 <= p_n <= 1


def test_nodules_clusters_and_intervals():
    grid = area.area_grid((0.0, 40.0, 0.0, 20.0), 2.0)
    b = area.init(grid, 4, 1.0)
    lo = np.full(grid.cx_mm.size, -10.0)
    i1 = np.flatnonzero((grid.cx_mm == 10) & (grid.cy_mm == 10))[0]
    i2 = np.flatnonzero((grid.cx_mm == 12) & (grid.cy_mm == 10))[0]
    i3 = np.flatnonzero((grid.cx_mm == 36) & (grid.cy_mm == 4))[0]
    lo[[i1, i2, i3]] = [30.0, 2.0, 1.0]
    lpd = np.log(np.tile([0.05, 0.9, 0.04, 0.01], (lo.size, 1)))
    b = b._replace(logit_nodule=jnp.asarray(lo), log_p_depth=jnp.asarray(lpd))
    found = area.nodules(b, grid, np.array([2.0, 4.0, 6.0, 8.0]), cluster_mm=12.0)
    assert len(found) == 2
    assert found[0].cell == i1 and 10.0 < found[0].x_mm < 12.0 and found[0].y_mm == 10.0
    assert found[1].cell == i3
    assert found[0].depth_interval_90_mm[0] <= found[0].depth_mm <= found[0].depth_interval_90_mm[1]


def test_bad_inputs():
    with pytest.raises(ValueError, match="area_mm"):
        area.area_grid((0, 0, 0, 1))
    with pytest.raises(ValueError, match="cell_mm"):
        area.area_grid((0, 1, 0, 1), 0.0)
    grid = area.area_grid((0, 10, 0, 10), 2.0)
    with pytest.raises(ValueError, match="expected_nodules"):
        area.init(grid, 3, 0.0)
    with pytest.raises(ValueError, match="offset axis"):
        check_offset_likelihood(object())
