"""Every peak along a sweep line, with its position: the signal pipeline of a survey.

A single-region palpation takes one number from a sweep, its force peak prominence
(:func:`jaxpalp.signal.process`). A survey sweep crosses an area: its trace has a peak
wherever it passed over or beside a nodule and the no-nodule background elsewhere. The
same pipeline (Savitzky–Golay smoothing of the 10 kHz force, the sweeping period P3 with
its guards, block means to 100 Hz, the ALS baseline over P3) gives the **line profile**:
the force above the baseline at each decimated sample and the probe's position along the
sweep axis there (:func:`line_profile`). From it:

* :func:`find_peaks` returns every local maximum of the profile whose topographic
  prominence (scipy's ``peak_prominences``: height above the higher of the two lowest
  points between it and a higher sample, or the window's end, on either side) reaches
  ``min_prominence_n``, with its position (mm along the axis, refined by a parabola
  through the three samples) and its height above the baseline (N: the paper's
  prominence F, peak minus ALS baseline);
* :func:`window_observation` gives, for any points of the line, the highest profile
  value within +-``half_window_mm`` of each and where it lies: the observation a survey
  cell takes from the sweep (a peak if one is near it, the background otherwise).

Everything is jitted and vmap-able on arrays (``*_arrays``); :func:`line_profile` takes a
validated ``SweepRecording`` as :func:`jaxpalp.signal.process` does.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from ..recording import SweepRecording
from .als import asls_baseline
from .params import SignalParams, _check_params
from .process import _DEFAULT_PARAMS
from .resample import block_mean
from .savgol import savgol_filter
from .segment import sweep_period

#: Peaks whose topographic prominence is below this (N) are ripple, not peaks.
MIN_PEAK_PROMINENCE_N = 0.02
#: The most peaks :func:`find_peaks` returns (the highest first).
MAX_PEAKS = 8


class LineProfile(NamedTuple):
    """The force above the ALS baseline along a sweep line (decimated rate, 100 Hz).

    Attributes:
        s_mm: (m,) probe position along the sweep axis at each sample (y lateral, x
            longitudinal) (mm).
        residual_n: (m,) smoothed force minus its ALS baseline (N).
        valid: (m,) True within the sweeping period after its guards.
    """

    s_mm: Float[Array, "... m"]
    residual_n: Float[Array, "... m"]
    valid: Bool[Array, "... m"]


class Peaks(NamedTuple):
    """The peaks of a line profile, the highest first, padded to ``MAX_PEAKS``.

    Attributes:
        position_mm: (k,) position along the sweep axis (mm).
        height_n: (k,) force above the ALS baseline at the peak (N): the paper's F.
        prominence_n: (k,) topographic prominence (N), scipy's definition.
        valid: (k,) True for a real peak, False for padding.
    """

    position_mm: Float[Array, "... k"]
    height_n: Float[Array, "... k"]
    prominence_n: Float[Array, "... k"]
    valid: Bool[Array, "... k"]


class WindowObservation(NamedTuple):
    """What a sweep says at points of its line.

    Attributes:
        f_n: (c,) the highest profile value within the window, clipped at 0 N.
        delta_mm: (c,) its position minus the point's (mm, along the sweep axis).
        covered: (c,) True where the whole window lies within the valid profile.
    """

    f_n: Float[Array, " c"]
    delta_mm: Float[Array, " c"]
    covered: Bool[Array, " c"]


@functools.partial(jax.jit, static_argnames=("direction", "params", "force_rate_hz"))
def line_profile_arrays(
    force_time: Float[Array, " n_force"],
    force: Float[Array, " n_force"],
    position_time: Float[Array, " n_pos"],
    x: Float[Array, " n_pos"],
    y: Float[Array, " n_pos"],
    speed_mm_per_s: Float[Array, ""],
    *,
    direction: str,
    params: SignalParams = _DEFAULT_PARAMS,
    force_rate_hz: float = 10_000.0,
) -> LineProfile:
    """The jitted core of :func:`line_profile` on NaN-free arrays (times near 0 s).

    The same steps and constants as :func:`jaxpalp.signal.process_arrays`: Savitzky–Golay
    on the 10 kHz force, P3 from the position stream less its guards, block means by
    ``params.als_decimation``, the ALS baseline fitted within P3.
    """
    dtype = force.dtype
    ft, pt = force_time.astype(dtype), position_time.astype(dtype)
    axis_pos = y if direction == "lateral" else x
    t0, t1, _ = sweep_period(pt, axis_pos, speed_mm_per_s, params.motion_fraction)
    w0, w1 = t0 + params.guard_start_s, t1 - params.guard_end_s
    fs = savgol_filter(force, params.savgol_window, params.savgol_order)
    q = params.als_decimation
    fd, td = block_mean(fs, q), block_mean(ft, q)
    valid = (td >= w0) & (td <= w1)
    base, _ = asls_baseline(fd, params.als_lam, params.als_p, params.als_n_iter, mask=valid)
    s = jnp.interp(td, pt, axis_pos)
    return LineProfile(s_mm=s, residual_n=jnp.where(valid, fd - base, 0.0), valid=valid)


def line_profile(recording: SweepRecording, params: SignalParams | None = None) -> LineProfile:
    """The line profile of one sweep recording (numpy arrays).

    Raises:
        ValueError: naming the field, for a recording with missing samples (interpolate
            them first) or a parameter out of range.
    """
    if not isinstance(recording, SweepRecording):
        raise ValueError(f"recording: expected a SweepRecording, got "
                         f"{type(recording).__name__}")
    params = SignalParams() if params is None else params
    _check_params(params, int(np.shape(recording.force)[-1]))
    for name in ("force", "x", "y"):
        if np.isnan(np.asarray(getattr(recording, name))).any():
            raise ValueError(f"recording.{name}: expected no missing samples (NaN) in a "
                             "survey sweep")
    t_ref = np.asarray(recording.force_time)[..., :1]
    dtype = jnp.zeros(()).dtype
    prof = line_profile_arrays(
        jnp.asarray(np.asarray(recording.force_time) - t_ref, dtype),
        jnp.asarray(recording.force, dtype),
        jnp.asarray(np.asarray(recording.position_time) - t_ref, dtype),
        jnp.asarray(recording.x, dtype), jnp.asarray(recording.y, dtype),
        jnp.asarray(recording.commanded_speed_mm_per_s, dtype),
        direction=recording.direction, params=params,
        force_rate_hz=recording.force_rate_hz)
    return jax.tree.map(np.asarray, prof)


def _nearest_stop(stop: Bool[Array, "k m"], idx: Array, side: str) -> Array:
    """Index of the nearest True of each row strictly left (or right) of ``idx``."""
    m = stop.shape[-1]
    j = jnp.arange(m)
    if side == "left":
        return jnp.max(jnp.where(stop & (j < idx[:, None]), j, -1), axis=-1)
    return jnp.min(jnp.where(stop & (j > idx[:, None]), j, m), axis=-1)


@functools.partial(jax.jit, static_argnames=("max_peaks",))
def find_peaks_arrays(
    s_mm: Float[Array, " m"],
    residual_n: Float[Array, " m"],
    valid: Bool[Array, " m"],
    min_prominence_n: float | Float[Array, ""] = MIN_PEAK_PROMINENCE_N,
    max_peaks: int = MAX_PEAKS,
) -> Peaks:
    """Peaks of a profile (the jitted core of :func:`find_peaks`).

    A peak is a valid sample higher than its left neighbour and not lower than its right
    one, both valid (scipy's local maxima for signals without plateaus); its prominence
    is scipy's (``wlen=None``) within the valid run, the run's ends acting as the
    signal's ends.
    """
    x = residual_n
    m = x.shape[-1]
    inner = valid & jnp.roll(valid, 1) & jnp.roll(valid, -1)
    inner = inner.at[0].set(False).at[m - 1].set(False)
    is_peak = inner & (x > jnp.roll(x, 1)) & (x >= jnp.roll(x, -1))
    # Candidates: the max_peaks x 4 highest local maxima, then ranked by prominence.
    n_cand = min(m, 4 * max_peaks)
    score = jnp.where(is_peak, x, -jnp.inf)
    _, cand = jax.lax.top_k(score, n_cand)
    cand_ok = is_peak[cand]
    xc = x[cand]
    stop = (x[None, :] > xc[:, None]) | ~valid[None, :]
    left = _nearest_stop(stop, cand, "left")
    right = _nearest_stop(stop, cand, "right")
    j = jnp.arange(m)[None, :]
    big = jnp.asarray(jnp.inf, x.dtype)
    lmin = jnp.min(jnp.where((j > left[:, None]) & (j <= cand[:, None]), x[None, :], big),
                   axis=-1)
    rmin = jnp.min(jnp.where((j >= cand[:, None]) & (j < right[:, None]), x[None, :], big),
                   axis=-1)
    prom = xc - jnp.maximum(lmin, rmin)
    keep = cand_ok & (prom >= min_prominence_n)
    order = jnp.argsort(jnp.where(keep, -prom, jnp.inf))[:max_peaks]
    idx = cand[order]
    ok = keep[order]
    # Sub-sample position: the vertex of the parabola through the three samples.
    xm, x0, xp = x[jnp.maximum(idx - 1, 0)], x[idx], x[jnp.minimum(idx + 1, m - 1)]
    den = xm - 2.0 * x0 + xp
    frac = jnp.where(den < 0, jnp.clip(0.5 * (xm - xp) / jnp.where(den < 0, den, -1.0),
                                       -0.5, 0.5), 0.0)
    ds = jnp.where(frac >= 0, s_mm[jnp.minimum(idx + 1, m - 1)] - s_mm[idx],
                   s_mm[idx] - s_mm[jnp.maximum(idx - 1, 0)])
    pos = s_mm[idx] + frac * ds
    return Peaks(position_mm=jnp.where(ok, pos, jnp.nan), height_n=jnp.where(ok, x0, 0.0),
                 prominence_n=jnp.where(ok, prom[order], 0.0), valid=ok)


def find_peaks(profile: LineProfile, min_prominence_n: float = MIN_PEAK_PROMINENCE_N,
               max_peaks: int = MAX_PEAKS) -> Peaks:
    """Every peak of a line profile whose prominence reaches ``min_prominence_n`` (N),
    the most prominent first (at most ``max_peaks``).

    Raises:
        ValueError: naming the argument, for a threshold that is not finite and >= 0 or
            ``max_peaks`` < 1.
    """
    if not (np.isfinite(min_prominence_n) and min_prominence_n >= 0):
        raise ValueError(f"min_prominence_n: expected a finite value >= 0 N, got "
                         f"{min_prominence_n}")
    if not (isinstance(max_peaks, int) and max_peaks >= 1):
        raise ValueError(f"max_peaks: expected an int >= 1, got {max_peaks!r}")
    out = find_peaks_arrays(jnp.asarray(profile.s_mm), jnp.asarray(profile.residual_n),
                            jnp.asarray(profile.valid), min_prominence_n, max_peaks)
    return jax.tree.map(np.asarray, out)


@jax.jit
def window_observation(
    profile: LineProfile,
    s_query_mm: Float[Array, " c"],
    half_window_mm: float | Float[Array, ""],
) -> WindowObservation:
    """The highest profile value within +-``half_window_mm`` of each query point.

    Args:
        profile: one sweep's line profile.
        s_query_mm: (c,) points along the sweep axis (mm).
        half_window_mm: the window's half-width (mm).

    Returns:
        A :class:`WindowObservation`; ``covered`` is False where the window reaches past
        the valid profile (the sweep did not see all of it).
    """
    s = profile.s_mm
    d = s[None, :] - s_query_mm[:, None]
    inside = (jnp.abs(d) <= half_window_mm) & profile.valid[None, :]
    vals = jnp.where(inside, profile.residual_n[None, :], -jnp.inf)
    i = jnp.argmax(vals, axis=-1)
    f = jnp.take_along_axis(vals, i[:, None], axis=-1)[:, 0]
    s_valid = jnp.where(profile.valid, s, jnp.nan)
    lo, hi = jnp.nanmin(s_valid), jnp.nanmax(s_valid)
    covered = (s_query_mm - half_window_mm >= lo) & (s_query_mm + half_window_mm <= hi)
    return WindowObservation(f_n=jnp.maximum(jnp.where(jnp.isfinite(f), f, 0.0), 0.0),
                             delta_mm=jnp.where(jnp.isfinite(f), s[i] - s_query_mm, 0.0),
                             covered=covered)
