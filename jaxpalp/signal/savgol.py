"""Savitzky–Golay smoothing in JAX, equal to ``scipy.signal.savgol_filter(mode="interp")``.

The paper filters the 10 kHz normal force with a Savitzky–Golay filter before taking its
maximum in the sweeping period (Fig. 4, Algorithm 1 line 11). The coefficients come from
``scipy.signal.savgol_coeffs`` (computed once per (window, order), on the host); only the
filtering runs in JAX, so it can sit inside a jitted, vmapped pipeline.

Mode "interp", as scipy defines it: samples at least ``window // 2`` from both ends are the
central least-squares polynomial value (a correlation with the central coefficients); the
first and last ``window // 2`` samples are the values, at their positions, of the order-
``polyorder`` polynomial fitted to the first / last ``window`` samples. Both are linear in
the data, so the edges are two small matrix products.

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
    """Centre coefficients and the two edge-fit matrices, float64, cached.

    Returns:
        (centre, left, right): centre shape (window,), applied as a dot product with
        each window; left shape (window // 2, window) maps the first window to the first
        window // 2 outputs; right the same for the last window and outputs.
    """
    from scipy.signal import savgol_coeffs

    _check_window(window_length, polyorder)
    half = window_length // 2
    centre = savgol_coeffs(window_length, polyorder, use="dot")
    left = np.array([savgol_coeffs(window_length, polyorder, pos=k, use="dot")
                     for k in range(half)]).reshape(half, window_length)
    right = np.array([savgol_coeffs(window_length, polyorder, pos=k, use="dot")
                      for k in range(window_length - half, window_length)]
                     ).reshape(half, window_length)
    for a in (centre, left, right):
        a.flags.writeable = False
    return centre, left, right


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
    centre, left, right = savgol_matrices(window_length, polyorder)
    half = window_length // 2
    dtype = y.dtype
    c = jnp.asarray(centre, dtype)
    use_fft = method == "fft" or (method == "auto" and window_length > 64)

    def one(v):
        if use_fft:
            inner = jax.scipy.signal.fftconvolve(v, c[::-1], mode="valid")
        else:
            inner = jnp.correlate(v, c, mode="valid", precision=jax.lax.Precision.HIGHEST)
        lo = jnp.matmul(jnp.asarray(left, dtype), v[:window_length],
                        precision=jax.lax.Precision.HIGHEST)
        hi = jnp.matmul(jnp.asarray(right, dtype), v[n - window_length:],
                        precision=jax.lax.Precision.HIGHEST)
        return jnp.concatenate([lo, inner, hi]) if half else inner

    flat = y.reshape((-1, n))
    return jax.vmap(one)(flat).reshape(y.shape)
