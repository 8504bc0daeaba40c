"""Savitzky–Golay smoothing in JAX, equal to ``scipy.signal.savgol_filter(mode="interp")``.

The paper filters the 10 kHz normal force with a Savitzky–Golay filter before taking its
maximum in the sweeping period (Fig. 4, Algorithm 1 line 11). The coefficients come from
``scipy.signal.savgol_coeffs`` (computed once per (window, order), on the host); only the
filtering runs in JAX, so it can sit inside a jitted, vmapped pipeline.

Mode "interp", as scipy defines it: samples at least ``window // 2`` from both ends are the
central least-squares polynomial value (a correlation with the central coefficients); the
first and last ``window // 2`` samples are the values, at their positions, of the order-
``polyorder`` polynomial fitted to the first / last ``window`` samples. Both are linear in
the data: the edges are a least-squares fit (pseudo-inverse of the window's Vandermonde
matrix) and an evaluation, two thin matrix products.

Default for 10 kHz force (:data:`FORCE_WINDOW`, :data:`FORCE_ORDER`): a 1501-sample
(150 ms) cubic. Its -3 dB frequency is about (order + 1) / (3.2 window - 4.6) x Nyquist
(Schafer 2011), ~4 Hz at 10 kHz: it removes sensor noise and the stick–slip oscillation
(near 22 Hz, paper Fig. 8), whose residual would otherwise bias the maximum upwards,
while a nodule peak (standard deviation ~0.2 s at 30 mm/s over a 16 mm nodule) loses
about 1 % of its height (measured on the synthetic sweeps of tests/test_signal_traces.py;
a 1001-sample window halves that loss but lets ~2 % of ripple bias through).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

#: Default window (samples) and polynomial order for the 10 kHz force.
FORCE_WINDOW = 1501
FORCE_ORDER = 3


@functools.lru_cache(maxsize=64)
def savgol_matrices(window_length: int, polyorder: int) -> tuple[np.ndarray, ...]:
    """Centre coefficients and the edge-fit factors, float64, cached.

    Returns:
        (centre, fit, left_eval, right_eval): centre shape (window,), dotted with each
        window (``scipy.signal.savgol_coeffs(..., use="dot")``); fit shape
        (polyorder + 1, window) maps a window to its least-squares polynomial coefficients
        (in u = (i - centre) / half); left_eval / right_eval shape (window // 2,
        polyorder + 1) evaluate that polynomial at the first / last window // 2 positions.
        Factored this way the edge constants are O(window x order), not O(window^2).
    """
    from scipy.signal import savgol_coeffs

    _check_window(window_length, polyorder)
    half = window_length // 2
    centre = savgol_coeffs(window_length, polyorder, use="dot")
    u = (np.arange(window_length) - half) / max(half, 1)
    vander = np.vander(u, polyorder + 1, increasing=True)
    fit = np.linalg.pinv(vander)
    left_eval, right_eval = vander[:half], vander[window_length - half:]
    for a in (centre, fit, left_eval, right_eval):
        a.flags.writeable = False
    return centre, fit, left_eval, right_eval


def _check_window(window_length: int, polyorder: int) -> None:
    if not isinstance(window_length, int | np.integer) or window_length < 1 or \
            window_length % 2 == 0:
        raise ValueError(
            f"savgol window_length: expected an odd positive int (samples), got {window_length}"
        )
    if not isinstance(polyorder, int | np.integer) or not 0 <= polyorder < window_length:
        raise ValueError(
            f"savgol polyorder: expected an int in [0, window_length={window_length}), "
            f"got {polyorder}"
        )


@functools.partial(jax.jit, static_argnames=("window_length", "polyorder", "method"))
def savgol_filter(
    y: Float[Array, " n"],
    window_length: int = FORCE_WINDOW,
    polyorder: int = FORCE_ORDER,
    method: str = "auto",
) -> Float[Array, " n"]:
    """Savitzky–Golay smoothing along the last axis, mode "interp" (scipy's default).

    Args:
        y: signal, shape (..., n) with n >= window_length; leading axes are batched.
        window_length: odd window (samples); the default suits 10 kHz force.
        polyorder: polynomial order, < window_length.
        method: "direct" (XLA correlation), "fft" (FFT convolution, faster for long
            windows) or "auto" (fft when window_length > 64).

    Returns:
        The smoothed signal, same shape and dtype as ``y``.
    """
    n = y.shape[-1]
    if n < window_length:
        raise ValueError(
            f"savgol y: expected at least window_length={window_length} samples, got {n}"
        )
    if method not in ("auto", "direct", "fft"):
        raise ValueError(f"savgol method: expected 'auto', 'direct' or 'fft', got {method!r}")
    centre, fit, left_eval, right_eval = savgol_matrices(window_length, polyorder)
    half = window_length // 2
    dtype = y.dtype
    c = jnp.asarray(centre, dtype)
    use_fft = method == "fft" or (method == "auto" and window_length > 64)

    def one(v):
        if use_fft:
            inner = jax.scipy.signal.fftconvolve(v, c[::-1], mode="valid")
        else:
            inner = jnp.correlate(v, c, mode="valid", precision=jax.lax.Precision.HIGHEST)
        hp = jax.lax.Precision.HIGHEST
        fit_c = jnp.asarray(fit, dtype)
        lo = jnp.matmul(jnp.asarray(left_eval, dtype),
                        jnp.matmul(fit_c, v[:window_length], precision=hp), precision=hp)
        hi = jnp.matmul(jnp.asarray(right_eval, dtype),
                        jnp.matmul(fit_c, v[n - window_length:], precision=hp), precision=hp)
        return jnp.concatenate([lo, inner, hi]) if half else inner

    flat = y.reshape((-1, n))
    return jax.vmap(one)(flat).reshape(y.shape)
