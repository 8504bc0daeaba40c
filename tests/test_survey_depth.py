"""The survey's depth phase (jaxpalp.survey.depth): its belief against a numpy re-derivation
of Eq. 3 on the joint (depth x site effect) grid with the shipped within-site densities,
its stopping rule against Algorithm 1's line 24 recomputed in numpy, its lines, zero
point and rig time."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.special import logsumexp

from jaxpalp.cli.tables import survey_depth_controller
from jaxpalp.survey.depth import (
    DEPTH_LINE_MM,
    DEPTH_ZERO_ALONG_MM,
    NoduleDepth,
    depth_line,
    line_seconds,
    zero_point,
)
from jaxpalp.survey.planner import RigTime
from models.offset import load_default_offset_table

DEPTHS = np.round(np.arange(2.0, 8.0001, 0.2), 1)


@pytest.fixture(scope="module")
def ctrl():
    return survey_depth_controller()


@pytest.fixture(scope="module")
def lik():
    return load_default_offset_table().to_likelihood(DEPTHS)


def _site_log_lik(site, f, k):
    """log p_K(F | cell, z_j) in numpy: the within-site log-normal of F e^{-s}, s =
    sigma_cell z_j, times the Jacobian e^{-s}."""
    w = site.within
    mu = np.asarray(w.means, np.float64)[k, :, 0][:, None]
    om = np.asarray(w.scales, np.float64)[k, :, 0][:, None]
    s = np.asarray(site.sigma, np.float64)[:, None] * np.asarray(site.nodes, np.float64)[None]
    g = f * np.exp(-s)
    log_g = np.log(g)
    return (-log_g - np.log(om) - 0.5 * np.log(2 * np.pi) - 0.5 * ((log_g - mu) / om) ** 2
            - s)


def test_the_depth_belief_is_eq3_on_the_joint_grid_in_numpy(ctrl, lik):
    assert ctrl.rule == "eig" and ctrl.site is not None
    ph = NoduleDepth(ctrl, lik, 50.0, 40.0, localise=False, max_sweeps=30)
    site = ctrl.site
    log_prior_site = np.asarray(site.log_prior, np.float64)
    n_d = ctrl.grid.n_depth
    # P(N) = 1/2, flat P(d): the cells' prior, depths then no nodule
    log_prior = np.r_[np.full(n_d, math.log(0.5 / n_d)), math.log(0.5)]
    total = np.zeros((n_d + 1, log_prior_site.size))
    th = ctrl.thresholds
    rng = np.random.default_rng(3)
    prev_pd = np.full(n_d, 1.0 / n_d)
    for i, f in enumerate(rng.uniform(0.27, 0.33, 6)):
        step = ph.next()
        assert step is not None and step.kind == "depth"
        assert step.line == depth_line(50.0, 40.0)
        assert step.stiffness == float(ctrl.grid.stiffnesses[step.k_index])
        ph.observe_depth(step.k_index, float(f), 10.0 + i, 10.0 + i)
        total += _site_log_lik(site, float(np.float32(f)), step.k_index)
        log_post = log_prior + logsumexp(total + log_prior_site[None], axis=1)
        post = np.exp(log_post - logsumexp(log_post))
        p_n = post[:n_d].sum()
        pd = post[:n_d] / p_n
        np.testing.assert_allclose(ph.p_nodule, p_n, rtol=2e-4, atol=1e-6)
        np.testing.assert_allclose(ph.p_depth(), pd, rtol=2e-3, atol=2e-6)
        e = ph.estimate()
        np.testing.assert_allclose(e["depth_mm"], pd @ DEPTHS, atol=2e-4)
        assert e["x_mm"] == float(np.median(10.0 + np.arange(i + 1)))
        # Algorithm 1, line 24, in numpy: IG over D (Eq. 4), max P(d), P(N)
        pos = pd > 0
        ig = float(np.sum(pd[pos] * (np.log(pd[pos]) - np.log(prev_pd[pos]))))
        prev_pd = pd
        go = (p_n > 1 - th.p_nodule) and pd.max() < th.p_depth and ig > th.info_gain
        if not go:
            assert ph.next() is None and ph.ended
            break
    else:
        assert ph.next() is not None
    assert i >= 1  # the sequence ran past the first sweep


def test_a_dark_line_rules_the_nodule_out(ctrl, lik):
    ph = NoduleDepth(ctrl, lik, 50.0, 40.0, localise=False)
    while (step := ph.next()) is not None:
        ph.observe_depth(step.k_index, 0.0005)
    assert ph.ruled_out and ph.n >= 1


def test_localisation_comes_first_and_the_cap_holds(ctrl, lik):
    ph = NoduleDepth(ctrl, lik, 50.0, 40.0, max_sweeps=2)
    st = ph.next()
    assert st.kind == "localise" and st.line.direction == "lateral"
    assert st.line.start_mm < 40.0 - 15.0 and st.line.start_mm + st.line.length_mm > 55.0
    ph.localised = True  # as after a localisation sweep that saw no peak
    n = 0
    while (st := ph.next()) is not None:
        ph.observe_depth(st.k_index, 0.3)
        n += 1
    assert n <= 2


def test_depth_line_zero_point_and_rig_time():
    ln = depth_line(30.0, 20.0)
    assert ln.direction == "longitudinal" and ln.offset_mm == 20.0
    assert ln.length_mm == DEPTH_LINE_MM == 120.0
    assert ln.start_xy == (90.0, 20.0) and ln.end_xy == (-30.0, 20.0)
    assert zero_point(ln, DEPTH_ZERO_ALONG_MM) == (30.0, 20.0)
    rig = RigTime()
    # from (30, 0): 20 mm to the zero point, lift, 60 mm back to the start
    want = (rig.lift_s + 20 / rig.move_speed_mm_s + rig.zero_s + rig.lift_s
            + 60 / rig.move_speed_mm_s + rig.fixed_s[1] + 120 / rig.speed_mm_s)
    assert line_seconds(rig, ln, (30.0, 0.0), DEPTH_ZERO_ALONG_MM) == pytest.approx(want)
    # zero at the start: the planner's accounting
    want0 = rig.lift_s + math.hypot(60, 20) / rig.move_speed_mm_s + rig.zero_s \
        + rig.fixed_s[1] + 4.0
    assert line_seconds(rig, ln, (30.0, 0.0)) == pytest.approx(want0)


def test_a_second_nodule_on_the_line_does_not_give_its_peak(ctrl, lik):
    import jax
    import jax.numpy as jnp

    from jaxpalp.lab.phantom_map import from_dict, to_sim_phantom
    from jaxpalp.lab.specimen import random_specimen, simulate_line
    from jaxpalp.signal import process
    from jaxpalp.signal.peaks import line_profile, window_observation

    doc = random_specimen(3, n_nodules=2).to_dict()
    doc["nodules"][0].update(x_mm=40.0, y_mm=40.0, depth_mm=7.5)
    doc["nodules"][1].update(x_mm=70.0, y_mm=41.0, depth_mm=2.0)
    phantom = to_sim_phantom(from_dict(doc))
    ph = NoduleDepth(ctrl, lik, 40.0, 40.0, localise=False)
    st = ph.next()
    rec = simulate_line(jax.random.key(0), phantom, st.line, st.stiffness,
                        zero_along_mm=st.zero_along_mm)
    feats = process(rec)
    assert abs(float(feats.x_n) - 70.0) < 3.0  # the sweep's highest peak: the shallow one
    ph.observe(st, rec)
    own = window_observation(line_profile(rec), jnp.asarray([40.0], jnp.float32), 6.0)
    f_used = float(ph.state.history.prominence[0])
    assert f_used == pytest.approx(float(own.f_n[0]), rel=1e-6)
    assert f_used < 0.8 * float(feats.prominence)
    assert abs(ph.estimate()["x_mm"] - 40.0) < 2.0
