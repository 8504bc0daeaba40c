"""From one sweep recording to its features: ``process(recording) -> SweepFeatures``.

Algorithm 1, lines 11-13 and 21, and paper Figs. 4, 5, 7:

1. isolated missing samples (NaN) are interpolated linearly in each stream (flagged);
2. the normal force (10 kHz) is smoothed by Savitzky–Golay (window 1501, cubic);
3. the sweeping period P3 comes from the velocity along the sweep axis (50 Hz position),
   and guard intervals cut off its acceleration ramps and the force drop at its start;
4. the smoothed force is decimated to 100 Hz by block means, and its ALS baseline is
   fitted within P3 (lambda 1e7, p = 0.01, 5 reweightings: constant, as in the paper);
5. the peak is the maximum of the smoothed 10 kHz force within P3; its instant t_peak is
   refined by a quadratic fit over +-0.1 s around it (the ripple left on a flat peak top
   moves the bare argmax by tens of ms, i.e. ~1 mm); prominence = peak force - baseline
   at t_peak (linear interpolation of the 100 Hz baseline), clipped at 0 N: a smoothed
   maximum below the baseline means there is no peak, and the likelihoods' support is
   F >= 0;
6. the probe (x, y) at the peak instant (interpolated at 50 Hz); lateral sweeps: x_n is
   the probe x plus the tactile sub-taxel offset (Fig. 7B) and y_n, by default, the probe y
   plus the tactile fit's offset along the sweep (the paper's probe y at the force peak
   with ``SignalParams.lateral_y="peak"``: the surface's relief moves the force peak
   along the sweep several times as far as the tactile centre, docs/tactile.md);
   longitudinal sweeps: x_n and y_n are the probe position at the peak. The sub-taxel
   offset is, by default, the centre of one radial bump fitted to the taxels' frames
   around the peak (the thresholded centroid is pulled toward the array's centre), on the
   prominences divided by each taxel's baseline and at the taxel positions of the palm
   deflected by the peak force against the recording's stiffness; the Gaussian fit to the
   map at the peak where that is ill-posed, the centroid where both are
   (``tactile_fit_ok`` says whether a fit was used); ``SignalParams.tactile_method``
   "fit" or "centroid" selects the others (docs/tactile.md).

``process`` pads each stream on the host to the next of 32 lengths per octave
(:func:`padded_length`: at most 1/32 longer), the samples past the recording's end holding
its last value at its last step, so that the compiled pipeline serves every sweep of about
the same duration: a rig's sweeps differ by a few samples, and each new length would
otherwise compile the pipeline again (seconds, against milliseconds per sweep). The padding
lies past the sweeping period and its guards, where no feature reads it.

``process`` validates on the host what jit cannot raise: a sweep with no motion along its
axis or a sweeping period too short is a ``ValueError`` naming the field. Timestamps are
shifted to start at 0 (on the host, float64) before the float32 computation, so epoch
clocks lose no resolution; ``t_peak`` and the period bounds are returned on the
recording's clock.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from ..recording import SweepRecording, stack_recordings
from .als import asls_baseline
from .localise import tactile_position
from .params import SignalParams, _check_params
from .resample import block_mean, fill_nans
from .savgol import savgol_filter
from .segment import sweep_period
from .tactile import baseline_corrected, normalised_map, prominence_map
from .tactile_correction import corrected_offset
from .tactile_fit import TactileSeries
from .width import peak_width


class SweepFeatures(NamedTuple):
    """What one sweep tells the controller (leading batch axes when batched).

    Attributes:
        prominence: force peak prominence F (N): peak minus ALS baseline at the peak,
            clipped at 0 N.
        t_peak: peak instant (s, on the recording's clock).
        x_n: nodule x estimate (mm).
        y_n: nodule y estimate (mm).
        peak_force: smoothed force at the peak (N).
        baseline_at_peak: ALS baseline at the peak (N).
        probe_x: probe x at the peak (mm).
        probe_y: probe y at the peak (mm).
        sweep_start: start of the detected P3 (s), before the guard.
        sweep_end: end of the detected P3 (s), before the guard.
        travel_mm: travel along the sweep axis within P3 (mm).
        tactile_map: baseline-corrected taxel pressures at the peak, shape (n_taxel,).
        tactile_map_normalised: the normalised map (Fig. 7B), shape (n_taxel,).
        saturated: taxels saturated during the sweep, shape (n_taxel,).
        nan_interpolated: whether missing samples were interpolated.
        n_saturated: number of saturated taxels.
        tactile_used: whether x_n includes a tactile offset (lateral, usable taxels).
        tactile_fit_ok: whether the tactile offset comes from the bump fit; False where
            the fit fell back to the centroid (ill-posed map), where
            ``params.tactile_method`` is "centroid", or where no tactile offset is used.
        peak_at_edge: whether the peak lies within edge_margin_s of the search window.
        peak_width_mm: the peak's full width at half its prominence, along the sweep (mm):
            :func:`peak_width` of the smoothed force above the ALS baseline.
    """

    prominence: Float[Array, "..."]
    t_peak: Float[Array, "..."]
    x_n: Float[Array, "..."]
    y_n: Float[Array, "..."]
    peak_force: Float[Array, "..."]
    baseline_at_peak: Float[Array, "..."]
    probe_x: Float[Array, "..."]
    probe_y: Float[Array, "..."]
    sweep_start: Float[Array, "..."]
    sweep_end: Float[Array, "..."]
    travel_mm: Float[Array, "..."]
    tactile_map: Float[Array, "... n_taxel"]
    tactile_map_normalised: Float[Array, "... n_taxel"]
    saturated: Bool[Array, "... n_taxel"]
    nan_interpolated: Bool[Array, "..."]
    n_saturated: Int[Array, "..."]
    tactile_used: Bool[Array, "..."]
    peak_at_edge: Bool[Array, "..."]
    tactile_fit_ok: Bool[Array, "..."]
    peak_width_mm: Float[Array, "..."]


_DEFAULT_PARAMS = SignalParams()


@functools.partial(jax.jit, static_argnames=("direction", "params", "force_rate_hz",
                                             "tactile_rate_hz", "nan_free"))
def process_arrays(
    force_time: Float[Array, " n_force"],
    force: Float[Array, " n_force"],
    position_time: Float[Array, " n_pos"],
    x: Float[Array, " n_pos"],
    y: Float[Array, " n_pos"],
    speed_mm_per_s: Float[Array, ""],
    tactile_time: Float[Array, " n_frames"] | None = None,
    tactile: Float[Array, "n_frames n_taxel"] | None = None,
    taxel_positions: Float[Array, "n_taxel 2"] | None = None,
    tactile_full_scale: Float[Array, ""] | float = 1.0,
    stiffness: Float[Array, ""] | None = None,
    *,
    direction: str,
    params: SignalParams = _DEFAULT_PARAMS,
    force_rate_hz: float = 10_000.0,
    tactile_rate_hz: float = 20.0,
    nan_free: bool = False,
) -> SweepFeatures:
    """The jitted, vmap-able core of :func:`process` on validated arrays.

    Times (s) should start near 0 (``process`` shifts them). No errors are raised here:
    check ``travel_mm`` and the period bounds, as :func:`process` does.

    ``nan_free=True`` (static) promises that no sample is NaN and skips the gap filling:
    at 10 kHz its gathers cost about as much as the rest of the pipeline on a CPU.
    ``process`` checks on the host and sets it; a NaN under the promise propagates.

    ``stiffness`` (Nm/rad) is the sweep's joint stiffness, for the tactile fit's deflection
    correction (``SignalParams.tactile_deflection``); without it the tactile offset is the
    Gaussian map fit without the corrections (see
    :func:`jaxpalp.signal.localise.tactile_position`).
    """
    dtype = force.dtype
    ft, pt = force_time.astype(dtype), position_time.astype(dtype)
    fill = (lambda t, v: (v, jnp.asarray(False))) if nan_free else fill_nans
    f, nan_f = fill(ft, force)
    xs, nan_x = fill(pt, x)
    ys, nan_y = fill(pt, y)
    axis_pos = ys if direction == "lateral" else xs
    t0, t1, travel = sweep_period(pt, axis_pos, speed_mm_per_s, params.motion_fraction)
    w0, w1 = t0 + params.guard_start_s, t1 - params.guard_end_s

    fs = savgol_filter(f, params.savgol_window, params.savgol_order)
    in_win = (ft >= w0) & (ft <= w1)
    i_peak = jnp.argmax(jnp.where(in_win, fs, -jnp.inf))
    peak = fs[i_peak]

    q = params.als_decimation
    fd, td = block_mean(fs, q), block_mean(ft, q)
    als_rate = force_rate_hz / q
    t_peak = _peak_vertex(td, fd, ft[i_peak], w0, w1, int(round(params.peak_fit_s * als_rate)))
    base, _ = asls_baseline(fd, params.als_lam, params.als_p, params.als_n_iter,
                            mask=(td >= w0) & (td <= w1))
    base_at_peak = jnp.interp(t_peak, td, base)
    px, py = jnp.interp(t_peak, pt, xs), jnp.interp(t_peak, pt, ys)
    at_edge = (t_peak - w0 < params.edge_margin_s) | (w1 - t_peak < params.edge_margin_s)

    nan_any = nan_f | nan_x | nan_y
    if tactile is None:
        empty = jnp.zeros((0,), dtype)
        tmap = norm = empty
        sat = jnp.zeros((0,), bool)
        used = fit_ok = jnp.asarray(False)
        offset = jnp.zeros((2,), dtype)
    else:
        tt = tactile_time.astype(dtype)
        cols = jax.vmap(lambda v: fill(tt, v), in_axes=1, out_axes=(1, 0))(tactile)
        frames, nan_t = cols
        nan_any = nan_any | jnp.any(nan_t)
        t_win = (tt >= w0) & (tt <= w1)
        full = jnp.asarray(tactile_full_scale, dtype)
        sat = jnp.any(t_win[:, None] & (frames >= full * (1.0 - params.saturation_margin)),
                      axis=0)
        lam_t = params.als_lam * (tactile_rate_hz / als_rate) ** 4
        corrected = baseline_corrected(frames, t_win, lam_t, params.als_p, params.als_n_iter)
        tmap = prominence_map(tt, corrected, t_peak)
        norm, ok = normalised_map(tmap, ~sat)
        used = ok & (direction == "lateral")
        base_at = prominence_map(tt, frames, t_peak) - tmap
        near = t_win & (jnp.abs(tt - t_peak) <= params.tactile_sweep_half_s)
        shift = jnp.stack([jnp.interp(tt, pt, xs) - px, jnp.interp(tt, pt, ys) - py], axis=1)
        series = TactileSeries(
            corrected=corrected, baseline=frames - corrected,
            usable=near[:, None] & (frames < full * (1.0 - params.saturation_margin)),
            shift_mm=shift)
        xy, fit_ok = tactile_position(tmap, norm, ~sat, taxel_positions.astype(dtype), params,
                                      baseline=base_at, full_scale=full, force_n=peak,
                                      stiffness=stiffness, series=series)
        xy = xy.at[0].set(corrected_offset(xy[0], params.tactile_x_correction))
        offset = jnp.where(used, xy, 0.0)
        fit_ok = fit_ok & used

    x_n = px + (offset[0] if direction == "lateral" else 0.0)
    return SweepFeatures(
        prominence=jnp.maximum(peak - base_at_peak, 0.0),
        t_peak=t_peak,
        x_n=x_n,
        y_n=py + (offset[1] if direction == "lateral" and params.lateral_y == "tactile"
                  else 0.0),
        peak_force=peak,
        baseline_at_peak=base_at_peak,
        probe_x=px,
        probe_y=py,
        sweep_start=t0,
        sweep_end=t1,
        travel_mm=travel,
        tactile_map=tmap,
        tactile_map_normalised=norm,
        saturated=sat,
        nan_interpolated=nan_any,
        n_saturated=jnp.sum(sat).astype(jnp.int32),
        tactile_used=used,
        peak_at_edge=at_edge,
        tactile_fit_ok=fit_ok,
        peak_width_mm=peak_width(fd - base, (td >= w0) & (td <= w1))
        * (td[1] - td[0]) * jnp.asarray(speed_mm_per_s, dtype),
    )


def _peak_vertex(td, fd, t_max, w0, w1, half: int):
    """Vertex (s) of a least-squares quadratic through fd(td) within +-half samples of t_max.

    The maximum of a flat peak top moves with the residual ripple; the vertex of a fit over
    +-peak_fit_s (0.1 s, about half the peak's standard deviation at 30 mm/s) averages it
    out. Falls back to t_max when the fit is not concave; stays within [w0, w1] and the fit.
    """
    if half < 1:
        return t_max
    n = td.shape[0]
    k = jnp.clip(jnp.searchsorted(td, t_max), half, n - 1 - half)
    tk = jax.lax.dynamic_slice(td, (k - half,), (2 * half + 1,))
    fk = jax.lax.dynamic_slice(fd, (k - half,), (2 * half + 1,))
    u = tk - td[k]
    scale = jnp.maximum(jnp.max(jnp.abs(u)), 1e-6)
    v = u / scale
    basis = jnp.stack([jnp.ones_like(v), v, v * v], axis=1)
    c = jnp.linalg.solve(basis.T @ basis, basis.T @ (fk - jnp.mean(fk)))
    concave = c[2] < 0
    vertex = td[k] + scale * jnp.clip(-c[1] / jnp.where(concave, 2 * c[2], -1.0), -1.0, 1.0)
    return jnp.clip(jnp.where(concave, vertex, t_max), w0, w1)


#: :func:`padded_length` rounds a stream's length up to one of this many lengths per octave
#: (a power of two).
PAD_LENGTHS_PER_OCTAVE = 32


def padded_length(n: int) -> int:
    """The length ``process`` pads a stream of ``n`` samples to: ``n`` rounded up to a
    multiple of 2^floor(log2 n) / :data:`PAD_LENGTHS_PER_OCTAVE` (that many lengths per
    octave; fewer than n / PAD_LENGTHS_PER_OCTAVE samples more), ``n`` itself below two
    octaves' worth (2 x PAD_LENGTHS_PER_OCTAVE samples)."""
    n = int(n)
    if n < 2 * PAD_LENGTHS_PER_OCTAVE:
        return n
    step = 1 << (n.bit_length() - PAD_LENGTHS_PER_OCTAVE.bit_length())
    return -(-n // step) * step


def _pad_stream(times, *values, axis: int = -1):
    """Times and values of one stream padded along ``axis`` (the sample axis of the values;
    times: their last axis) to :func:`padded_length`: times continue at the last step,
    values hold their last sample."""
    n = times.shape[-1]
    extra = padded_length(n) - n
    if extra == 0:  # (always so below 2 x PAD_LENGTHS_PER_OCTAVE samples)
        return (times, *values)
    step = times[..., -1:] - times[..., -2:-1]
    tail = times[..., -1:] + step * np.arange(1, extra + 1, dtype=times.dtype)
    out = [np.concatenate([times, tail], axis=-1)]
    for v in values:
        ax = axis % v.ndim
        width = [(0, 0)] * v.ndim
        width[ax] = (0, extra)
        out.append(np.pad(v, width, mode="edge"))
    return tuple(out)


def _inputs(rec: SweepRecording, dtype, pad: bool = True) -> tuple[tuple, np.ndarray]:
    """Arrays for process_arrays with each sweep's clock shifted to its first force time,
    each stream padded to :func:`padded_length` (unless ``pad`` is False)."""
    t_ref = np.asarray(rec.force_time)[..., :1]
    args = [np.asarray(rec.force_time) - t_ref, np.asarray(rec.force, dtype),
            np.asarray(rec.position_time) - t_ref, np.asarray(rec.x, dtype),
            np.asarray(rec.y, dtype), np.asarray(rec.commanded_speed_mm_per_s, dtype)]
    if rec.tactile is None:
        args += [None, None, None]
    else:
        args += [np.asarray(rec.tactile_time) - t_ref, np.asarray(rec.tactile, dtype),
                 np.asarray(rec.taxel_positions, dtype)]
    args.append(np.full(np.shape(rec.stiffness), rec.tactile_full_scale, dtype))
    args.append(np.asarray(rec.stiffness, dtype))
    args[0], args[2] = args[0].astype(dtype), args[2].astype(dtype)
    if args[6] is not None:
        args[6] = args[6].astype(dtype)
    if pad:
        args[0], args[1] = _pad_stream(args[0], args[1])
        args[2], args[3], args[4] = _pad_stream(args[2], args[3], args[4])
        if args[6] is not None:
            args[6], args[7] = _pad_stream(args[6], args[7], axis=-2)
    return tuple(args), t_ref[..., 0]


def _finish(rec: SweepRecording, feats: SweepFeatures, t_ref: np.ndarray,
            params: SignalParams, batched: bool) -> SweepFeatures:
    feats = jax.tree_util.tree_map(np.asarray, feats)
    axis = "y" if rec.direction == "lateral" else "x"
    travel = np.atleast_1d(feats.travel_mm)
    length = np.atleast_1d(feats.sweep_end - feats.sweep_start) - params.guard_start_s \
        - params.guard_end_s
    for i in range(travel.shape[0]):
        where = f"recordings[{i}]." if batched else ""
        if travel[i] < params.min_travel_mm:
            raise ValueError(
                f"{where}{axis}: expected the probe to move along {axis} during a "
                f"{rec.direction} sweep (>= {params.min_travel_mm} mm at >= "
                f"{params.motion_fraction:.0%} of the commanded speed), moved "
                f"{travel[i]:.3g} mm (no motion)"
            )
        if length[i] < params.min_sweep_s:
            raise ValueError(
                f"{where}position_time: expected a sweeping period of at least "
                f"{params.min_sweep_s} s after the guards, found {max(length[i], 0.0):.3g} s "
                f"(sweep too short)"
            )
    t_ref = t_ref.astype(np.float64)
    return feats._replace(
        t_peak=feats.t_peak.astype(np.float64) + t_ref,
        sweep_start=feats.sweep_start.astype(np.float64) + t_ref,
        sweep_end=feats.sweep_end.astype(np.float64) + t_ref,
    )


def process(recording: SweepRecording, params: SignalParams | None = None) -> SweepFeatures:
    """Features of one sweep (Algorithm 1 lines 11-13, 21).

    Args:
        recording: a validated single recording (:meth:`SweepRecording.from_arrays`), or a
            stacked batch from :func:`jaxpalp.recording.stack_recordings`.
        params: pipeline constants; ``SignalParams()`` when None.

    Returns:
        SweepFeatures as numpy values (leading batch axis for a stacked batch).

    Raises:
        ValueError: naming the field, for a sweep with no motion along its axis or a
            sweeping period shorter than ``params.min_sweep_s``.
    """
    if not isinstance(recording, SweepRecording):
        raise ValueError(f"recording: expected a SweepRecording, got "
                         f"{type(recording).__name__}")
    params = SignalParams() if params is None else params
    _check_params(params, int(np.shape(recording.force)[-1]))
    dtype = jnp.zeros(()).dtype
    args, t_ref = _inputs(recording, dtype)
    nan_free = not any(np.isnan(a).any() for a in (args[1], args[3], args[4], args[7])
                       if a is not None)
    core = functools.partial(
        process_arrays, direction=recording.direction, params=params,
        force_rate_hz=recording.force_rate_hz, tactile_rate_hz=recording.tactile_rate_hz,
        nan_free=nan_free)
    batched = np.ndim(recording.force) == 2
    if batched:
        core = jax.vmap(core, in_axes=(0,) * 6 + ((0,) * 3 if args[6] is not None
                                                 else (None,) * 3) + (0, 0))
    return _finish(recording, core(*args), t_ref, params, batched)


def process_batch(
    recordings: Sequence[SweepRecording], params: SignalParams | None = None
) -> SweepFeatures:
    """Features of equal-length sweeps at once: stack, then vmap the jitted core.

    Returns:
        SweepFeatures with a leading axis (n_sweeps,).
    """
    return process(stack_recordings(recordings), params)
