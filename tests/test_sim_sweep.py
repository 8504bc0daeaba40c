"""The simulator's parts against independent references, its physics, and bad inputs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import quad
from scipy.interpolate import RegularGridInterpolator

from jaxpalp.recording import SweepRecording
from jaxpalp.sim import (
    Phantom,
    ecoflex_phantom,
    flat_surface,
    lateral_protocol,
    longitudinal_protocol,
    random_surface,
    simulate_sweep,
    vlm_probe,
)
from jaxpalp.sim.campaign import _batched
from jaxpalp.sim.contact import WINKLER_FACTOR, contact_force, ogden_hardening
from jaxpalp.sim.phantom import layer_thickness_mm, surface_height_mm
from jaxpalp.sim.sweep import _simulate_jit

# Short protocols keep compile and run time small; shared with test_sim_campaign.
LONG = longitudinal_protocol(length_mm=48.0, approach_s=0.1, hold_s=0.1)
LAT = lateral_protocol(length_mm=48.0, approach_s=0.1, hold_s=0.1)


def batch_phantom(depths, present, surface=None):
    base = ecoflex_phantom(surface=surface, nodule_depth_mm=[4.0], nodule_x_mm=[0.0],
                           nodule_y_mm=[0.0])
    n = len(depths)
    return base._replace(
        nodule_depth_mm=jnp.asarray(np.asarray(depths)[:, None], jnp.float32),
        nodule_x_mm=jnp.zeros((n, 1)), nodule_y_mm=jnp.zeros((n, 1)),
        nodule_radius_mm=jnp.full((n, 1), 8.0),
        nodule_present=jnp.asarray(np.asarray(present)[:, None], jnp.float32),
    )


def sweep_prominence(raw, protocol):
    """Clean-force peak in P3 above the mean of the P3 ends (N), numpy."""
    f = np.asarray(raw.clean_force_n)
    n3 = int(round(protocol.t_sweep_start_s * 1e4))
    p3 = f[:, n3:n3 + protocol.n_sweep]
    ends = 0.5 * (p3[:, 1000:2000].mean(1) + p3[:, -2000:-1000].mean(1))
    return p3.max(1) - ends


def _pressure(surf, zj, alpha, inv_h, e_eff, g, length):
    """Winkler pressure (N/mm^2) at palmar distance s, the numpy reference."""

    def p(s):
        d = max(surf - zj + (length - s) * np.sin(alpha), 0.0)
        return e_eff * inv_h * d * (1.0 + g * (d * inv_h) ** 2)

    return p


def test_contact_force_matches_quadrature():
    rng = np.random.default_rng(0)
    probe = vlm_probe(0.7)
    phantom = ecoflex_phantom()
    edges = LAT.segment_edges_mm
    g = float(ogden_hardening(phantom.ogden_alpha))
    e_eff = WINKLER_FACTOR * 3e-3 * float(phantom.shear_modulus_kpa)
    L, w = 60.0, 20.0
    for _ in range(5):
        theta = rng.uniform(0.0, 0.45)
        zj = rng.uniform(15.0, 33.0)
        surf = rng.normal(0.0, 0.3, len(edges) - 1)
        inv_h = 1.0 / rng.uniform(3.0, 25.0, len(edges) - 1)
        f, m, _, _ = contact_force(jnp.float32(theta), jnp.float32(zj), jnp.asarray(surf),
                                   jnp.asarray(inv_h), probe, phantom, edges)
        alpha = np.deg2rad(32.0) - theta
        f_ref = m_ref = 0.0
        for k in range(len(edges) - 1):
            p = _pressure(surf[k], zj, alpha, inv_h[k], e_eff, g, L)
            f_ref += w * quad(p, edges[k], edges[k + 1], limit=200)[0]
            m_ref += w * quad(lambda s, p=p, alpha=alpha: p(s) * (L - s) * np.cos(alpha),
                              edges[k], edges[k + 1], limit=200)[0]
        # float32 closed form against float64 quadrature: 1e-3 relative.
        np.testing.assert_allclose(float(f), f_ref, rtol=1e-3, atol=1e-5)
        np.testing.assert_allclose(float(m), m_ref, rtol=1e-3, atol=1e-3)


def test_ogden_hardening_matches_ogden_at_the_match_strain():
    for alpha in (2.0, 4.32, 6.0):
        mu, eps = 1.0, 0.3
        lam = 1.0 - eps
        ogden = (2 * mu / alpha) * (lam ** (-alpha / 2 - 1) - lam ** (alpha - 1))
        poly = 3 * mu * eps * (1 + float(ogden_hardening(alpha)) * eps**2)
        np.testing.assert_allclose(poly, ogden, rtol=1e-5)


def test_surface_interpolation_matches_scipy():
    surf = random_surface(jax.random.PRNGKey(3), size_mm=(100.0, 80.0),
                          origin_mm=(-50.0, -40.0), spacing_mm=2.0, rms_mm=0.3)
    h = np.asarray(surf.height_mm)
    np.testing.assert_allclose(np.sqrt(np.mean(h**2)), 0.3, rtol=1e-4)
    xs = -50.0 + 2.0 * np.arange(h.shape[1])
    ys = -40.0 + 2.0 * np.arange(h.shape[0])
    ref = RegularGridInterpolator((ys, xs), h)
    rng = np.random.default_rng(1)
    x = rng.uniform(-49, 49, 200)
    y = rng.uniform(-39, 39, 200)
    got = np.asarray(surface_height_mm(surf, jnp.asarray(x), jnp.asarray(y)))
    np.testing.assert_allclose(got, ref(np.stack([y, x], 1)), atol=1e-5)


def test_layer_thickness_over_and_away_from_a_nodule():
    ph = ecoflex_phantom(nodule_depth_mm=[3.0], nodule_x_mm=[10.0], nodule_y_mm=[-5.0])
    assert float(layer_thickness_mm(ph, 10.0, -5.0)) == pytest.approx(3.0, abs=1e-3)
    assert float(layer_thickness_mm(ph, 90.0, 50.0)) == pytest.approx(25.0, abs=1e-3)
    empty = ph._replace(nodule_present=jnp.zeros(1))
    assert float(layer_thickness_mm(empty, 10.0, -5.0)) == pytest.approx(25.0, abs=1e-6)
    # Thickness grows monotonically away from the nodule.
    r = np.linspace(0, 30, 31)
    h = np.asarray(layer_thickness_mm(ph, 10.0 + r, -5.0 + 0 * r))
    assert np.all(np.diff(h) >= -1e-5)


@pytest.fixture(scope="module")
def longitudinal_batch():
    """Ten longitudinal sweeps (2 stiffnesses x 4 depths and none), stacked. They run one
    by one through the unbatched ``_simulate_jit``, the program ``simulate_sweep`` and the
    stick-slip test use too: the file compiles the longitudinal simulator once."""
    depths = [2.0, 4.0, 6.0, 8.0, 5.0, 2.0, 4.0, 6.0, 8.0, 5.0]
    present = [1, 1, 1, 1, 0] * 2
    stiffness = [0.68] * 5 + [0.87] * 5
    keys = jax.random.split(jax.random.PRNGKey(0), len(depths))
    start = jnp.asarray([24.0, 0.0])
    raws = []
    for key, d, p, k in zip(keys, depths, present, stiffness, strict=True):
        ph = ecoflex_phantom(nodule_depth_mm=[d], nodule_x_mm=[0.0], nodule_y_mm=[0.0],
                             nodule_present=[p])
        raws.append(_simulate_jit(key, ph, vlm_probe(k), LONG, start))
    return jax.tree.map(lambda *a: np.stack(a), *raws)


def test_longitudinal_prominence_falls_with_depth(longitudinal_batch):
    prom = sweep_prominence(longitudinal_batch, LONG).reshape(2, 5)
    for row in prom:  # per stiffness: 2 > 4 > 6 > 8 mm > no nodule
        assert np.all(np.diff(row[:4]) < 0), row
        assert row[4] < 0.2 * row[3], row
    # Magnitudes: a fraction of a newton of baseline and of prominence.
    f = np.asarray(longitudinal_batch.clean_force_n)
    n3 = int(round(LONG.t_sweep_start_s * 1e4))
    assert 0.05 < np.median(f[:, n3:n3 + 1000]) < 1.0
    assert np.all(np.isfinite(np.asarray(longitudinal_batch.force_n)))


def test_stick_slip_oscillation_grows_over_the_nodule(longitudinal_batch):
    # High-pass (remove a 20 ms moving average) and compare the ripple over the nodule
    # with the ripple far from it, for the 2 mm nodule.
    f = np.asarray(longitudinal_batch.clean_force_n[0], np.float64)
    n3 = int(round(LONG.t_sweep_start_s * 1e4))
    p3 = f[n3:n3 + LONG.n_sweep]
    smooth = np.convolve(p3, np.ones(200) / 200, mode="same")
    ripple = p3 - smooth
    mid = LONG.n_sweep // 2
    over = ripple[mid - 1500: mid + 1500].std()
    away = ripple[1000:4000].std()
    assert over > away > 0


def test_lateral_nodule_separable_and_tactile_peaks_over_it():
    depths = [2.0, 8.0, 5.0, 2.0]
    present = [1, 1, 0, 1]
    shift = np.asarray([0.0, 0.0, 0.0, 10.0])
    ph = batch_phantom(depths, present)
    pr = vlm_probe(0.68)._replace(stiffness=jnp.full((4,), 0.68))
    start = jnp.asarray(np.stack([shift, np.full(4, -24.0)], 1), jnp.float32)
    raw = _batched(jax.random.split(jax.random.PRNGKey(1), 4), ph, pr, LAT, start)
    prom = sweep_prominence(raw, LAT)
    assert prom[0] > prom[1] > 3 * prom[2], prom
    assert prom[3] > prom[0], prom  # closer to the joint: larger prominence
    f = np.asarray(raw.clean_force_n)
    n3 = int(round(LAT.t_sweep_start_s * 1e4))
    assert 1.0 < np.median(f[:, n3:n3 + 1000]) < 10.0  # a few N of lateral baseline
    # Tactile: at the frame nearest the force peak, the taxel nearest the nodule's x
    # (tip at x = shift + deflection) reads the most, for the 2 mm nodule at shift 0.
    tac = np.asarray(raw.tactile[0])
    t_tac = LAT.tactile_time()
    t_peak = (n3 + np.argmax(f[0, n3:n3 + LAT.n_sweep])) / 1e4
    frame = np.argmin(np.abs(t_tac - t_peak))
    quiet = tac[np.argmin(np.abs(t_tac - LAT.t_sweep_start_s - 0.1))]
    assert np.argmax(tac[frame] - quiet) == np.argmax(tac[frame])
    assert tac[frame].max() > quiet.max()


def test_simulate_sweep_returns_a_valid_recording():
    ph = ecoflex_phantom(surface=flat_surface(), nodule_depth_mm=[4.0], nodule_x_mm=[0.0],
                         nodule_y_mm=[0.0])
    rec = simulate_sweep(jax.random.PRNGKey(2), ph, vlm_probe(0.76), LONG, (24.0, 0.0))
    assert isinstance(rec, SweepRecording)
    assert rec.direction == "longitudinal"
    assert rec.force.shape == (LONG.n_force,)
    assert rec.tactile.shape == (len(LONG.tactile_time()), 7)
    np.testing.assert_allclose(float(rec.stiffness), 0.76, rtol=1e-6)
    np.testing.assert_allclose(np.diff(rec.force_time).mean(), 1e-4, rtol=1e-6)
    # Same key, same sweep; another key, another noise draw.
    rec2 = simulate_sweep(jax.random.PRNGKey(2), ph, vlm_probe(0.76), LONG, (24.0, 0.0))
    np.testing.assert_array_equal(rec.force, rec2.force)
    rec3 = simulate_sweep(jax.random.PRNGKey(3), ph, vlm_probe(0.76), LONG, (24.0, 0.0))
    assert not np.array_equal(rec.force, rec3.force)
    # The range ends survive float32 (0.65 is 0.64999998 in float32).
    low = simulate_sweep(jax.random.PRNGKey(2), ph, vlm_probe(0.65), LONG, (24.0, 0.0))
    assert float(low.stiffness) == pytest.approx(0.65)


def test_bad_inputs_name_the_field():
    with pytest.raises(ValueError, match="Protocol.direction"):
        longitudinal_protocol(direction="diagonal")
    with pytest.raises(ValueError, match="Protocol.speed_mm_s"):
        lateral_protocol(speed_mm_s=-1.0)
    with pytest.raises(ValueError, match="Protocol.decimation"):
        lateral_protocol(decimation=3)
    with pytest.raises(ValueError, match=r"Probe.stiffness: expected a stiffness in \[0.65"):
        vlm_probe(1.2)
    with pytest.raises(ValueError, match="Probe.taxel_positions_mm"):
        vlm_probe(0.7, taxel_positions_mm=[[5.0, 0.0]])
    with pytest.raises(ValueError, match="Phantom.nodule_depth_mm"):
        ecoflex_phantom(nodule_depth_mm=[12.0], nodule_x_mm=[0.0], nodule_y_mm=[0.0])
    with pytest.raises(ValueError, match="Phantom.shear_modulus_kpa"):
        ecoflex_phantom(shear_modulus_kpa=float("nan"))
    with pytest.raises(ValueError, match="Phantom.energy_factor"):
        ecoflex_phantom(energy_factor=1.5)
    with pytest.raises(ValueError, match="start_mm"):
        simulate_sweep(jax.random.PRNGKey(0), ecoflex_phantom(), vlm_probe(), LONG,
                       (float("nan"), 0.0))
    assert isinstance(ecoflex_phantom(), Phantom)


def test_strong_stick_slip_stays_finite_and_larger():
    # A film with a large static-kinetic gap on a lightly damped joint: the Stribeck
    # slope then drives a stronger stick-slip. The bristle state is integrated exactly
    # over each step, so the sweep stays finite where an explicit step diverged (NaN).
    start = (24.0, 0.0)
    key = jax.random.PRNGKey(4)
    ph = ecoflex_phantom(surface=flat_surface(), nodule_depth_mm=[4.0], nodule_x_mm=[0.0],
                         nodule_y_mm=[0.0])
    sticky = ecoflex_phantom(surface=flat_surface(), nodule_depth_mm=[4.0],
                             nodule_x_mm=[0.0], nodule_y_mm=[0.0], friction_kinetic_ratio=0.3)
    light = vlm_probe(0.76, damping_nms_per_rad=2e-4)

    def ripple(raw):
        f = np.asarray(raw.clean_force_n, np.float64)
        n3 = int(round(LONG.t_sweep_start_s * 1e4))
        p3 = f[n3:n3 + LONG.n_sweep]
        return (p3 - np.convolve(p3, np.ones(200) / 200, mode="same"))[1000:-1000].std()

    base = _simulate_jit(key, ph, vlm_probe(0.76), LONG, jnp.asarray(start))
    strong = _simulate_jit(key, sticky, light, LONG, jnp.asarray(start))
    assert np.all(np.isfinite(np.asarray(strong.force_n)))
    assert ripple(strong) > 3 * ripple(base)


def test_zero_indentation_detected_where_the_protocol_says():
    """zero_along_mm moves the zero detection along the sweep: the detected joint height
    follows the surface height there (numpy bilinear reference, no detection noise)."""
    from jaxpalp.sim import longitudinal_protocol, random_surface, vlm_probe
    from jaxpalp.sim.phantom import ecoflex_phantom
    from jaxpalp.sim.sweep import _place_probe

    surf = random_surface(jax.random.key(3), rms_mm=0.5)
    ph = ecoflex_phantom(surface=surf)
    probe = vlm_probe(0.8)
    start = jnp.asarray([40.0, -7.0])
    h = {}
    for along in (0.0, 60.0):
        proto = longitudinal_protocol(zero_along_mm=along, zero_error_mm=0.0,
                                      start_jitter_mm=0.0)
        place = _place_probe(jax.random.key(0), jax.random.key(1), ph, probe, proto, start)
        x = 40.0 + proto.sweep_sign * along
        h[along] = float(place.z_zero) - float(surface_height_mm(surf, x, -7.0))
    assert h[0.0] == pytest.approx(h[60.0], abs=1e-4)  # the same offset above the surface
    with pytest.raises(ValueError, match="zero_along_mm"):
        longitudinal_protocol(zero_along_mm=-1.0)
    with pytest.raises(ValueError, match="zero_along_mm"):
        longitudinal_protocol(zero_along_mm=500.0)
