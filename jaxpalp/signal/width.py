"""The width of a sweep's force peak: what a sweep tells about depth beyond its prominence.

A deeper nodule presses through more tissue: its peak along the line is lower and wider.
The width at half the prominence carries most of the depth information the prominence
lacks (docs/evaluation.md, "What more of each sweep tells"), and a site's uneven surface
moves it far less than the prominence.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float


def peak_width(above: Float[Array, " n"], window: Bool[Array, " n"]) -> Float[Array, ""]:
    """Full width at half height of the largest sample of ``above`` in ``window``, in
    samples, the crossings interpolated linearly (``scipy.signal.peak_widths`` with
    ``rel_height=0.5``, the prominence taken as the peak's height above zero and the
    window's ends as its bases; jittable).

    Where ``above`` stays over half height up to an end of the window, that end bounds
    the width. A window of no sample gives 0.
    """
    n = above.shape[0]
    idx = jnp.arange(n)
    k = jnp.argmax(jnp.where(window, above, -jnp.inf))
    lo = jnp.argmax(window)
    hi = n - 1 - jnp.argmax(window[::-1])
    h = 0.5 * above[k]
    below = window & (above <= h)

    def crossing(i, j):  # position of the half-height crossing between samples i and j
        di = above[j] - above[i]
        frac = jnp.where((above[i] < h) & (di != 0), (h - above[i]) / jnp.where(
            di != 0, di, 1.0), 0.0)
        return i + frac * (j - i)

    i_l = jnp.max(jnp.where(below & (idx <= k), idx, lo))
    i_r = jnp.min(jnp.where(below & (idx >= k), idx, hi))
    left = crossing(i_l, jnp.minimum(i_l + 1, n - 1))
    right = crossing(i_r, jnp.maximum(i_r - 1, 0))
    return jnp.where(jnp.any(window), right - left, 0.0).astype(above.dtype)

