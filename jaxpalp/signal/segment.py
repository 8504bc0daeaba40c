"""The sweeping period P3 (paper Fig. 4) from the 50 Hz position stream.

P3 is where the probe moves along the sweep axis (y for lateral, x for longitudinal
sweeps) at its commanded speed. The velocity along the axis is the central difference of
the position (``jnp.gradient``); samples moving at least ``motion_fraction`` of the
commanded speed, in one direction, form runs, and P3 is the longest run. The thresholds at
half speed cut through the acceleration ramps, which the paper neglects; the peak search
and the baseline fit then skip a guard interval after its start (``guard_start_s``: the
ramp and the sudden force drop at the start of P3, paper "Lateral sweep") and before its end
(``guard_end_s``: the deceleration).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float, Int


def _longest_run(moving) -> tuple[Int[Array, ""], Int[Array, ""]]:
    """(first, last) index of the longest run of True; length 0 gives last < first."""
    n = moving.shape[-1]
    idx = jnp.arange(n)
    start = jax.lax.cummax(jnp.where(moving, -1, idx))  # last False index at or before i
    length = jnp.where(moving, idx - start, 0)
    last = jnp.argmax(length)
    return last - length[last] + 1, jnp.where(length[last] > 0, last, last - 1)


def sweep_period(
    t: Float[Array, " n"],
    axis_pos: Float[Array, " n"],
    speed_mm_per_s: Float[Array, ""] | float,
    motion_fraction: float = 0.5,
) -> tuple[Float[Array, ""], Float[Array, ""], Float[Array, ""]]:
    """Start and end time (s) of the sweeping period and the travel (mm) within it.

    Args:
        t: position timestamps (s), shape (n,).
        axis_pos: position along the sweep axis (mm), shape (n,), gaps filled.
        speed_mm_per_s: commanded sweep speed (mm/s).
        motion_fraction: a sample is moving when |velocity| >= this x the commanded speed.

    Returns:
        (t_start, t_end, travel_mm); travel 0 (and t_end <= t_start) when nothing moves.
    """
    v = jnp.gradient(axis_pos, t)
    thr = motion_fraction * speed_mm_per_s
    lo_p, hi_p = _longest_run(v >= thr)
    lo_n, hi_n = _longest_run(v <= -thr)
    use_p = (hi_p - lo_p) >= (hi_n - lo_n)
    lo = jnp.where(use_p, lo_p, lo_n)
    hi = jnp.where(use_p, hi_p, hi_n)
    valid = hi > lo
    lo_c, hi_c = jnp.clip(lo, 0, t.shape[0] - 1), jnp.clip(hi, 0, t.shape[0] - 1)
    travel = jnp.where(valid, jnp.abs(axis_pos[hi_c] - axis_pos[lo_c]), 0.0)
    return t[lo_c], jnp.where(valid, t[hi_c], t[lo_c]), travel
