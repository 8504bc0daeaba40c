"""The last sweep's signal for the page (Figs. 4 / 8 / 10): raw force, Savitzky-Golay
curve, ALS baseline, the sweeping period P3 and the peak.

The curves come from the pieces of :mod:`jaxpalp.signal` with its constants
(:class:`jaxpalp.signal.SignalParams`), composed in the order ``jaxpalp.signal.process``
uses them: gaps filled (``fill_nans``), the force smoothed (``savgol_filter``), P3 from
the position stream (``sweep_period``) less its guard intervals, the smoothed force
decimated by block means (``block_mean``) and its ALS baseline (``asls_baseline``) fitted
within P3. The peak drawn is the one the run log holds (the features the controller was
fed: ``t_peak``, ``peak_force``, ``baseline_at_peak`` where the extractor logged them;
otherwise the maximum of the smoothed force in P3 and the baseline there).

The tactile map at the peak is the logged ``tactile_map`` (baseline-corrected taxel
pressures at the peak) where the extractor logged one, else the raw frame interpolated at
the peak instant (marked ``"raw"``). Times are seconds from the recording's first force
sample.
"""

from __future__ import annotations

import functools
import math

import numpy as np

#: Points per drawn curve at most (the raw 10 kHz force is thinned to this by striding).
MAX_POINTS = 1500


@functools.cache
def _curves_fn(params):
    import jax
    import jax.numpy as jnp

    from jaxpalp.signal import asls_baseline, block_mean, fill_nans, savgol_filter, sweep_period

    @jax.jit
    def curves(ft, force, pt, axis_pos, speed):
        f, _ = fill_nans(ft, force)
        a, _ = fill_nans(pt, axis_pos)
        t0, t1, travel = sweep_period(pt, a, speed, params.motion_fraction)
        w0, w1 = t0 + params.guard_start_s, t1 - params.guard_end_s
        fs = savgol_filter(f, params.savgol_window, params.savgol_order)
        q = params.als_decimation
        fd, td = block_mean(fs, q), block_mean(ft, q)
        base, _ = asls_baseline(fd, params.als_lam, params.als_p, params.als_n_iter,
                                mask=(td >= w0) & (td <= w1))
        in_win = (ft >= w0) & (ft <= w1)
        i_peak = jnp.argmax(jnp.where(in_win, fs, -jnp.inf))
        return fs, td, base, t0, t1, w0, w1, travel, ft[i_peak], fs[i_peak]

    return curves


@functools.cache
def _period_fn(params):
    import jax

    from jaxpalp.signal import fill_nans, sweep_period

    @jax.jit
    def period(pt, axis_pos, speed):
        a, _ = fill_nans(pt, axis_pos)
        return sweep_period(pt, a, speed, params.motion_fraction)

    return period


def _thin(n: int) -> slice:
    return slice(None, None, max(1, math.ceil(n / MAX_POINTS)))


def _f(v) -> float | None:
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def _list(a) -> list:
    return [_f(v) for v in np.asarray(a, np.float64).tolist()]


def signal_curves(rec, features: dict | None = None, params=None) -> dict:
    """The drawn curves of one recording (plain JSON data).

    Args:
        rec: a :class:`jaxpalp.recording.SweepRecording`.
        features: the sweep record's logged features (None: none logged, e.g. an aborted
            sweep's partial recording).
        params: :class:`jaxpalp.signal.SignalParams` (default: the pipeline's).

    Returns:
        {direction, stiffness_nm_per_rad, raw: {t_s, force_n}, smoothed: {t_s, force_n},
        baseline: {t_s, force_n}, p3_s: [t0, t1] (detected), window_s: [w0, w1] (less the
        guards), peak: {t_s, force_n, baseline_n, prominence_n, source}, tactile: {x_mm,
        y_mm, value, kind, probe_x_mm, x_n_mm} or None, note}: ``smoothed`` and
        ``baseline`` are None with a ``note`` when the recording is too short for the
        pipeline (a partial recording).
    """
    from jaxpalp.signal import SignalParams

    params = SignalParams() if params is None else params
    features = features or {}
    t_ref = float(np.asarray(rec.force_time)[0])
    ft = np.asarray(rec.force_time, np.float64) - t_ref
    force = np.asarray(rec.force, np.float32)
    pt = np.asarray(rec.position_time, np.float64) - t_ref
    axis = np.asarray(rec.y if rec.direction == "lateral" else rec.x, np.float32)
    s = _thin(ft.size)
    out = {"direction": rec.direction, "stiffness_nm_per_rad": float(rec.stiffness),
           "raw": {"t_s": ft[s].tolist(), "force_n": _list(force[s])},
           "smoothed": None, "baseline": None, "p3_s": None, "window_s": None,
           "peak": None, "tactile": None, "note": None}
    if ft.size < max(params.savgol_window, 3 * params.als_decimation) or pt.size < 3:
        out["note"] = (f"{ft.size} force samples: too short for the pipeline's "
                       f"{params.savgol_window}-sample Savitzky-Golay window")
        return out
    speed = np.float32(rec.commanded_speed_mm_per_s)
    travel = float(_period_fn(params)(pt.astype(np.float32), axis, speed)[2])
    if travel < params.min_travel_mm and features.get("t_peak") is None:
        # e.g. the partial recording of a sweep aborted before it moved: raw force only
        out["note"] = f"no sweeping period found ({travel:.1f} mm of travel)"
        return out
    fs, td, base, t0, t1, w0, w1, travel, t_max, f_max = (
        np.asarray(v, np.float64) for v in _curves_fn(params)(
            ft.astype(np.float32), force, pt.astype(np.float32), axis, speed))
    out["smoothed"] = {"t_s": ft[s].tolist(), "force_n": _list(fs[s])}
    out["baseline"] = {"t_s": td.tolist(), "force_n": _list(base)}
    p3 = [float(t0), float(t1)]
    if features.get("sweep_start") is not None and features.get("sweep_end") is not None:
        p3 = [features["sweep_start"] - t_ref, features["sweep_end"] - t_ref]
    out["p3_s"] = p3
    out["window_s"] = [p3[0] + params.guard_start_s, p3[1] - params.guard_end_s]
    if features.get("t_peak") is not None:
        tp = features["t_peak"] - t_ref
        peak = {"t_s": tp, "force_n": _f(features.get("peak_force")),
                "baseline_n": _f(features.get("baseline_at_peak")),
                "prominence_n": _f(features.get("prominence")), "source": "log"}
        if peak["force_n"] is None:
            peak["force_n"] = float(np.interp(tp, ft, fs))
        if peak["baseline_n"] is None:
            peak["baseline_n"] = float(np.interp(tp, td, base))
    else:
        b = float(np.interp(t_max, td, base))
        peak = {"t_s": float(t_max), "force_n": float(f_max), "baseline_n": b,
                "prominence_n": max(float(f_max) - b, 0.0), "source": "recomputed"}
    out["peak"] = peak
    out["tactile"] = _tactile(rec, features, peak["t_s"] + t_ref)
    return out


def tactile_at_peak(rec, features: dict | None = None) -> dict | None:
    """The tactile map at the logged peak of a recording (see :func:`signal_curves`'s
    ``tactile``); the curves are computed only when the log holds no peak instant."""
    features = features or {}
    if features.get("t_peak") is None:
        return signal_curves(rec, features)["tactile"]
    return _tactile(rec, features, float(features["t_peak"]))


def _tactile(rec, features: dict, t_peak: float) -> dict | None:
    """The taxels at the peak: positions (mm, the probe's x / y at the peak plus each
    taxel's offset) and values (logged map, else the raw frame at the peak)."""
    if rec.tactile is None or rec.taxel_positions is None:
        return None
    taxels = np.asarray(rec.taxel_positions, np.float64)
    px = features.get("probe_x")
    py = features.get("probe_y")
    if px is None or py is None:
        px = float(np.interp(t_peak, rec.position_time, rec.x))
        py = float(np.interp(t_peak, rec.position_time, rec.y))
    logged = features.get("tactile_map")
    if logged is not None and len(logged) == taxels.shape[0]:
        values, kind = [_f(v) for v in logged], "prominence map at the peak (logged)"
    else:
        frames = np.asarray(rec.tactile, np.float64)
        tt = np.asarray(rec.tactile_time, np.float64)
        values = [_f(np.interp(t_peak, tt, frames[:, j])) for j in range(frames.shape[1])]
        kind = "raw frame at the peak"
    return {"x_mm": (px + taxels[:, 0]).tolist(), "y_mm": (py + taxels[:, 1]).tolist(),
            "value": values, "kind": kind, "probe_x_mm": px, "probe_y_mm": py,
            "x_n_mm": _f(features.get("x_n"))}
