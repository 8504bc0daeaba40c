"""jax.grad of the mean prominence w.r.t. nodule depth, tissue modulus and K: finite, with
the physical sign, and agreeing with a central finite difference of the same function."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpalp.sim import ecoflex_phantom, longitudinal_protocol, simulate_raw, vlm_probe

PROTO = longitudinal_protocol(length_mm=30.0, approach_s=0.1, hold_s=0.1)
N3 = int(round(PROTO.t_sweep_start_s * 1e4))


def smooth_prominence(force):
    """A smooth, jittable prominence (N) of the P3 force: soft-max (temperature 5 mN)
    minus the mean of the first and last 50 ms of P3. Test-only: the campaign uses the
    signal pipeline."""
    p3 = force[N3:N3 + PROTO.n_sweep]
    peak = 0.005 * jax.nn.logsumexp(p3 / 0.005) - 0.005 * jnp.log(p3.size)
    base = 0.5 * (p3[:500].mean() + p3[-500:].mean())
    return peak - base


def mean_prominence(params, keys):
    depth, modulus, stiffness = params
    ph = ecoflex_phantom(nodule_depth_mm=[4.0], nodule_x_mm=[0.0], nodule_y_mm=[0.0])
    ph = ph._replace(nodule_depth_mm=depth[None], shear_modulus_kpa=modulus)
    pr = vlm_probe(0.76).with_stiffness(stiffness)
    start = jnp.asarray([15.0, 0.0])
    proms = jax.vmap(
        lambda k: smooth_prominence(simulate_raw(k, ph, pr, PROTO, start).force_n)
    )(keys)
    return proms.mean()


@pytest.fixture(scope="module")
def value_and_grad():
    keys = jax.random.split(jax.random.PRNGKey(0), 1)
    params = (jnp.float32(4.0), jnp.float32(12.605), jnp.float32(0.76))
    f = jax.jit(jax.value_and_grad(mean_prominence))
    value, grads = f(params, keys)
    return f, params, keys, float(value), [float(g) for g in grads]


def test_grad_is_finite_with_physical_sign(value_and_grad):
    f, params, keys, value, (g_depth, g_modulus, g_k) = value_and_grad
    assert value > 0.05
    assert np.isfinite([g_depth, g_modulus, g_k]).all()
    assert g_depth < 0  # deeper nodule, smaller prominence
    assert g_k > 0  # stiffer joint, larger prominence (paper Fig. 9, 11)
    # Tissue and joint act as springs in series: where the tissue is the softer one, a
    # stiffer tissue gives a larger prominence; at the paper's 12.6 kPa the joint already
    # takes most of the indentation and the prominence is near its maximum in mu.
    soft = (params[0], jnp.float32(4.0), params[2])
    _, g_soft = f(soft, keys)
    assert float(g_soft[1]) > 0
    assert abs(g_modulus) * float(params[1]) < 0.05 * value


def test_grad_agrees_with_finite_differences(value_and_grad):
    f, params, keys, _, grads = value_and_grad
    steps = (0.1, 0.5, 0.02)
    for i, h in enumerate(steps):
        up = list(params)
        dn = list(params)
        up[i] = up[i] + h
        dn[i] = dn[i] - h
        fd = (float(f(tuple(up), keys)[0]) - float(f(tuple(dn), keys)[0])) / (2 * h)
        # float32, a noisy sensor model with fixed keys, the quantiser passed straight
        # through: 20 % (relative) or 5 mN per unit.
        np.testing.assert_allclose(grads[i], fd, rtol=0.2, atol=5e-3)
