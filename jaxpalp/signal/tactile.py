"""Tactile localisation of the nodule across the sweep (paper Fig. 7, Algorithm 1 l. 21).

Steps, all on fixed shapes:

1. per-taxel baseline correction: each taxel's 20 Hz series minus its own ALS baseline
   over the sweeping period (the same fit as the force, its lambda rescaled to the tactile
   rate so that both baselines have the same time scale) - Fig. 7A;
2. the prominence map at the force-peak instant, linearly interpolated between the two
   tactile frames around it;
3. the normalised map, clipped at 0 and divided by its maximum (Fig. 7B); saturated taxels
   (a reading within ``saturation_margin`` of full scale during the sweep) are set to 0, so
   they take no part in the localisation;
4. sub-taxel interpolation: the thresholded centroid
       (x_c, y_c) = sum_i w_i p_i / sum_i w_i,   w_i = max(m_i - tau, 0),
   of the taxel positions p_i (probe frame, mm) weighted by the normalised map m above a
   threshold tau (default 0.5). Only taxels near the maximum count, so a far taxel's noise
   does not drag the estimate; the estimate moves continuously between taxels as the
   pressure shifts from one to the next. It cannot leave the convex hull of the taxels
   that respond.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .als import asls_baseline


def baseline_corrected(
    frames: Float[Array, "n_frames n_taxel"],
    window: Bool[Array, " n_frames"],
    lam: float,
    p: float,
    n_iter: int,
) -> Float[Array, "n_frames n_taxel"]:
    """Each taxel minus its ALS baseline fitted within ``window`` (Fig. 7A)."""
    def one(v):
        return v - asls_baseline(v, lam, p, n_iter, mask=window)[0]

    return jax.vmap(one, in_axes=1, out_axes=1)(frames)


def prominence_map(
    t_frames: Float[Array, " n_frames"],
    corrected: Float[Array, "n_frames n_taxel"],
    t_peak: Float[Array, ""],
) -> Float[Array, " n_taxel"]:
    """Baseline-corrected pressures at ``t_peak`` (s), interpolated between frames."""
    return jax.vmap(lambda v: jnp.interp(t_peak, t_frames, v), in_axes=1)(corrected)


def normalised_map(
    pmap: Float[Array, " n_taxel"], usable: Bool[Array, " n_taxel"]
) -> tuple[Float[Array, " n_taxel"], Bool[Array, ""]]:
    """Clip at 0, zero unusable taxels, divide by the maximum (Fig. 7B).

    Returns:
        (normalised map in [0, 1], whether any usable taxel had a positive prominence).
    """
    m = jnp.where(usable, jnp.maximum(pmap, 0.0), 0.0)
    top = jnp.max(m)
    ok = top > 0
    return jnp.where(ok, m / jnp.where(ok, top, 1.0), 0.0), ok


def subtaxel_position(
    m: Float[Array, " n_taxel"],
    positions_mm: Float[Array, "n_taxel 2"],
    threshold: float = 0.5,
) -> Float[Array, " 2"]:
    """Thresholded centroid of the taxel positions (mm, probe frame) under map m."""
    w = jnp.maximum(m - threshold, 0.0)
    total = jnp.sum(w)
    safe = jnp.where(total > 0, total, 1.0)
    centroid = jnp.sum(w[:, None] * positions_mm, axis=0) / safe
    return jnp.where(total > 0, centroid, positions_mm[jnp.argmax(m)])
