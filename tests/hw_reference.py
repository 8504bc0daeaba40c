"""A plain numpy / scipy / pybaselines feature extractor for the hw tests and benchmark.

The reference side of the rig tests: what a lab would write with the paper's recipe
(Savitzky-Golay filter, ALS baseline over the sweeping period, prominence at the peak,
y_n = probe y at the peak, x_n from the tactile prominence map at that instant). It stands
in for ``jaxpalp.signal.process`` where a test exercises the runner's mechanics.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from pybaselines.whittaker import asls
from scipy.signal import savgol_filter


class RefFeatures(NamedTuple):
    prominence: float
    t_peak: float
    x_n: float
    y_n: float
    valid: bool


def sweeping_period(rec):
    """(t0, t1) s: where the reported point moves faster than half the commanded speed."""
    axis = rec.y if rec.direction == "lateral" else rec.x
    v = np.abs(np.gradient(np.asarray(axis), np.asarray(rec.position_time)))
    moving = np.flatnonzero(v > 0.5 * float(rec.commanded_speed_mm_per_s))
    return float(rec.position_time[moving[0]]), float(rec.position_time[moving[-1]])


def scipy_features(rec, decimate: int = 10, lam: float = 1e11, p: float = 0.01) -> RefFeatures:
    f = savgol_filter(np.nan_to_num(np.asarray(rec.force, np.float64)), 501, 3)
    t0, t1 = sweeping_period(rec)
    t = np.asarray(rec.force_time)
    sel = np.flatnonzero((t >= t0) & (t <= t1))[::decimate]
    fs, ts = f[sel], t[sel]
    base = asls(fs, lam=lam, p=p, max_iter=20, tol=0)[0]
    i = int(np.argmax(fs))
    t_peak = float(ts[i])
    prom = float(fs[i] - base[i])
    px = float(np.interp(t_peak, rec.position_time, rec.x))
    py = float(np.interp(t_peak, rec.position_time, rec.y))
    x_n = px
    if rec.direction == "lateral" and rec.tactile is not None:
        tt = np.asarray(rec.tactile_time)
        inside = (tt >= t0) & (tt <= t1)
        j = int(np.argmin(np.abs(tt - t_peak)))
        prom_map = np.asarray(rec.tactile)[j] - np.median(np.asarray(rec.tactile)[inside], 0)
        w = np.clip(prom_map, 0.0, None)
        if w.sum() > 0:
            x_n = px + float(np.sum(w * np.asarray(rec.taxel_positions)[:, 0]) / w.sum())
    return RefFeatures(prom, t_peak, x_n, py, True)
