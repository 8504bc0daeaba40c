"""Savitzky–Golay and ALS in JAX against scipy.signal.savgol_filter and pybaselines asls."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from pybaselines.whittaker import asls
from scipy.signal import savgol_filter as scipy_savgol

from jaxpalp.signal import asls_baseline, savgol_filter, solve_pentadiagonal_spd
from jaxpalp.signal.als import second_difference_penalty


def _rel(a, b):
    return float(np.max(np.abs(np.asarray(a) - b)) / np.max(np.abs(b)))


def _peaky(rng, n):
    """Random walk drift + random Gaussian peaks + noise."""
    t = np.linspace(0.0, 1.0, n)
    y = 2.0 + np.cumsum(rng.standard_normal(n)) / np.sqrt(n) + 0.05 * rng.standard_normal(n)
    for _ in range(3):
        y += rng.uniform(0.2, 1.0) * np.exp(-0.5 * ((t - rng.uniform(0.1, 0.9)) / 0.02) ** 2)
    return y


@pytest.mark.parametrize("window, order, n", [(5, 2, 50), (31, 4, 1000), (1501, 3, 40_000),
                                              (1, 0, 10), (7, 6, 7)])
@pytest.mark.parametrize("method", ["direct", "fft"])
def test_savgol_matches_scipy_interp_mode_float64(window, order, n, method):
    rng = np.random.default_rng(window + n)
    y = _peaky(rng, n)
    ref = scipy_savgol(y, window, order, mode="interp")
    with jax.enable_x64(True):
        out = savgol_filter(jnp.asarray(y, jnp.float64), window, order, method=method)
        assert out.dtype == jnp.float64
    # 1e-6 relative to max |ref| asked; measured <= 1e-8 (scipy's own polyfit edge error).
    assert _rel(out, ref) < 1e-6


def test_savgol_float32_and_batched():
    rng = np.random.default_rng(1)
    y = np.stack([_peaky(rng, 40_000) for _ in range(3)])
    ref = scipy_savgol(y, 1501, 3, mode="interp", axis=-1)
    out = savgol_filter(jnp.asarray(y, jnp.float32), 1501, 3)
    assert out.dtype == jnp.float32 and out.shape == y.shape
    assert _rel(out, ref) < 2e-6  # float32: measured ~3e-7


@pytest.mark.parametrize("window, order, match", [
    (4, 2, r"savgol window_length: expected an odd positive int"),
    (5, 5, r"savgol polyorder: expected an int in \[0, window_length=5\)"),
    (101, 3, r"savgol y: expected at least window_length=101 samples, got 50"),
])
def test_savgol_bad_arguments(window, order, match):
    with pytest.raises(ValueError, match=match):
        savgol_filter(jnp.zeros(50), window, order)


def test_pentadiagonal_solver_matches_dense_solve():
    rng = np.random.default_rng(2)
    n = 40
    main, sub1, sub2 = second_difference_penalty(n)
    w = rng.uniform(0.01, 1.0, n)
    lam = 7.0
    a = np.diag(w + lam * main) + np.diag(lam * sub1[1:], -1) + np.diag(lam * sub1[1:], 1) \
        + np.diag(lam * sub2[2:], -2) + np.diag(lam * sub2[2:], 2)
    d = np.diff(np.eye(n), 2, axis=0)
    np.testing.assert_allclose(a, np.diag(w) + lam * d.T @ d, atol=1e-12)
    b = rng.standard_normal(n)
    with jax.enable_x64(True):
        x = solve_pentadiagonal_spd(*(jnp.asarray(v) for v in (w + lam * main, lam * sub1,
                                                               lam * sub2, b)))
    np.testing.assert_allclose(x, np.linalg.solve(a, b), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("n, lam, p, n_iter", [(400, 1e7, 0.01, 5), (400, 100.0, 0.01, 5),
                                                (4000, 1e5, 0.05, 3), (40_000, 1e7, 0.01, 5),
                                                (50, 1e3, 0.2, 0)])
@pytest.mark.parametrize("method", ["ldl", "qr"])
def test_asls_matches_pybaselines_float64(n, lam, p, n_iter, method):
    if method == "qr" and n == 40_000:
        pytest.skip("qr at 40k in float64 duplicates the ldl case; kept fast")
    rng = np.random.default_rng(n + n_iter)
    y = _peaky(rng, n)
    # tol=0: pybaselines never stops early, so max_iter=n_iter means n_iter reweightings
    ref, params = asls(y, lam=lam, p=p, max_iter=n_iter, tol=0.0)
    assert len(params["tol_history"]) == n_iter + 1
    with jax.enable_x64(True):
        z, _ = asls_baseline(jnp.asarray(y), lam, p, n_iter, method=method)
    # (weights are not compared: pybaselines returns those recomputed from its final
    # baseline, asls_baseline those of its last solve)
    assert _rel(z, ref) < 1e-6  # measured <= 5e-8


def test_asls_float32_qr_close_to_float64_reference():
    rng = np.random.default_rng(3)
    y = _peaky(rng, 400)
    ref, _ = asls(y, lam=1e7, p=0.01, max_iter=5, tol=0.0)
    z, _ = asls_baseline(jnp.asarray(y, jnp.float32), 1e7, 0.01, 5)  # auto: qr in float32
    assert _rel(z, ref) < 1e-4  # measured ~1e-5; LDL^T in float32 is off by > 10 %


def test_asls_mask_equals_fitting_the_window_alone():
    rng = np.random.default_rng(4)
    y = _peaky(rng, 600)
    lo, hi = 150, 480
    ref, _ = asls(y[lo:hi], lam=1e5, p=0.01, max_iter=5, tol=0.0)
    mask = np.zeros(600, bool)
    mask[lo:hi] = True
    with jax.enable_x64(True):
        z, _ = asls_baseline(jnp.asarray(y), 1e5, 0.01, 5, mask=jnp.asarray(mask))
    assert _rel(np.asarray(z)[lo:hi], ref) < 1e-6


def test_asls_vmaps_over_signals():
    rng = np.random.default_rng(5)
    ys = np.stack([_peaky(rng, 300) for _ in range(4)])
    with jax.enable_x64(True):
        zs = jax.vmap(lambda v: asls_baseline(v, 1e6, 0.01, 5)[0])(jnp.asarray(ys))
    for y, z in zip(ys, zs, strict=True):
        assert _rel(z, asls(y, lam=1e6, p=0.01, max_iter=5, tol=0.0)[0]) < 1e-6


def test_asls_bad_arguments():
    with pytest.raises(ValueError, match=r"ALS y: expected at least 3 samples, got 2"):
        asls_baseline(jnp.zeros(2))
    with pytest.raises(ValueError, match=r"ALS method: expected 'auto', 'ldl' or 'qr'"):
        asls_baseline(jnp.zeros(10), method="dense")
