"""The lateral tactile x corrected by a calibrated bias curve.

The tactile estimate of a lateral sweep (the sub-taxel offset u of the nodule from the
probe's x, :func:`jaxpalp.signal.localise.tactile_position`) is biased by what the fit
cannot see (the palm's lift under the nodule, the bed's strain hardening; docs/tactile.md),
by an amount that depends mostly on where under the palm the nodule lies (on the
simulator's sweeps it grows from below -0.5 mm with the nodule at the tip edge to about
+2 mm 20 mm behind it, and varies much less at each place: benchmarks/tactile_bias.py).
A campaign with known nodule positions calibrates it
(``fitting.position.fit_campaign_position``: the mean error at each of the campaign's
lateral shifts, at the shift's mean u); the pipeline then subtracts the error curve,
linear in u between the knots and constant beyond, from x_n
(``SignalParams.tactile_x_correction``). Runs inside jit (``jnp.interp``).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

__all__ = ["check_tactile_correction", "corrected_offset", "tactile_correction"]


def tactile_correction(u_mm, error_mm) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The ``SignalParams.tactile_x_correction`` of knots ``u_mm`` (the tactile offset,
    mm) and the mean x error there (mm), sorted by u; validated
    (:func:`check_tactile_correction`)."""
    u = np.asarray(u_mm, np.float64).ravel()
    e = np.asarray(error_mm, np.float64).ravel()
    if u.shape != e.shape:
        raise ValueError(f"tactile_x_correction: expected as many errors as knots, got "
                         f"{e.size} and {u.size}")
    order = np.argsort(u)
    out = (tuple(float(v) for v in u[order]), tuple(float(v) for v in e[order]))
    check_tactile_correction(out)
    return out


def check_tactile_correction(c) -> None:
    """Refuse a malformed correction: ``()`` (none) or ``(knots, errors)`` of equal
    length >= 2, finite, the knots strictly increasing (``ValueError`` naming it)."""
    if c == () or c is None:
        return
    try:
        u, e = (np.asarray(v, np.float64) for v in c)
    except (TypeError, ValueError):
        raise ValueError(f"params.tactile_x_correction: expected (knots, errors), got "
                         f"{c!r}") from None
    if u.ndim != 1 or u.shape != e.shape or u.size < 2:
        raise ValueError(f"params.tactile_x_correction: expected two sequences of equal "
                         f"length >= 2, got shapes {u.shape} and {e.shape}")
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(e))):
        raise ValueError("params.tactile_x_correction: expected finite knots and errors")
    if not np.all(np.diff(u) > 0):
        raise ValueError(f"params.tactile_x_correction: expected strictly increasing knots, "
                         f"got {u.tolist()}")


def corrected_offset(offset: Float[Array, ""], c) -> Float[Array, ""]:
    """The tactile offset ``offset`` (mm) less the correction's error at it (unchanged
    without a correction, ``c == ()``)."""
    if not c:
        return offset
    u = jnp.asarray(c[0], offset.dtype)
    e = jnp.asarray(c[1], offset.dtype)
    return offset - jnp.interp(offset, u, e)
