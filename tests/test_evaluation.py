"""Batched evaluation: sharding, chunking, and the metrics against a hand computation."""

import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest
from scipy import optimize, stats

from jaxpalp import Controller
from jaxpalp.grid import cell_edges, credible_interval, depth_quantiles
from jaxpalp.io import load_synthetic_tables
from jaxpalp.studies.metrics import Outcome, coverage, reliability, summarise


def test_summarise_against_hand_computation():
    depths = np.array([2.0, 4.0])
    out = Outcome(
        cell=np.array([0, 0, 1, 2, 2]),
        p_nodule=np.array([0.99, 0.5, 0.95, 0.1, 0.9]),
        p_nodule_first=np.array([0.9, 0.5, 0.8, 0.2, 0.85]),
        depth_mm=np.array([2.3, 9.0, 3.6, 5.0, 5.0]),
        max_p_depth=np.array([0.8, 0.1, 0.7, 0.05, 0.3]),
        x_mm=np.array([1.0, np.nan, 2.0, np.nan, 0.0]),
        y_mm=np.array([1.0, np.nan, 2.0, np.nan, 0.0]),
        sweeps=np.array([3, 1, 5, 1, 2]),
        n_rejected=np.zeros(5, int),
    )
    s = summarise(out, depths, 0.8, true_xy_mm=(np.zeros(5), np.zeros(5)))
    c2, c4, none = s["cases"]
    assert c2["detection_rate"] == 0.5
    assert abs(c2["depth_rmse_mm"] - 0.3) < 1e-12  # the missed episode has no depth estimate
    assert abs(c4["depth_rmse_mm"] - 0.4) < 1e-12
    assert none["false_positive_rate"] == 0.5 and none["p_nodule_first_max"] == 0.85
    o = s["overall"]
    assert abs(o["depth_rmse_mm"] - np.sqrt((0.09 + 0.16) / 2)) < 1e-12
    assert abs(o["depth_max_abs_error_mm"] - 0.4) < 1e-12
    assert o["detection_rate"] == 2 / 3 and o["sweeps_median"] == 3
    assert abs(c2["xy_rmse_mm"] - np.sqrt(2.0)) < 1e-12 and c2["localised_rate"] == 0.5
    assert c2["x_rmse_mm"] == c2["y_rmse_mm"] == 1.0  # one localised episode, 1 mm off each


def _piecewise_uniform_draws(rng, p, edges, n):
    """Monte Carlo draws from P(d) with each cell's mass uniform over the cell."""
    cell = rng.choice(len(p), n, p=p)
    return edges[cell] + rng.uniform(0, 1, n) * (edges[cell + 1] - edges[cell])


DEPTHS = np.round(np.arange(2.0, 8.01, 0.2), 1)


def _mixture_on_grid(means, sds, weights):
    """A Gaussian mixture's density at the grid depths, and its quantile function
    (scipy: the root of its CDF), the continuous belief the grid samples."""
    means, sds, weights = map(np.asarray, (means, sds, weights))
    p = (weights * stats.norm.pdf(DEPTHS[:, None], means, sds)).sum(-1)

    def quantile(q):
        cdf = lambda x: float((weights * stats.norm.cdf(x, means, sds)).sum()) - q  # noqa: E731
        return optimize.brentq(cdf, -50.0, 50.0, xtol=1e-10)

    return p / p.sum(), quantile


def test_credible_intervals_of_sampled_densities_against_scipy():
    """A belief wider than a cell is the density sampled at the grid depths: its intervals
    are the continuous density's own (single Gaussians and two-mode mixtures, away from
    the grid's ends), where spreading each cell's mass uniformly widens them."""
    rng = np.random.default_rng(4)
    np.testing.assert_allclose(cell_edges(DEPTHS)[[0, 1, -1]], [1.9, 2.1, 8.1])
    for k in range(24):
        if k % 2:
            mu = rng.uniform(3.5, 6.5, 2)
            sd = rng.uniform(0.15, 0.45, 2)
            w = np.array([0.7, 0.3])
        else:
            sd = np.array([rng.uniform(0.06, 0.8)])
            mu = rng.uniform(2.1 + 5 * sd[0], 7.9 - 5 * sd[0], 1) if sd[0] < 0.5 else \
                rng.uniform(4.5, 5.5, 1)
            w = np.array([1.0])
        p, quantile = _mixture_on_grid(mu, sd, w)
        for mass in (0.5, 0.9):
            lo, hi = credible_interval(p[None].astype(np.float32), DEPTHS, mass)
            ref = [quantile(0.5 - mass / 2), quantile(0.5 + mass / 2)]
            np.testing.assert_allclose([lo[0], hi[0]], ref, atol=0.01,
                                       err_msg=f"mu {mu}, sd {sd}, mass {mass}")
    # the widening the uniform reading gives a Gaussian of sd 0.06 mm sampled on the grid
    p, quantile = _mixture_on_grid([5.05], [0.06], [1.0])
    lo, hi = credible_interval(p[None], DEPTHS, 0.5)
    lo_u, hi_u = _uniform_interval(p, 0.5)
    ref = quantile(0.75) - quantile(0.25)
    assert abs((hi - lo)[0] - ref) < 0.005 and (hi_u - lo_u) > ref + 0.02


def _uniform_interval(p, mass):
    edges = cell_edges(DEPTHS)
    cdf = np.concatenate([[0.0], np.cumsum(p / p.sum())])
    return tuple(np.interp(0.5 + s * mass / 2, cdf, edges) for s in (-1, 1))


def test_credible_intervals_of_sharp_and_empty_beliefs():
    """A belief sharper than a cell keeps each depth's mass uniform over its cell (Monte
    Carlo reference); depths with no mass get none of the interval."""
    rng = np.random.default_rng(7)
    edges = cell_edges(DEPTHS)
    logits = rng.normal(0, 3, (4, DEPTHS.size)) * 20.0  # neighbours far below the mode
    p = np.exp(logits - logits.max(1, keepdims=True))
    p /= p.sum(1, keepdims=True)
    for mass in (0.5, 0.9):
        lo, hi = credible_interval(p, DEPTHS, mass)
        for i in range(len(p)):
            x = _piecewise_uniform_draws(rng, p[i], edges, 200_000)
            ref = np.quantile(x, [0.5 - mass / 2, 0.5 + mass / 2])
            np.testing.assert_allclose([lo[i], hi[i]], ref, atol=0.01)
    # a broad belief with no mass below 4 mm: the interval starts in the first cell with
    # mass, and the density next to the empty depths does not overshoot (the modified
    # Akima interpolant)
    p, _ = _mixture_on_grid([4.3], [0.8], [1.0])
    p = np.where(DEPTHS < 4.0 - 1e-9, 0.0, p)
    lo, hi = credible_interval(p[None], DEPTHS, 0.9)
    lo_u, hi_u = _uniform_interval(p, 0.9)
    assert 3.9 <= lo[0] < 4.2 and abs(hi[0] - hi_u) < 0.1


def test_coverage_of_a_calibrated_belief_is_nominal():
    """True depths drawn uniformly, beliefs the exact Gaussian posterior of one to three
    noisy readings sampled on the grid (float32, as the controller's): the 50 % / 90 %
    intervals cover at the nominal rates from beliefs sharper than a cell to broad ones;
    a brute-force count of the same intervals gives the same figure."""
    rng = np.random.default_rng(8)
    for sd in (0.015, 0.05, 0.1, 0.3):
        n, k = 3000, rng.integers(1, 4)
        truth = rng.uniform(2.0, 8.0, n)
        obs = truth[:, None] + sd * np.sqrt(k) * rng.standard_normal((n, k))
        lp = (-0.5 * ((obs[:, :, None] - DEPTHS) / (sd * np.sqrt(k))) ** 2).sum(1)
        p = np.exp(lp - lp.max(1, keepdims=True)).astype(np.float32)
        c50, c90 = (coverage(p, DEPTHS, truth, m) for m in (0.5, 0.9))
        assert abs(c50 - 0.5) < 0.05 and abs(c90 - 0.9) < 0.03, (sd, c50, c90)
    lo, hi = credible_interval(p, DEPTHS, 0.9)
    assert c90 == np.mean((truth >= lo) & (truth <= hi))


@pytest.mark.parametrize("p, depths, mass, match", [
    (np.full((2, 31), -0.1), DEPTHS, 0.9, "not a distribution"),
    (np.zeros((1, 31)), DEPTHS, 0.9, "not a distribution"),
    (np.full((1, 31), np.nan), DEPTHS, 0.9, "not a distribution"),
    (np.ones((1, 30)), DEPTHS, 0.9, "n_depth = 31"),
    (np.ones(31), DEPTHS, 0.9, "expected \\(n, n_depth\\)"),
    (np.ones((1, 31)), DEPTHS[::-1], 0.9, "strictly increasing"),
    (np.ones((1, 31)), DEPTHS, 1.2, "mass"),
])
def test_credible_interval_rejects_bad_inputs(p, depths, mass, match):
    with pytest.raises(ValueError, match=match):
        credible_interval(p, depths, mass)
    with pytest.raises(ValueError, match="qs"):
        depth_quantiles(np.ones((1, 31)), DEPTHS, [0.5, 1.5])


def test_reliability_table_against_brute_force():
    rng = np.random.default_rng(5)
    p = np.concatenate([rng.uniform(0, 1, 500), [0.0, 1.0, 0.1]])
    has = rng.uniform(0, 1, p.size) < p
    rows = reliability(p, has)
    assert len(rows) == 10 and sum(r["episodes"] for r in rows) == p.size
    for j, r in enumerate(rows):
        m = (p >= j / 10) & ((p < (j + 1) / 10) if j < 9 else (p <= 1.0))
        assert r["episodes"] == m.sum() and abs(r["nodule_rate"] - has[m].mean()) < 1e-12
        assert abs(r["p_nodule_mean"] - p[m].mean()) < 1e-12


def test_summarise_with_continuous_true_depths():
    rng = np.random.default_rng(6)
    depths = np.round(np.arange(2.0, 8.01, 0.2), 1)
    n = 300
    truth = rng.uniform(2, 8, n)
    cell = np.where(np.arange(n) < 250, 0, depths.size)  # the nodule cell does not matter
    est = truth + rng.normal(0, 0.3, n)
    p = np.exp(-0.5 * ((depths[None] - est[:, None]) / 0.3) ** 2)
    p /= p.sum(1, keepdims=True)
    pn = np.where(cell == 0, rng.uniform(0.7, 1, n), rng.uniform(0, 0.3, n))
    out = Outcome(cell=cell, p_nodule=pn, p_nodule_first=pn, depth_mm=est,
                  max_p_depth=p.max(1), x_mm=np.zeros(n), y_mm=np.zeros(n),
                  sweeps=np.full(n, 4), n_rejected=np.zeros(n, int), p_depth=p)
    s = summarise(out, depths, 0.8, true_depth_mm=truth)
    has, det = cell == 0, pn >= 0.8
    ok = has & det
    o = s["overall"]
    assert abs(o["depth_rmse_mm"] - np.sqrt(np.mean((est - truth)[ok] ** 2))) < 1e-12
    lo, hi = credible_interval(p[ok], depths, 0.5)
    assert o["coverage_50"] == np.mean((truth[ok] >= lo) & (truth[ok] <= hi))
    assert [b["case"] for b in s["bins"]][::5] == ["[2, 3) mm", "[7, 8] mm"]
    assert sum(b["episodes"] for b in s["bins"]) == 250
    for j, b in enumerate(s["bins"]):
        m = ok & (truth >= 2 + j) & (truth < 3 + j)
        assert abs(b["depth_rmse_mm"] - np.sqrt(np.mean((est - truth)[m] ** 2))) < 1e-12
    assert s["cases"][:6] == s["bins"] and s["cases"][-1]["case"] == "no nodule"
    assert sum(r["episodes"] for r in s["reliability"]) == n


def test_results_do_not_depend_on_chunking_or_devices():
    """Two fake CPU devices and chunks of 16 against one device and chunks of 6 (padded
    last chunk): episode i's key is fold_in(key, i) whatever the split, so the outcomes
    agree (two compiled programs, one subprocess)."""
    code = textwrap.dedent(
        """
        import jax, numpy as np
        from jaxpalp import Controller
        from jaxpalp.studies.episodes import episode_mesh, prominence_level, protocol_cells
        from jaxpalp.studies.metrics import summarise
        from jaxpalp.io import load_synthetic_tables
        assert len(jax.devices()) == 2, jax.devices()
        grid, t, _ = load_synthetic_tables()
        ctrl = Controller(grid, t["lateral"], t["longitudinal"], max_sweeps=12)
        cells = protocol_cells(grid, n_per_case=6)
        key = jax.random.key(1)
        two = prominence_level(ctrl, t["lateral"], t["longitudinal"], cells, key, chunk=16)
        one = prominence_level(ctrl, t["lateral"], t["longitudinal"], cells, key, chunk=6,
                               mesh=episode_mesh(jax.devices()[:1]))
        for name, x, y in zip(one._fields, one, two):
            if x.dtype.kind in "iub":
                np.testing.assert_array_equal(x, y, err_msg=name)
            else:
                np.testing.assert_allclose(x, y, rtol=1e-6, err_msg=name)
        s = summarise(two, grid.depths, 0.8)
        assert len(s["cases"]) == 5 and s["cases"][-1]["case"] == "no nodule"
        assert len(set(np.asarray(two.sweeps).tolist())) > 1  # not one trivial episode
        print("OK", len(cells))
        """
    )
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
               JAX_PLATFORMS="cpu")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "OK 30" in r.stdout


def test_campaign_sense_draws_the_held_out_trials():
    from jaxpalp.controller import Action
    from jaxpalp.studies.episodes import campaign_sense

    rng = np.random.default_rng(0)
    arr = rng.uniform(0, 1, (2, 15, 5, 7)).astype(np.float32)
    sense = campaign_sense(arr, 3)
    draws = jax.vmap(lambda k: sense(k, Action(np.int32(1), np.int32(4)))[0])(
        jax.random.split(jax.random.key(0), 500))
    assert set(np.unique(np.asarray(draws))) == set(arr[1, 4, 3])


def test_sense_may_see_the_controller_state():
    import jax.numpy as jnp

    from jaxpalp import run_episode

    grid, t, _ = load_synthetic_tables()
    ctrl = Controller(grid, t["lateral"], t["longitudinal"], max_sweeps=6)

    def sense(key, action, state):  # a prominence that depends on the sweep count
        return jnp.where(state.sweeps == 0, 1.0, 0.2), jnp.nan, jnp.nan

    final = jax.jit(lambda k: run_episode(ctrl, sense, k, sense_sees_state=True))(
        jax.random.key(0))
    h = np.asarray(final.history.prominence[: int(final.sweeps)])
    assert h[0] == 1.0 and np.all(h[1:] == np.float32(0.2))


def test_trace_level_episodes_on_raw_simulated_sweeps():
    """The demo's path: sim -> signal pipeline -> fitted tables -> controller, batched."""
    import models
    from jaxpalp import Grid, sim
    from jaxpalp.studies.episodes import trace_level

    grid = Grid.paper()
    tables = models.default_tables(grid)
    ctrl = Controller(grid, tables["lateral"], tables["longitudinal"], max_sweeps=4)
    phantom = sim.ecoflex_phantom(surface=sim.random_surface(jax.random.key(3)),
                                  nodule_depth_mm=[5.0], nodule_x_mm=[0.0], nodule_y_mm=[0.0])
    cells = np.asarray([0, grid.n_depth], np.int32)  # a nodule 2 mm deep, and none
    probe = sim.vlm_probe(grid.k_detect)
    out, xy, states = trace_level(ctrl, phantom, probe, cells, jax.random.key(0), chunk=2)
    np.testing.assert_array_equal(out.true_depth_mm, [2.0, np.nan])
    assert out.p_depth.shape == (2, grid.n_depth)
    np.testing.assert_allclose(out.p_depth @ grid.depths, out.depth_mm, rtol=1e-5)
    # detected; not detected (an uneven surface can leave P(N) undecided, never above P_N^th)
    assert out.p_nodule[0] > 0.99 and out.p_nodule[1] < 0.8
    assert out.sweeps[1] <= 2 and 2 <= out.sweeps[0] <= 4
    assert abs(out.depth_mm[0] - 2.0) < 1.0
    assert np.hypot(out.x_mm[0] - xy[0, 0], out.y_mm[0] - xy[0, 1]) < 3.0
    # Without a nodule the first lateral sweep may still cross a raised patch of this
    # surface (0.12 N here, above every no-nodule prominence of the training campaign,
    # max 0.09 N): then the controller localises and its longitudinal sweep refutes it.
    if np.isfinite(out.x_mm[1]):
        from jaxpalp.controller import LATERAL, LONGITUDINAL

        dirs = np.asarray(states.history.direction)[1, : int(out.sweeps[1])]
        assert dirs[0] == LATERAL and LONGITUDINAL in dirs and out.p_nodule[1] < 1e-3
    assert int(states.n_rejected.sum()) == 0

    # the same episodes at continuous depths: one more compiled program is not needed
    # (same probe and protocols: the depth range is a traced argument)
    from jaxpalp.studies.episodes import _compiled_episodes, trace_depth

    before = _compiled_episodes.cache_info()
    u, xy_u, _ = trace_level(ctrl, phantom, probe, cells, jax.random.key(0), chunk=2,
                             depth_range_mm=(2.0, 8.0))
    after = _compiled_episodes.cache_info()
    assert after.misses == before.misses and after.hits == before.hits + 1
    np.testing.assert_array_equal(xy_u, xy)  # the depth draw leaves the layout alone
    d = float(u.true_depth_mm[0])
    k_geo = jax.random.split(jax.random.fold_in(jax.random.key(0), 0))[0]
    assert d == float(trace_depth(k_geo, np.float32([2.0, 8.0])))
    assert 2.0 < d < 8.0 and min(abs(d - grid.depths)) > 1e-3 and np.isnan(u.true_depth_mm[1])
    assert u.p_nodule[0] > 0.99 and u.p_nodule[1] < 0.8
    assert abs(u.depth_mm[0] - d) < 1.0

    # a fresh surface per episode: episode 0 is the shared-surface episode on the surface
    # drawn from its own key (trace_surface), and the other episode sees another surface
    from jaxpalp.studies.episodes import trace_surface

    # (the phantom's surface has a drawn surface's shapes: the same compiled program)
    f, xy_f, _ = trace_level(ctrl, phantom, probe, cells, jax.random.key(0), chunk=2,
                             fresh_surfaces=True)
    assert _compiled_episodes.cache_info().misses == before.misses
    np.testing.assert_array_equal(xy_f, xy)
    own = phantom._replace(surface=trace_surface(k_geo, {}))
    g, _, _ = trace_level(ctrl, own, probe, cells, jax.random.key(0), chunk=2)
    # (the surface drawn in the program and on the host: equal up to float32 rounding)
    np.testing.assert_allclose([f.depth_mm[0], f.p_nodule[0]], [g.depth_mm[0], g.p_nodule[0]],
                               rtol=1e-4)
    assert abs(f.depth_mm[0] - out.depth_mm[0]) > 1e-3
    k1 = jax.random.split(jax.random.fold_in(jax.random.key(0), 1))[0]
    assert not np.allclose(trace_surface(k1, {}).height_mm, own.surface.height_mm)
    with pytest.raises(ValueError, match="fresh_surfaces"):
        trace_level(ctrl, phantom, probe, cells, jax.random.key(0), fresh_surfaces="yes")


def test_trace_program_shares_one_program_between_surface_modes_where_shapes_allow():
    """The builder and parameters trace_level hands to run_batched (nothing compiled)."""
    import jax.numpy as jnp

    from jaxpalp import Grid, sim
    from jaxpalp.studies.episodes import _default_protocols, _trace_program

    lat, lon = _default_protocols()
    probe, key = sim.vlm_probe(0.68), jax.random.key(0)
    depth = jnp.asarray(Grid.paper().depths, jnp.float32)
    span = jnp.zeros(2, jnp.float32)
    rough = sim.ecoflex_phantom(surface=sim.random_surface(jax.random.key(3)))
    flat = sim.ecoflex_phantom(surface=sim.flat_surface())

    def program(phantom, fresh):
        return _trace_program(probe, lat, lon, None, fresh, phantom, depth, span, key)

    b_plain, p_plain = program(rough, False)
    b_fresh, p_fresh = program(rough, {})
    assert b_plain is b_fresh and len(p_plain) == len(p_fresh) == 4
    assert not bool(p_plain[3]) and bool(p_fresh[3])
    assert p_fresh[0].surface is rough.surface
    # other surface settings are static: their own program
    b_rms, p_rms = program(rough, {"rms_mm": 0.2})
    assert b_rms is not b_plain and bool(p_rms[3])
    # a flat surface: its own program without the switch; fresh ones replace it
    b_flat, p_flat = program(flat, False)
    assert len(p_flat) == 3 and b_flat is not b_plain
    b_ff, p_ff = program(flat, {})
    assert b_ff is b_plain and bool(p_ff[3])
    assert p_ff[0].surface.height_mm.shape == rough.surface.height_mm.shape
