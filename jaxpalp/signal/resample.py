"""Gap filling, decimation and interpolation on fixed shapes (jit- and vmap-able)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float


def fill_nans(t: Float[Array, " n"], v: Float[Array, " n"]) -> tuple[Float[Array, " n"],
                                                                   Bool[Array, ""]]:
    """Linearly interpolate NaN samples of v(t) from their finite neighbours.

    Leading / trailing NaNs take the nearest finite value. Shapes stay fixed: the previous
    and next finite sample of each index come from cumulative max / min scans.

    Args:
        t: strictly increasing sample times (s), shape (n,).
        v: values, shape (n,), at least one finite.

    Returns:
        (filled values, whether any sample was NaN).
    """
    n = v.shape[-1]
    idx = jnp.arange(n)
    ok = ~jnp.isnan(v)
    prev = jax.lax.cummax(jnp.where(ok, idx, -1))
    nxt = jax.lax.cummin(jnp.where(ok, idx, n), reverse=True)
    has_prev, has_next = prev >= 0, nxt < n
    prev_c, next_c = jnp.clip(prev, 0, n - 1), jnp.clip(nxt, 0, n - 1)
    vp, vn = jnp.nan_to_num(v[prev_c]), jnp.nan_to_num(v[next_c])
    tp, tn = t[prev_c], t[next_c]
    frac = jnp.where(tn > tp, (t - tp) / jnp.where(tn > tp, tn - tp, 1.0), 0.0)
    both = vp + frac * (vn - vp)
    filled = jnp.where(has_prev & has_next, both, jnp.where(has_prev, vp, vn))
    return jnp.where(ok, v, filled), jnp.any(~ok)


def block_mean(v: Float[Array, "... n"], factor: int) -> Float[Array, "... m"]:
    """Decimate by averaging consecutive blocks of ``factor`` samples (a boxcar).

    The last ``n % factor`` samples are dropped; m = n // factor.
    """
    n = v.shape[-1]
    m = n // factor
    if m < 3:
        raise ValueError(
            f"decimation factor: expected at least 3 blocks of {factor} samples, got {n} samples"
        )
    return v[..., : m * factor].reshape(v.shape[:-1] + (m, factor)).mean(axis=-1)
