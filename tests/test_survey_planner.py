"""The survey planner against a numpy float64 reference of the same computation, its
rig-time accounting and its decisions."""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from survey_reference import cell_information as ref_info
from survey_reference import line_scores as ref_scores
from survey_reference import random_lik

from jaxpalp.survey import belief as area
from jaxpalp.survey.planner import (
    RigTime,
    Thresholds,
    candidates,
    cell_information,
    decided,
    line_of,
    plan,
    plan_tables,
)


@pytest.fixture(scope="module")
def setup():
    rng = np.random.default_rng(0)
    lik = random_lik(rng, n_k=2, n_d=4, offsets=np.arange(-8.0, 17.0, 2.0))
    grid = area.area_grid((0.0, 20.0, 0.0, 14.0), 2.0)
    b = area.init(grid, 4, 1.0)
    lo = rng.normal(-4, 3, grid.cx_mm.size)
    lpd = np.log(rng.dirichlet(np.ones(4), grid.cx_mm.size))
    b = b._replace(logit_nodule=jnp.asarray(lo, jnp.float32),
                   log_p_depth=jnp.asarray(lpd, jnp.float32))
    active = rng.random(grid.cx_mm.size) < 0.8
    return lik, grid, b, active


def test_cell_information_matches_numpy(setup):
    lik, grid, b, active = setup
    got = np.asarray(cell_information(b, plan_tables(lik), jnp.asarray(active)))
    want = ref_info(b.logit_nodule, b.log_pd if hasattr(b, "log_pd") else b.log_p_depth, lik,
                    active)
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=2e-3, atol=2e-4)
    assert np.all(got[..., ~active] == 0)


def test_plan_picks_the_reference_best_line(setup):
    lik, grid, b, active = setup
    cands = candidates(grid, np.asarray(lik.reach_mm), lateral_range_mm=(-6, 6),
                       longitudinal_range_mm=(-4, 4), segment_mm=8, segment_step_mm=6)
    u0 = int(round(-float(lik.offsets_mm[0]) / 2.0))
    rig = RigTime()
    fn = jax.jit(functools.partial(plan, grid_shape=grid.shape, cell_mm=2.0, u0_index=u0,
                                   offset_index=cands.offset_index, seg_lo=cands.seg_lo,
                                   seg_hi=cands.seg_hi, area_origin_mm=(0.0, 0.0), rig=rig))
    probe = np.array([3.0, -20.0])
    p = jax.tree.map(np.asarray, fn(b, plan_tables(lik), jnp.asarray(active),
                                    probe_xy_mm=jnp.asarray(probe)))
    info = ref_info(b.logit_nodule, b.log_p_depth, lik, active)
    scores = ref_scores(info, grid.shape, u0, cands)
    best = (-1.0, None)
    for a, name in enumerate(("lateral", "longitudinal")):
        for k in range(scores[name].shape[0]):
            for jj, j in enumerate(cands.offset_index[name]):
                for si, (lo, hi) in enumerate(zip(cands.seg_lo[name], cands.seg_hi[name],
                                                  strict=True)):
                    line = line_of(grid, name, int(j), int(lo), int(hi))
                    move = math.hypot(*(np.asarray(line.start_xy) - probe))
                    secs = rig.total_s(a, line.length_mm, move)
                    r = scores[name][k, jj, si] / secs
                    if r > best[0]:
                        best = (r, (a, k, int(j), int(lo), int(hi), secs,
                                    scores[name][k, jj, si]))
    a, k, j, lo, hi, secs, inf = best[1]
    assert (int(p.direction), int(p.k_index), int(p.j), int(p.lo), int(p.hi)) == (a, k, j, lo, hi)
    np.testing.assert_allclose(float(p.seconds), secs, rtol=1e-5)
    np.testing.assert_allclose(float(p.information), inf, rtol=2e-3)


def test_line_of_covers_its_cells():
    grid = area.area_grid((0.0, 100.0, 0.0, 80.0), 2.0)
    ln = line_of(grid, "lateral", 5, 0, 40)
    assert ln.offset_mm == 10.0 and ln.length_mm % 6 == 0
    assert ln.start_mm <= 0 - 14 and ln.start_mm + ln.length_mm >= 80 + 10
    ln = line_of(grid, "longitudinal", 3, 10, 25)
    assert ln.offset_mm == 6.0 and ln.start_mm >= 50 + 14
    assert ln.start_mm - ln.length_mm <= 20 - 10


def test_decided_empty_and_found():
    grid = area.area_grid((0.0, 40.0, 0.0, 40.0), 2.0)
    depths = np.linspace(2, 8, 31)
    b = area.init(grid, depths.size, 1.0)
    prior = float(b.logit_nodule[0])
    th = Thresholds()
    dec, found = decided(b, grid, depths, prior, th)
    assert not dec.any() and not found  # nothing swept: nothing decided
    lo = np.full(grid.cx_mm.size, prior - 5.0)
    c = np.flatnonzero((grid.cx_mm == 20) & (grid.cy_mm == 20))[0]
    lo[c] = 8.0
    lpd = np.full((lo.size, depths.size), -np.log(depths.size))
    b2 = b._replace(logit_nodule=jnp.asarray(lo, jnp.float32), log_p_depth=jnp.asarray(lpd))
    dec, found = decided(b2, grid, depths, prior, th)
    assert len(found) == 1 and not dec[c] and dec.sum() == dec.size - 1  # depth undecided
    sharp = lpd.copy()
    sharp[c] = np.log(np.where(np.abs(depths - 5.0) < 0.25, 0.45, 0.1 / 29) + 1e-12)
    b3 = b2._replace(log_p_depth=jnp.asarray(sharp - np.log(np.exp(sharp).sum(1, keepdims=True))))
    dec, _ = decided(b3, grid, depths, prior, th)
    assert dec.all()


def test_rig_time_accounting():
    rig = RigTime()
    assert rig.total_s(0, 120.0, 0.0) == pytest.approx(1.0 + 2.0 + 6.2 + 4.0)
    assert rig.total_s(1, 60.0, 40.0) == pytest.approx(1.0 + 2.0 + 2.0 + 2.2 + 2.0)
