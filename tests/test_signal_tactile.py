"""The tactile x estimate (issue 14): the bump fits against the centroid they replace.

Forward models the estimators are not built on: a Boussinesq point load under the skin
(an analytical pressure profile, with noise and saturation), the same load under a
deflected palm tilted against a linear Winkler bed, at one instant and swept past the
array, and the project's simulator (lateral sweeps through ``jaxpalp.signal.process`` at
the campaign's module shifts). The fits' own objectives are checked against scipy's least
squares.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import least_squares
from test_signal_traces import recording

import jaxpalp.signal as sig
from jaxpalp.recording import DEFAULT_TAXEL_POSITIONS_MM
from jaxpalp.signal.localise import tactile_position
from jaxpalp.signal.tactile import normalised_map, subtaxel_position
from jaxpalp.signal.tactile_fit import TactileSeries, array_geometry, fit_bump, fit_sweep_bump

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
    # the map fit on the plain map (no gain: this synthetic bump is added independently
    # of each taxel's baseline, 0.2 +- 0.02; no deflection: its layout is centred)
    plain = fit_bump(jnp.asarray(fit.tactile_map), jnp.asarray(~fit.saturated),
                     jnp.asarray(rec.taxel_positions, jnp.float32))
    x_plain = float(fit.probe_x) + float(plain.position_mm[0])
    assert abs(x_plain - truth["x_n"]) < abs(float(old.x_n) - truth["x_n"])
    # the default sweep fit, on the map divided by the baselines: within a third of a mm
    assert abs(float(fit.x_n) - truth["x_n"]) < 0.35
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


@functools.partial(jax.jit, static_argnames="params")
def _palm_estimates(prom, base, shift, force, k, *, params):
    """tactile_position on the analytical palm's maps (n, 7) or frames (n, 81, 7) (then
    the map is frame 40 and the sweep's frames are those within 0.5 s of it)."""
    pos = jnp.asarray(PALM_POS, jnp.float32)
    usable = jnp.ones(7, bool)

    def one(p, b):
        series = None
        if shift is not None:
            near = (jnp.abs(jnp.arange(-40, 41) / 20.0) <= 0.5)[:, None] & usable[None]
            series = TactileSeries(p, b, near, shift)
            p, b = p[40], b[40]
        norm, _ = normalised_map(p, usable)
        return tactile_position(p, norm, usable, pos, params, baseline=b, force_n=force,
                                stiffness=k, series=series)

    return jax.vmap(one)(prom, base)


def test_both_corrections_unbias_an_analytical_tilted_deflected_palm():
    """The deflection from the force and stiffness that balance it, the gain from each
    taxel's baseline: together within 1 mm over offsets of +-5 mm, 1.7 mm at the ring's
    -x taxel (6 mm, where the palm barely touches: its baseline is a tenth of the tip
    side's, and its noise is divided by it); the deflected fit without the gain is pulled
    toward the tip (+x), where the taxels are pressed deeper."""
    theta, k = np.deg2rad(21.0), 0.68
    force = k * theta / ((L_MM - 8.0) * 1e-3 * np.cos(np.deg2rad(A0_DEG) - theta))
    offsets = np.linspace(-6.0, 6.0, 13)
    prom, base, truth = tilted_palm_maps(offsets, theta)

    def estimate(params):
        xy, ok = _palm_estimates(jnp.asarray(prom, jnp.float32), jnp.asarray(base, jnp.float32),
                                 None, jnp.float32(force), jnp.float32(k), params=params)
        assert np.asarray(ok).all()
        return np.asarray(xy[:, 0]) - truth[:, 0]

    both = estimate(sig.SignalParams(tactile_method="fit"))
    no_gain = estimate(sig.SignalParams(tactile_method="fit", tactile_gain_normalise=False))
    assert np.abs(both[np.abs(offsets) <= 5.0]).max() <= 1.0, both
    assert np.abs(both).max() <= 1.7, both
    assert abs(both.mean()) <= 0.3
    assert no_gain.mean() >= 1.0  # toward the tip


def swept_palm_series(offsets_mm, theta, depth_mm, seed, tilt=True, noise=0.005):
    """Frames of the analytical palm (``tilted_palm_maps``) swept along +y at 30 mm/s past
    the nodule, 20 Hz, +-2 s around the frame (index 40) where the array's centre passes
    the nodule's y; ``tilt=False``: every taxel indented alike.

    Returns:
        (prominences (n, 81, 7), baselines (n, 81, 7), shift (81, 2) mm, truth (n, 2) mm).
    """
    rng = np.random.default_rng(seed)
    x, s = _palm_points(theta)
    taxels = np.stack([x, PALM_POS[:, 1]], 1)
    dy = 30.0 * np.arange(-40, 41) / 20.0
    shift = np.stack([np.zeros_like(dy), dy], 1)
    delta = 4.6 - s * np.sin(np.deg2rad(A0_DEG) - theta) if tilt else np.full(7, 2.0)
    truth = np.stack([x[0] + offsets_mm, rng.uniform(-2.0, 2.0, len(offsets_mm))], 1)
    pts = taxels[None, None] + shift[None, :, None]
    r = np.linalg.norm(pts - truth[:, None, None], axis=-1)
    base = 0.1 * delta
    prom = base * 1.5 * (1.0 + (r / depth_mm) ** 2) ** -2.5
    prom = prom + noise * rng.standard_normal(prom.shape)
    return prom, base + noise * rng.standard_normal(prom.shape), shift, truth


@pytest.mark.parametrize("depth_mm, tilt", [(8.0, True), (10.0, True), (9.0, False)])
def test_sweep_fit_is_unbiased_on_an_analytical_swept_palm(depth_mm, tilt):
    """Offsets of -12 .. 12 mm from the deflected array's centre (twice the ring's
    radius): the bump fitted to the frames within 0.5 s of the peak learns the profile's
    tail from the taxels' time courses: within 0.5 mm out to 8 mm, 1 mm out to 10 mm,
    1.7 mm at 12 mm on the -x side (where the palm barely touches and its taxels' relative
    rises are noisiest); the map fit at the peak, whose Gaussian must guess the tail, is
    off by 1.4 to 4.6 mm out there."""
    theta, k = np.deg2rad(21.0), 0.68
    force = k * theta / ((L_MM - 8.0) * 1e-3 * np.cos(np.deg2rad(A0_DEG) - theta))
    offsets = np.linspace(-12.0, 12.0, 25)
    prom, base, shift, truth = swept_palm_series(offsets, theta, depth_mm, int(depth_mm),
                                                 tilt=tilt)

    def estimate(params):
        xy, ok = _palm_estimates(jnp.asarray(prom, jnp.float32), jnp.asarray(base, jnp.float32),
                                 jnp.asarray(shift, jnp.float32), jnp.float32(force),
                                 jnp.float32(k), params=params)
        assert np.asarray(ok).all()
        return np.asarray(xy) - truth

    err = estimate(sig.SignalParams())
    err_map = estimate(sig.SignalParams(tactile_method="fit"))
    inner = np.abs(offsets) <= 8.0
    assert np.abs(err[:, 0]).max() <= 1.8, err[:, 0]
    assert np.abs(err[np.abs(offsets) <= 10.0, 0]).max() <= 1.0, err[:, 0]
    assert np.abs(err[inner, 0]).max() <= 0.5, err[:, 0]
    assert np.abs(err[:, 1]).max() <= 0.75
    assert np.abs(err_map[~inner, 0]).mean() >= 2.0 * np.abs(err[~inner, 0]).mean()


def _sweep_residuals(th, y, pts):
    """fit_sweep_bump's residuals in float64 (weights 1): model minus series, priors."""
    d2 = ((pts - th[:2]) ** 2).sum(-1)
    q = np.exp(th[4])
    model = np.exp(th[2] - q * np.log1p(0.5 * d2 * np.exp(-2 * th[3]) / q))
    return np.r_[(model - y).ravel(), 0.1 * (th[3] - np.log(4.5)), 0.1 * (th[4] - np.log(2.0))]


_sweep_fit_60 = jax.jit(functools.partial(fit_sweep_bump, n_steps=60))


def test_sweep_fit_minimises_its_objective_like_scipy():
    rng = np.random.default_rng(4)
    dy = 1.5 * np.arange(-10, 11)
    shift = np.stack([np.zeros_like(dy), dy], 1)
    pts = POS[None] + shift[:, None]
    for _ in range(3):
        c = rng.uniform(-8.0, 8.0, 2)
        r2 = ((pts - c) ** 2).sum(-1)
        y = 0.6 * (1 + r2 / 50.0) ** -1.5 + 0.005 * rng.standard_normal(r2.shape)
        fit = _sweep_fit_60(jnp.asarray(y, jnp.float32), jnp.ones(y.shape, bool),
                            jnp.asarray(POS, jnp.float32), jnp.asarray(shift, jnp.float32),
                            jnp.asarray(c + 1.0, jnp.float32))
        ref = least_squares(_sweep_residuals, np.r_[c + 1.0, 0.0, np.log(4.5), np.log(2.0)],
                            xtol=1e-12, ftol=1e-12, args=(y / y.max(), pts))
        assert bool(fit.ok)
        np.testing.assert_allclose(np.asarray(fit.position_mm), ref.x[:2], atol=0.05)
        np.testing.assert_allclose(float(fit.width_mm), np.exp(ref.x[3]), rtol=0.02)


def test_ill_posed_sweeps_and_no_stiffness_keep_the_map_fit():
    pos = jnp.asarray(POS, jnp.float32)
    shift = jnp.zeros((5, 2), jnp.float32)
    start = jnp.asarray([1.0, -2.0], jnp.float32)
    for name, series in {"zero": np.zeros((5, 7)), "nan": np.full((5, 7), np.nan),
                         "one taxel": np.where(np.arange(7) == 2, 0.3, 0.0)[None] * np.ones(
                             (5, 1))}.items():
        fit = jax.jit(fit_sweep_bump)(jnp.asarray(series, jnp.float32),
                                      jnp.ones((5, 7), bool), pos, shift, start)
        assert not bool(fit.ok), name
        np.testing.assert_allclose(np.asarray(fit.position_mm), [1.0, -2.0], err_msg=name)
    # through tactile_position: a sweep with no usable frame gives the map fit's answer
    good = 0.5 * np.exp(-0.5 * ((POS - [2.0, 1.0]) ** 2).sum(1) / 4.5**2)
    m = jnp.asarray(good, jnp.float32)
    norm, _ = normalised_map(m, jnp.ones(7, bool))
    series = TactileSeries(jnp.ones((5, 7)), jnp.ones((5, 7)), jnp.zeros((5, 7), bool), shift)
    params = sig.SignalParams(tactile_gain_normalise=False)
    xy, ok = tactile_position(m, norm, jnp.ones(7, bool), pos, params, series=series)
    ref = fit_bump(m, jnp.ones(7, bool), pos)
    assert bool(ok)
    np.testing.assert_allclose(np.asarray(xy), np.asarray(ref.position_mm), atol=1e-5)
    # without the stiffness (no deflection known): the map fit without the corrections,
    # though a baseline and usable frames are given
    series = series._replace(usable=jnp.ones((5, 7), bool))
    base = jnp.asarray(0.1 + 0.05 * np.arange(7), jnp.float32)
    xy, ok = tactile_position(m, norm, jnp.ones(7, bool), pos, sig.SignalParams(),
                              baseline=base, series=series)
    assert bool(ok)
    np.testing.assert_allclose(np.asarray(xy), np.asarray(ref.position_mm), atol=1e-5)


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
    err, err_cen = np.abs(batch.x_n), np.abs(old.x_n)
    assert batch.tactile_fit_ok.all()
    # measured: centroid worst 6.6 mm, mean 3.5; the sweep fit's worst 2.3, mean 1.9 (what
    # is left is the palm's lift under the nodule and the bed's hardening: docs/tactile.md)
    assert err_cen.max() >= 5.0
    assert err.max() <= 3.0
    assert err.max() <= 0.5 * err_cen.max()
    assert err.mean() <= 0.6 * err_cen.mean()
    # the shipped model's calibrated bias curve (fitted on its own simulated campaign:
    # other surfaces and sweeps) takes the shift-dependent bias out: measured worst 0.38 mm,
    # mean 0.25
    from models import load_default
    from models.position import position_fit_of

    c = position_fit_of(load_default("start")).tactile_correction()
    fixed = sig.process_batch(recs, sig.SignalParams(tactile_x_correction=c))
    assert np.abs(fixed.x_n).max() <= 1.5 and np.abs(fixed.x_n).mean() <= 0.4 * err.mean()
    np.testing.assert_array_equal(fixed.y_n, batch.y_n)


def test_lateral_y_from_the_tactile_fit_beats_the_force_peak_on_a_rough_surface():
    """The surface's relief moves a lateral sweep's force peak along y; the tactile fit's
    centre much less (measured over 96 random nodules: y RMSE 0.57 mm at the peak, 0.14 mm
    from the tactile fit)."""
    from jaxpalp.sim import (
        ecoflex_phantom,
        lateral_protocol,
        random_surface,
        simulate_sweep,
        vlm_probe,
    )

    rng = np.random.default_rng(7)
    surface = random_surface(jax.random.PRNGKey(11))
    probe, protocol = vlm_probe(0.68), lateral_protocol()
    recs, truth = [], []
    for i in range(10):
        x, y, d = rng.uniform(-30, 30), rng.uniform(-30, 30), rng.uniform(3.0, 7.0)
        ph = ecoflex_phantom(surface=surface, nodule_depth_mm=[d], nodule_x_mm=[x],
                             nodule_y_mm=[y])
        shift = rng.uniform(0.0, 20.0)
        recs.append(simulate_sweep(jax.random.PRNGKey(100 + i), ph, probe, protocol,
                                   (x + shift, y - 60.0 + rng.uniform(-10, 10))))
        truth.append(y)
    tac = sig.process_batch(recs)
    peak = sig.process_batch(recs, sig.SignalParams(lateral_y="peak"))
    np.testing.assert_array_equal(peak.y_n, peak.probe_y)
    np.testing.assert_array_equal(tac.x_n, peak.x_n)
    rmse_t = float(np.sqrt(np.mean((np.asarray(tac.y_n) - truth) ** 2)))
    rmse_p = float(np.sqrt(np.mean((np.asarray(peak.y_n) - truth) ** 2)))
    # these 10: 0.12 mm against 0.47 mm
    assert rmse_t <= 0.3 and rmse_t <= 0.6 * rmse_p, (rmse_t, rmse_p)
    with pytest.raises(ValueError, match="params.lateral_y: expected one of"):
        sig.process(recs[0], sig.SignalParams(lateral_y="centroid"))
