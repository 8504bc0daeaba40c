"""The tactile x estimate (issue 14): the bump fit against the centroid it replaces.

Two forward models the estimator is not built on: a Boussinesq point load under the skin
(an analytical pressure profile, with noise and saturation) and the project's simulator
(lateral sweeps through ``jaxpalp.signal.process`` at the campaign's module shifts). The
fit's own objective is checked against scipy's least squares.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import least_squares
from test_signal_traces import recording

import jaxpalp.signal as sig
from jaxpalp.recording import DEFAULT_TAXEL_POSITIONS_MM
from jaxpalp.signal.tactile import array_geometry, fit_bump, subtaxel_position

POS = np.asarray(DEFAULT_TAXEL_POSITIONS_MM, np.float64)


def boussinesq_maps(offsets_mm, depth_mm, seed, peak=1.1, noise=0.01):
    """Baseline-corrected taxel readings under a point load ``depth_mm`` below the skin.

    Vertical stress of a Boussinesq point load: p(r) ~ (1 + (r / d)^2)^(-5/2); scaled so the
    top reads ``peak`` x full scale, clipped at full scale (1), plus white noise. Nodule
    centres at (offset, y) with y uniform in +-2 mm.

    Returns:
        (maps (n, 7), usable (n, 7): not saturated, truth (n, 2) mm).
    """
    rng = np.random.default_rng(seed)
    truth = np.stack([offsets_mm, rng.uniform(-2.0, 2.0, len(offsets_mm))], 1)
    r = np.linalg.norm(POS[None] - truth[:, None], axis=-1)
    clean = peak * (1.0 + (r / depth_mm) ** 2) ** -2.5
    saturated = clean >= 1.0
    maps = np.minimum(clean, 1.0) + noise * rng.standard_normal(clean.shape)
    return maps, ~saturated, truth


def _fit_x(maps, usable):
    pos = jnp.asarray(POS, jnp.float32)
    fit = jax.vmap(lambda m, u: fit_bump(m, u, pos))(jnp.asarray(maps, jnp.float32),
                                                     jnp.asarray(usable))
    return np.asarray(fit.position_mm[:, 0]), np.asarray(fit.ok)


def _centroid_x(maps, usable):
    m = np.where(usable, np.maximum(maps, 0.0), 0.0)
    m = m / m.max(axis=1, keepdims=True)
    pos = jnp.asarray(POS, jnp.float32)
    c = jax.vmap(lambda v: subtaxel_position(v, pos))(jnp.asarray(m, jnp.float32))
    return np.asarray(c[:, 0])


@pytest.mark.parametrize("depth_mm, bound_mm", [(8.0, 1.5), (10.0, 1.6)])
def test_fit_is_unbiased_on_an_analytical_pressure_profile(depth_mm, bound_mm):
    """Offsets 0..8 mm (the ring and a third of a pitch beyond) on both sides.

    The deeper load spreads wider than the fit's width prior (4.5 mm) expects and reaches
    1.51 mm at 8 mm: the issue's 1.5 mm holds where the profile's width is near the prior.
    """
    offsets = np.concatenate([np.linspace(-8.0, 8.0, 17)] * 2)
    maps, usable, truth = boussinesq_maps(offsets, depth_mm, seed=int(depth_mm))
    assert (~usable).any()  # some maps saturate: those taxels are left out
    x_fit, ok = _fit_x(maps, usable)
    x_cen = _centroid_x(maps, usable)
    err_fit, err_cen = np.abs(x_fit - truth[:, 0]), np.abs(x_cen - truth[:, 0])
    assert ok.all()
    assert err_fit.max() <= bound_mm, err_fit.max()
    # what was fixed: past the ring the centroid sticks to the outer taxels
    far = np.abs(offsets) >= 6.5
    assert err_cen.max() >= 4.0 and err_cen[far].mean() >= 1.2
    assert err_fit[far].mean() <= 0.6 * err_cen[far].mean()
    assert np.all(np.sign(x_cen - truth[:, 0])[far] == -np.sign(offsets[far]))


def test_fit_beats_the_centroid_out_to_twelve_mm():
    """Two pitches off the centre (beyond the ring) the fit extrapolates the profile's
    decay; its error there depends on how far the true profile's tail is from a Gaussian's,
    so the bound is looser than within the ring, but well under the centroid's."""
    offsets = np.array([-12.0, -11.0, -10.0, 10.0, 11.0, 12.0] * 3)
    maps, usable, truth = boussinesq_maps(offsets, 9.0, seed=3)
    x_fit, ok = _fit_x(maps, usable)
    err_fit = np.abs(x_fit - truth[:, 0])
    err_cen = np.abs(_centroid_x(maps, usable) - truth[:, 0])
    assert ok.all()
    assert err_fit.max() <= 4.5 and err_fit.mean() <= 3.5
    assert err_cen.min() >= 3.9 and err_cen.mean() >= 4.9
    assert err_fit.mean() <= err_cen.mean() - 1.5


def _bump_residuals(th, yn):
    """fit_bump's residuals in float64: bump minus normalised map, and the width prior."""
    d2 = ((POS - th[:2]) ** 2).sum(1)
    model = np.exp(th[2] - 0.5 * d2 * np.exp(-2 * th[3]))
    return np.r_[model - yn, 1.0 * (th[3] - np.log(4.5))]


def test_fit_minimises_its_objective_like_scipy():
    """Same residuals (Gaussian bump, prior on log width) solved by scipy in float64."""
    rng = np.random.default_rng(7)
    for _ in range(6):
        c = rng.uniform(-6.0, 6.0, 2)
        s = rng.uniform(3.5, 6.0)
        y = 0.7 * np.exp(-0.5 * ((POS - c) ** 2).sum(1) / s**2)
        y = y + 0.01 * rng.standard_normal(7)
        fit = fit_bump(jnp.asarray(y, jnp.float32), jnp.ones(7, bool),
                       jnp.asarray(POS, jnp.float32), n_steps=30)
        ref = least_squares(_bump_residuals, np.r_[c + 1.0, 0.0, np.log(4.5)],
                            xtol=1e-12, ftol=1e-12, args=(y / y.max(),))
        assert bool(fit.ok)
        np.testing.assert_allclose(np.asarray(fit.position_mm), ref.x[:2], atol=0.05)
        np.testing.assert_allclose(float(fit.width_mm), np.exp(ref.x[3]), rtol=0.02)


def test_ill_posed_maps_fall_back_to_the_centroid_with_the_flag():
    pos = jnp.asarray(POS, jnp.float32)
    good = 0.5 * np.exp(-0.5 * ((POS - [2.0, 1.0]) ** 2).sum(1) / 4.5**2)
    cases = {
        "nan": np.full(7, np.nan),
        "zero": np.zeros(7),
        "negative": -np.abs(good),
        "one taxel": np.where(np.arange(7) == 3, 0.4, 0.0),
        "ramp": np.exp(0.8 * POS[:, 0]),  # monotone along x: the top runs off the array
    }
    for name, m in cases.items():
        fit = fit_bump(jnp.asarray(m, jnp.float32), jnp.ones(7, bool), pos)
        assert not bool(fit.ok), name
        assert np.all(np.isfinite(np.asarray(fit.position_mm))), name
    ramp = cases["ramp"]
    fit = fit_bump(jnp.asarray(ramp, jnp.float32), jnp.ones(7, bool), pos)
    ref = subtaxel_position(jnp.asarray(ramp / ramp.max(), jnp.float32), pos)
    np.testing.assert_allclose(np.asarray(fit.position_mm), np.asarray(ref), atol=1e-5)
    # every taxel saturated: nothing usable
    fit = fit_bump(jnp.asarray(good, jnp.float32), jnp.zeros(7, bool), pos)
    assert not bool(fit.ok) and int(fit.n_responding) == 0
    # a NaN or saturated taxel is left out, the rest still fit
    for bad in ("nan", "saturated"):
        m = good.copy()
        usable = np.ones(7, bool)
        if bad == "nan":
            m[4] = np.nan
        else:
            m[0], usable[0] = 5.0, False
        fit = fit_bump(jnp.asarray(m, jnp.float32), jnp.asarray(usable), pos)
        assert bool(fit.ok), bad
        np.testing.assert_allclose(np.asarray(fit.position_mm), [2.0, 1.0], atol=0.2)


def test_fit_is_bounded_to_the_array():
    centre, radius, pitch = (np.asarray(v) for v in array_geometry(jnp.asarray(POS)))
    np.testing.assert_allclose(centre, 0.0, atol=1e-6)
    np.testing.assert_allclose([radius, pitch], [6.0, 6.0], rtol=1e-6)
    maps, usable, truth = boussinesq_maps(np.linspace(-20.0, 20.0, 41), 9.0, seed=5)
    x_fit, ok = _fit_x(maps, usable)
    pos = jnp.asarray(POS, jnp.float32)
    fits = jax.vmap(lambda m, u: fit_bump(m, u, pos))(jnp.asarray(maps, jnp.float32),
                                                      jnp.asarray(usable))
    dist = np.linalg.norm(np.asarray(fits.position_mm), axis=1)
    assert np.all(dist[ok] <= 1.5 * 6.0 + 6.0 + 1e-4)


def test_jit_and_vmap_match_the_eager_call():
    maps, usable, _ = boussinesq_maps(np.array([-8.0, -2.0, 0.0, 5.0, 11.0]), 9.0, seed=11)
    maps[4, 2] = np.nan
    pos = jnp.asarray(POS, jnp.float32)
    m, u = jnp.asarray(maps, jnp.float32), jnp.asarray(usable)
    eager = [fit_bump(m[i], u[i], pos) for i in range(len(maps))]
    jitted = jax.jit(fit_bump)
    batched = jax.jit(jax.vmap(lambda a, b: fit_bump(a, b, pos)))(m, u)
    for i, one in enumerate(eager):
        j = jitted(m[i], u[i], pos)
        for name in one._fields:
            np.testing.assert_allclose(np.asarray(getattr(j, name)),
                                       np.asarray(getattr(one, name)), atol=1e-4)
            np.testing.assert_allclose(np.asarray(getattr(batched, name)[i]),
                                       np.asarray(getattr(one, name)), atol=1e-4)


def test_process_selects_the_estimate():
    rec, truth = recording(0, nodule_offset_mm=-4.0)
    fit = sig.process(rec)
    old = sig.process(rec, sig.SignalParams(tactile_method="centroid"))
    assert bool(fit.tactile_fit_ok) and not bool(old.tactile_fit_ok)
    ref = subtaxel_position(jnp.asarray(old.tactile_map_normalised),
                            jnp.asarray(rec.taxel_positions, jnp.float32))
    np.testing.assert_allclose(float(old.x_n), float(old.probe_x) + float(ref[0]), atol=1e-4)
    plain = sig.process(rec, sig.SignalParams(tactile_gain_normalise=False))
    assert abs(float(plain.x_n) - truth["x_n"]) < abs(float(old.x_n) - truth["x_n"])
    # this synthetic map adds a bump independent of each taxel's baseline (0.2 +- 0.02):
    # dividing by the baseline costs a little there (no deflection: its layout is centred)
    assert abs(float(fit.x_n) - truth["x_n"]) < 0.6
    long_rec, _ = recording(0, direction="longitudinal")
    assert not bool(sig.process(long_rec).tactile_fit_ok)
    with pytest.raises(ValueError, match="params.tactile_method"):
        sig.process(rec, sig.SignalParams(tactile_method="mean"))
    with pytest.raises(ValueError, match="params.tactile_fit_width_mm"):
        sig.process(rec, sig.SignalParams(tactile_fit_width_mm=0.0))
    bad = {"tactile_contact_centroid_mm": 60.0, "tactile_link_length_mm": -1.0,
           "tactile_probe_angle_deg": 95.0, "tactile_min_baseline": 1.0}
    for name, value in bad.items():
        with pytest.raises(ValueError, match=f"params.{name}"):
            sig.process(rec, sig.SignalParams(**{name: value}))


# ---------------------------------------------------------------------------------------
# The two corrections of a lateral sweep: the palm's tilt (gain) and its deflection
# ---------------------------------------------------------------------------------------

#: A VLM-like probe for the analytical palm: taxel layout relative to the undeflected tip
#: edge (the simulator's convention), link length and angle.
L_MM, A0_DEG = 60.0, 32.0
PALM_POS = POS + [-14.0 * np.cos(np.deg2rad(A0_DEG)), 0.0]


def test_probe_geometry_defaults_are_the_simulated_probe():
    from jaxpalp.signal.tactile import VLM_LINK_LENGTH_MM, VLM_PROBE_ANGLE_DEG
    from jaxpalp.sim import vlm_probe
    from jaxpalp.sim.probe import PROBE_ANGLE_DEG

    probe = vlm_probe()
    assert VLM_LINK_LENGTH_MM == pytest.approx(float(probe.link_length_mm))
    assert VLM_PROBE_ANGLE_DEG == pytest.approx(PROBE_ANGLE_DEG)
    np.testing.assert_allclose(probe.taxel_positions_mm, PALM_POS, atol=1e-5)


def _palm_points(theta):
    """Taxels of the analytical palm rotated by theta about the joint, by vectors: (x of
    each taxel relative to the undeflected tip edge (mm), palmar distance s (mm))."""
    a0, a = np.deg2rad(A0_DEG), np.deg2rad(A0_DEG) - theta
    joint = np.array([-L_MM * np.cos(a0), L_MM * np.sin(a0)])  # tip edge at the origin
    s = -PALM_POS[:, 0] / np.cos(a0)
    along = np.array([np.cos(a), -np.sin(a)])  # from the joint toward the tip
    pts = joint[None] + (L_MM - s)[:, None] * along[None]
    return pts[:, 0], s


def test_deflected_positions_rotate_the_palm_about_the_joint():
    from jaxpalp.signal.tactile import deflected_positions

    pos = jnp.asarray(PALM_POS, jnp.float32)
    np.testing.assert_allclose(np.asarray(deflected_positions(pos, 0.0)), PALM_POS, atol=1e-5)
    for deg in (5.0, 21.0, 29.0):
        got = np.asarray(deflected_positions(pos, jnp.deg2rad(deg)))
        x_ref, _ = _palm_points(np.deg2rad(deg))
        np.testing.assert_allclose(got[:, 0], x_ref, atol=1e-4)
        np.testing.assert_allclose(got[:, 1], PALM_POS[:, 1], atol=1e-6)
    # at the ~21 deg of a lateral sweep the array moves about 6 mm toward the tip
    shift = np.asarray(deflected_positions(pos, jnp.deg2rad(21.0)))[0, 0] - PALM_POS[0, 0]
    assert 5.5 < shift < 6.5
    # a layout centred on the reported point is not a palm behind the tip edge: unchanged
    np.testing.assert_allclose(
        np.asarray(deflected_positions(jnp.asarray(POS, jnp.float32), 0.3)), POS, atol=1e-6)


def test_joint_deflection_solves_the_torque_balance():
    from jaxpalp.signal.tactile import joint_deflection

    a0 = np.deg2rad(A0_DEG)
    for force, k in ((5.0, 0.68), (6.8, 0.94), (0.5, 0.65)):
        th = float(joint_deflection(jnp.float32(force), jnp.float32(k)))
        torque = force * (L_MM - 8.0) * 1e-3 * np.cos(a0 - th)
        assert k * th == pytest.approx(torque, rel=1e-4)
    assert float(joint_deflection(jnp.float32(0.0), jnp.float32(0.68))) == 0.0
    for k in (0.0, -1.0, np.nan):  # no stiffness: no correction
        assert float(joint_deflection(jnp.float32(5.0), jnp.float32(k))) == 0.0
    # far past the stop: held below the link's angle
    assert float(joint_deflection(jnp.float32(500.0), jnp.float32(0.65))) < a0


def tilted_palm_maps(offsets_mm, theta, depth_mm=8.0, seed=0, noise=0.005):
    """Prominences and baselines of a deflected, tilted palm on a linear Winkler bed.

    A forward model of its own (not the simulator's): the palm rotated by theta about the
    joint; the bed's pressure is proportional to the local indentation, which falls
    linearly from the tip (4.6 mm) along the palm; a nodule thins the layer so that the
    pressure rises by the factor 1 + 1.5 (1 + (r / d)^2)^(-5/2) (the Boussinesq profile of
    the first test) at distance r from it. Nodule centres at (x of the deflected array's
    centre + offset, y uniform in +-2 mm).

    Returns:
        (prominences (n, 7), baselines (n, 7), truth (n, 2) mm in the probe frame).
    """
    rng = np.random.default_rng(seed)
    x, s = _palm_points(theta)
    taxels = np.stack([x, PALM_POS[:, 1]], 1)
    truth = np.stack([x[0] + offsets_mm, rng.uniform(-2.0, 2.0, len(offsets_mm))], 1)
    delta = 4.6 - s * np.sin(np.deg2rad(A0_DEG) - theta)
    base = 0.1 * delta[None, :] * np.ones((len(offsets_mm), 1))
    r = np.linalg.norm(taxels[None] - truth[:, None], axis=-1)
    prom = base * 1.5 * (1.0 + (r / depth_mm) ** 2) ** -2.5
    prom = prom + noise * rng.standard_normal(prom.shape)
    return prom, base + noise * rng.standard_normal(base.shape), truth


def test_both_corrections_unbias_an_analytical_tilted_deflected_palm():
    """The deflection from the force and stiffness that balance it, the gain from each
    taxel's baseline: together within 1 mm over offsets of +-5 mm, 1.7 mm at the ring's
    -x taxel (6 mm, where the palm barely touches: its baseline is a tenth of the tip
    side's, and its noise is divided by it); the plain fit
    at the recording's positions is off by the deflection, and the deflected fit without
    the gain is pulled toward the tip (+x), where the taxels are pressed deeper."""
    from jaxpalp.signal.tactile import normalised_map, tactile_position

    theta, k = np.deg2rad(21.0), 0.68
    force = k * theta / ((L_MM - 8.0) * 1e-3 * np.cos(np.deg2rad(A0_DEG) - theta))
    offsets = np.linspace(-6.0, 6.0, 13)
    prom, base, truth = tilted_palm_maps(offsets, theta)
    pos = jnp.asarray(PALM_POS, jnp.float32)
    usable = jnp.ones(7, bool)

    def estimate(params):
        def one(p, b):
            norm, _ = normalised_map(p, usable)
            return tactile_position(p, norm, usable, pos, params, baseline=b,
                                    force_n=jnp.float32(force), stiffness=jnp.float32(k))
        xy, ok = jax.jit(jax.vmap(one))(jnp.asarray(prom, jnp.float32),
                                        jnp.asarray(base, jnp.float32))
        assert np.asarray(ok).all()
        return np.asarray(xy[:, 0]) - truth[:, 0]

    both = estimate(sig.SignalParams())
    no_gain = estimate(sig.SignalParams(tactile_gain_normalise=False))
    plain = estimate(sig.SignalParams(tactile_gain_normalise=False, tactile_deflection=False))
    assert np.abs(both[np.abs(offsets) <= 5.0]).max() <= 1.0, both
    assert np.abs(both).max() <= 1.7, both
    assert abs(both.mean()) <= 0.3
    assert no_gain.mean() >= 1.0  # toward the tip
    assert plain.mean() <= -4.0  # the recording's positions: ~6 mm behind the taxels


def test_simulated_lateral_sweeps_at_the_campaign_shifts():
    """The project's simulator: one nodule at x = 0, the module shifted 0..20 mm (the
    nodule 12 mm toward the tip .. 8 mm toward the joint from the array's centre)."""
    from jaxpalp.sim import ecoflex_phantom, lateral_protocol, simulate_sweep, vlm_probe

    phantom = ecoflex_phantom(nodule_depth_mm=[5.0], nodule_x_mm=[0.0], nodule_y_mm=[0.0])
    probe, protocol = vlm_probe(0.68), lateral_protocol()
    recs = [simulate_sweep(jax.random.PRNGKey(i), phantom, probe, protocol,
                           (float(shift), -60.0)) for i, shift in enumerate(range(0, 25, 5))]
    batch = sig.process_batch(recs)
    old = sig.process_batch(recs, sig.SignalParams(tactile_method="centroid"))
    err_fit, err_cen = np.abs(batch.x_n), np.abs(old.x_n)
    assert batch.tactile_fit_ok.all()
    # the centroid's worst (the shift that puts the nodule farthest off the array's centre)
    # is roughly halved; what is left is not the estimator's (see docs/tactile.md)
    assert err_cen.max() >= 5.0
    assert err_fit.max() <= 0.75 * err_cen.max()
    assert err_fit.mean() <= 0.8 * err_cen.mean()
