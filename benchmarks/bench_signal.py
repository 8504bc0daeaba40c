"""One raw 40,000-sample sweep -> prominence: jaxpalp (jitted) vs scipy + pybaselines.

Both sides run the same steps on the same input in one process: Savitzky–Golay (1501,
cubic) on the 10 kHz force, 100-sample block means, ALS (lam 1e7, p 0.01, 5
reweightings) over the sweeping window, maximum within the window, baseline at the peak.
The reference uses scipy.signal.savgol_filter and pybaselines.whittaker.asls on numpy
float64; jaxpalp runs jaxpalp.signal.process_arrays (float32, the whole pipeline,
segmentation and tactile included) after warm-up. Medians of many runs.

Run: ``.venv/bin/python benchmarks/bench_signal.py``; ``run() -> dict`` returns the figures.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import jax
import numpy as np


def _sweep():
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from test_signal_traces import make_sweep

    from jaxpalp.recording import SweepRecording

    arrays, _ = make_sweep(0, height_n=0.5, pre_s=0.1, post_s=0.0, duration_s=4.0)
    return SweepRecording.from_arrays(**arrays)


def _median_time(fn, n_runs):
    times = []
    for _ in range(n_runs):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def run(n_runs: int = 50) -> dict:
    """Time both pipelines on one 40,000-sample sweep; return the figures (s, ratio)."""
    from pybaselines.whittaker import asls
    from scipy.signal import savgol_filter

    import jaxpalp.signal as sig
    from jaxpalp.signal.process import _inputs

    rec = _sweep()
    p = sig.SignalParams(guard_start_s=0.0, guard_end_s=0.0)
    args, t_ref = _inputs(rec, np.float32)
    args = jax.device_put(args)

    def jax_fn():
        # the host NaN check process() makes (timed too): a gap-free sweep skips the fill
        nan_free = not (np.isnan(rec.force).any() or np.isnan(rec.x).any()
                        or np.isnan(rec.y).any() or np.isnan(rec.tactile).any())
        return jax.block_until_ready(sig.process_arrays(
            *args, direction=rec.direction, params=p, force_rate_hz=rec.force_rate_hz,
            tactile_rate_hz=rec.tactile_rate_hz, nan_free=nan_free).prominence)

    t = time.perf_counter()
    prom_jax = float(jax_fn())
    compile_s = time.perf_counter() - t
    feats = sig.process(rec, p)
    w0, w1 = float(feats.sweep_start), float(feats.sweep_end)

    def ref_fn():
        fs = savgol_filter(rec.force, p.savgol_window, p.savgol_order, mode="interp")
        m = (fs.size // p.als_decimation) * p.als_decimation
        td = rec.force_time[:m].reshape(-1, p.als_decimation).mean(1)
        fd = fs[:m].reshape(-1, p.als_decimation).mean(1)
        win = (td >= w0) & (td <= w1)
        base, _ = asls(fd[win], lam=p.als_lam, p=p.als_p, max_iter=p.als_n_iter, tol=0.0)
        inw = (rec.force_time >= w0) & (rec.force_time <= w1)
        i = np.flatnonzero(inw)[np.argmax(fs[inw])]
        return fs[i] - np.interp(rec.force_time[i], td[win], base)

    prom_ref = float(ref_fn())
    t_jax = _median_time(jax_fn, n_runs)
    t_ref = _median_time(ref_fn, n_runs)
    return {
        "n_samples": int(rec.force.size),
        "jaxpalp_s": t_jax,
        "reference_s": t_ref,
        "speedup": t_ref / t_jax,
        "jaxpalp_compile_s": compile_s,
        "prominence_jaxpalp_n": prom_jax,
        "prominence_reference_n": prom_ref,
        "device": str(jax.devices()[0]),
    }


if __name__ == "__main__":
    r = run()
    print(f"one {r['n_samples']}-sample sweep -> prominence on {r['device']}")
    print(f"  jaxpalp (jit, float32)     : {r['jaxpalp_s'] * 1e3:8.3f} ms  "
          f"(compile {r['jaxpalp_compile_s']:.1f} s)")
    print(f"  scipy + pybaselines (f64)  : {r['reference_s'] * 1e3:8.3f} ms")
    print(f"  ratio reference / jaxpalp  : {r['speedup']:8.2f}x")
    print(f"  prominence jaxpalp {r['prominence_jaxpalp_n']:.5f} N, reference "
          f"{r['prominence_reference_n']:.5f} N")
