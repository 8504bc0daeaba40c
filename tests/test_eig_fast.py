"""The information-gain rule's quadrature (jaxpalp.policy.information_gain) against a dense
float64 trapezoid of I(F; d) (numpy / scipy), on the shipped model and the KDE route.

Beliefs: random ones (Dirichlet of several concentrations, bumps, flat, sharpened) and the
beliefs of real episodes (the controller's own steps on sweeps sampled from the tables),
with and without a site effect. Measured: the error in nats and the share of beliefs on
which the chosen stiffness differs from the dense reference's; asserted: >= 99 % equal
choices, and within 1e-3 nats of the dense best where it differs.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from reference import scipy_component

import models
from jaxpalp import Controller, Grid, policy
from jaxpalp import belief as B

GRID = Grid.paper()
CALIBRATED_MM = (2.0, 4.0, 6.0, 8.0)


def _dense_cells(table):
    """Per level: the dense F grid (spacing a third of the narrowest scale) and
    p_K(F | d) there, float64, (n_F, D)."""
    w, m, s = (np.asarray(a, np.float64)[:, :-1] for a in (table.weights, table.means,
                                                           table.scales))
    out = []
    for k in range(w.shape[0]):
        on = w[k] > 0
        lo, hi = (m[k] - 10 * s[k])[on].min(), (m[k] + 10 * s[k])[on].max()
        if table.family == "lognormal":
            y = np.arange(lo, hi, s[k][on].min() / 3)
            f = np.exp(y)
        else:
            lo = max(lo, 0.0) if table.family == "truncnormal" else lo
            f = np.arange(lo, hi, s[k][on].min() / 3)
        comp = scipy_component(table.family, m[k], s[k]).pdf(f[:, None, None])
        out.append((f, (w[k] * comp).sum(-1)))
    return out


def _dense_information(cells, p):
    """I_K(F; d) (nats) for beliefs p (n, D) by the trapezoid rule: (n, S)."""
    res = []
    for f, pdf in cells:
        pred = p @ pdf.T
        with np.errstate(divide="ignore", invalid="ignore"):
            a = np.where(pdf > 0, pdf * np.log(pdf), 0.0)
            b = np.where(pred > 0, pred * np.log(pred), 0.0)
        res.append(np.trapezoid(p @ a.T - b, f, axis=1))
    return np.stack(res, 1)


def _random_beliefs(rng, n_depth, n):
    """Dirichlet of random concentration, Gaussian bumps, flat, sharpened Dirichlet."""
    d = np.arange(n_depth)
    out = []
    for i in range(n):
        kind = i % 4
        if kind == 0:
            p = rng.dirichlet(np.full(n_depth, rng.uniform(0.05, 3.0)))
        elif kind == 1:
            p = np.exp(-0.5 * ((d - rng.uniform(0, n_depth - 1)) / rng.uniform(0.3, 5)) ** 2)
        elif kind == 2:
            p = np.ones(n_depth)
        else:
            p = rng.dirichlet(np.full(n_depth, 0.2)) ** rng.uniform(1, 4)
        p = p + 1e-12
        out.append(p / p.sum())
    return np.asarray(out)


def _episode_beliefs(quad, lat, lon, n_episodes, seed):
    """P(d) before every longitudinal sweep of Algorithm 1 episodes in float64 numpy
    (Eq. 3 in log-odds, lateral sweeps at K_detect while P(N) < 0.8, the longitudinal
    stiffness by the quadrature's argmax, the paper's stopping rule), prominences drawn
    from the tables at random nodule depths: the beliefs the rule meets."""
    rng = np.random.default_rng(seed)
    t = {d: (tab.family, *(np.asarray(a, np.float64) for a in (tab.weights, tab.means,
                                                                tab.scales)))
         for d, tab in ((0, lat), (1, lon))}
    ratio, mass, self_info = (np.asarray(a, np.float64) for a in quad[:3])
    out = []
    for _ in range(n_episodes):
        cell = int(rng.integers(0, GRID.n_depth))
        logit, p_d, ig, n = 0.0, np.full(GRID.n_depth, 1 / GRID.n_depth), np.inf, 0
        while n == 0 or (abs(logit) < np.log(4) or logit > 0) and p_d.max() < 0.7 \
                and ig > 0.02 and n < 30:
            direction = int(logit >= np.log(4))  # P(N) >= 0.8: longitudinal
            if direction:
                out.append(p_d)
                s_ = ratio @ p_d
                mi = self_info @ p_d - (mass * np.where(s_ > 0, s_ * np.log(s_), 0)).sum(1)
                k = int(np.argmax(mi))
            else:
                k = GRID.k_detect_index
            family, w, m, sc = t[direction]
            c = rng.choice(w.shape[-1], p=w[k, cell] / w[k, cell].sum())
            f = scipy_component(family, m[k, cell, c], sc[k, cell, c]).rvs(random_state=rng)
            with np.errstate(divide="ignore"):
                ll = np.log((w[k] * scipy_component(family, m[k], sc[k]).pdf(f)).sum(-1))
            ll -= ll.max()
            lik = np.exp(ll)
            p_fn = p_d @ lik[:-1]
            with np.errstate(divide="ignore"):  # a KDE's no-nodule density can be 0
                post_logit = np.clip(logit + np.log(p_fn) - np.log(lik[-1]), -60, 60)
            post_d = p_d * lik[:-1] / p_fn
            if direction:
                with np.errstate(divide="ignore", invalid="ignore"):
                    ig = np.sum(np.where(post_d > 0, post_d * np.log(post_d / p_d), 0.0))
            logit, p_d, n = post_logit, post_d, n + 1
    return np.asarray(out)


#: Beliefs per batched evaluation (padded): one compilation per quadrature shape.
BATCH = 256
_batched = jax.jit(jax.vmap(policy.information_gain, (0, None)))


def _fast_information(quad, p):
    """:func:`policy.information_gain` for beliefs p (n <= BATCH, D), (n, S)."""
    pad = np.full((BATCH - len(p), p.shape[1]), 1.0 / p.shape[1])
    with np.errstate(divide="ignore"):  # P(d) = 0 where a sweep ruled a depth out
        log_p = np.log(np.concatenate([p, pad]))
    beliefs = B.Belief(jnp.zeros(BATCH), jnp.asarray(log_p, jnp.float32))
    return np.asarray(_batched(beliefs, quad))[: len(p)]


def _compare(quad, cells, p):
    """(max |error| nats, share of differing choices, largest shortfall from the dense
    best where the choice differs)."""
    fast = _fast_information(quad, p)
    ref = _dense_information(cells, p)
    chosen = fast.argmax(1)
    shortfall = ref.max(1) - ref[np.arange(len(p)), chosen]
    return np.abs(fast - ref).max(), float(np.mean(shortfall > 0)), float(shortfall.max())


@pytest.fixture(scope="module")
def shipped():
    t = models.default_tables(GRID)
    return t["lateral"], t["longitudinal"]


@pytest.fixture(scope="module")
def kde_tables(shipped):
    """The paper's route: KDEs of 25 prominences per calibrated cell, sampled from the
    shipped model at every level, depths 2, 4, 6, 8 mm and no nodule."""
    rng = np.random.default_rng(3)
    rows = []
    for direction, t in zip(("lateral", "longitudinal"), shipped, strict=True):
        w, m, s = (np.asarray(a, np.float64) for a in (t.weights, t.means, t.scales))
        for k, stiff in enumerate(GRID.stiffnesses):
            for depth in (*CALIBRATED_MM, np.nan):
                cell = GRID.n_depth if np.isnan(depth) else GRID.depth_index(depth)
                c = rng.choice(w.shape[-1], size=25, p=w[k, cell] / w[k, cell].sum())
                f = scipy_component(t.family, m[k, cell, c], s[k, cell, c]).rvs(
                    random_state=rng)
                rows += [(direction, float(stiff), depth, float(x)) for x in f]
    cal = models.validate(*map(np.asarray, zip(*rows, strict=True)), synthetic=True)
    kde = models.fit_kde(cal)
    return tuple(models.to_table(kde, GRID, d) for d in ("lateral", "longitudinal"))


@pytest.mark.parametrize("route", ["shipped", "kde"])
def test_quadrature_ranks_stiffness_as_the_dense_reference(route, shipped, kde_tables,
                                                           capsys):
    lat, lon = shipped if route == "shipped" else kde_tables
    quad = policy.eig_quadrature(lon)
    cells = _dense_cells(lon)
    p_random = _random_beliefs(np.random.default_rng(0), GRID.n_depth, 120)
    p_real = _episode_beliefs(quad, lat, lon, n_episodes=8, seed=1)
    assert len(p_real) >= 30
    assert len(p_random) + len(p_real) <= BATCH
    for name, p in (("random", p_random), ("episodes", p_real)):
        err, differ, shortfall = _compare(quad, cells, p)
        with capsys.disabled():
            print(f"\n{route} {name}: {len(p)} beliefs, max error {err:.1e} nats, "
                  f"choice differs on {100 * differ:.1f} %, worst shortfall {shortfall:.1e}")
        assert differ <= 0.01, (route, name, differ)
        assert shortfall <= 1e-3, (route, name, shortfall)
        assert err <= 1e-3, (route, name, err)


def test_point_mass_and_flat_beliefs(shipped):
    quad = policy.eig_quadrature(shipped[1])
    assert quad.ratio.shape == (GRID.n_stiffness, policy.EIG_NODES, GRID.n_depth)
    np.testing.assert_allclose(np.asarray(quad.mass).sum(1), 1.0, atol=1e-4)
    point = np.full(GRID.n_depth, 1e-30)
    point[12] = 1.0
    flat = np.full(GRID.n_depth, 1.0 / GRID.n_depth)
    ig = _fast_information(quad, np.stack([point / point.sum(), flat]))
    assert ig[0].max() < 1e-5
    assert np.all(ig[1] >= 0) and np.all(ig[1] <= np.log(GRID.n_depth))


def test_site_effect_beliefs(shipped):
    """With a site effect the belief also carries P(z | cell); the rule uses the
    calibrated marginal densities, so on the same P(d) it gives the same values, and the
    site controller decides by it."""
    lat, lon = shipped
    site = models.default_site_effect(GRID, lon)
    ctrl = Controller(GRID, lat, lon, rule="eig", site=site)
    rng = np.random.default_rng(4)
    p_d = _random_beliefs(rng, GRID.n_depth, 1)[0]
    log_site = np.log(rng.dirichlet(np.ones(site.n_site), size=GRID.n_depth + 1))
    b = B.Belief(jnp.asarray(5.0), jnp.asarray(np.log(p_d), jnp.float32),
                 jnp.asarray(log_site, jnp.float32))
    ig = np.asarray(policy.information_gain(b, ctrl.eig))
    np.testing.assert_array_equal(
        ig, np.asarray(policy.information_gain(b._replace(log_p_site=None), ctrl.eig)))
    ref = _dense_information(_dense_cells(lon), p_d[None])[0]
    np.testing.assert_allclose(ig, ref, atol=1e-3)
    state = ctrl.init()._replace(belief=b)
    action = ctrl.next_action(state)
    assert (int(action.direction), int(action.stiffness_index)) == (1, int(np.argmax(ig)))


def test_bad_node_count(shipped):
    with pytest.raises(ValueError, match="n_nodes"):
        policy.eig_quadrature(shipped[1], n_nodes=1)
