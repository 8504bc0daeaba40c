"""process(recording) on synthetic sweeps with known truth, bad inputs, and batching."""

from __future__ import annotations

import numpy as np
import pytest
from test_signal_traces import make_sweep, recording

import jaxpalp.signal as sig
from jaxpalp.recording import SweepRecording, stack_recordings

CASES = [  # (direction, true peak height N, nodule offset across the sweep mm, noise kw)
    ("lateral", 0.5, -4.0, {}),
    ("lateral", 0.3, 3.0, {}),
    ("lateral", 1.0, 0.0, {}),
    ("longitudinal", 0.1, 0.0, {"noise_n": 0.005, "stick_slip_n": 0.01}),
]


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("direction, height, offset, noise", CASES)
def test_prominence_and_position_on_synthetic_sweeps(seed, direction, height, offset, noise):
    rec, truth = recording(seed, direction=direction, height_n=height,
                           nodule_offset_mm=offset, **noise)
    f = sig.process(rec)
    # the bars: prominence within 2 % of the true peak height, x_n within 0.5 mm
    assert abs(float(f.prominence) - height) < 0.02 * height
    assert abs(float(f.x_n) - truth["x_n"]) < 0.5
    assert abs(float(f.y_n) - truth["y_n"]) < 0.5
    assert abs(float(f.t_peak) - truth["t_peak"]) < 0.02
    assert not bool(f.nan_interpolated) and not bool(f.peak_at_edge)
    assert bool(f.tactile_used) == (direction == "lateral")
    # P3 found on the position stream: the sweep starts at 1.5 s and lasts 4 s
    assert abs(float(f.sweep_start) - 1.5) < 0.1 and abs(float(f.sweep_end) - 5.5) < 0.15
    np.testing.assert_allclose(f.tactile_map_normalised.max(), 1.0)


def test_prominence_follows_a_numpy_scipy_reimplementation():
    """Same steps with scipy.savgol_filter, pybaselines asls (float64), numpy argmax."""
    from pybaselines.whittaker import asls
    from scipy.signal import savgol_filter

    rec, _ = recording(3, height_n=0.4)
    p = sig.SignalParams()
    f = sig.process(rec, p)
    fs = savgol_filter(rec.force, p.savgol_window, p.savgol_order, mode="interp")
    w0, w1 = float(f.sweep_start) + p.guard_start_s, float(f.sweep_end) - p.guard_end_s
    m = (rec.force.size // p.als_decimation) * p.als_decimation
    td = rec.force_time[:m].reshape(-1, p.als_decimation).mean(1)
    fd = fs[:m].reshape(-1, p.als_decimation).mean(1)
    win = (td >= w0) & (td <= w1)
    base, _ = asls(fd[win], lam=p.als_lam, p=p.als_p, max_iter=p.als_n_iter, tol=0.0)
    in_win = (rec.force_time >= w0) & (rec.force_time <= w1)
    peak = fs[in_win].max()
    ref = peak - np.interp(float(f.t_peak), td[win], base)
    assert abs(float(f.peak_force) - peak) < 1e-4 * abs(peak)
    assert abs(float(f.prominence) - ref) < 2e-3 * ref  # float32 pipeline vs float64


def test_epoch_clock_keeps_its_resolution():
    rec, truth = recording(4, t0=1.7e9)
    f = sig.process(rec)
    assert f.t_peak.dtype == np.float64
    assert abs(float(f.t_peak) - truth["t_peak"]) < 0.02


def test_batched_process_equals_one_by_one():
    recs = [recording(s, height_n=h)[0] for s, h in ((0, 0.3), (1, 0.6), (2, 0.9))]
    batch = sig.process_batch(recs)
    assert batch.prominence.shape == (3,) and batch.tactile_map.shape == (3, 7)
    stacked = sig.process(stack_recordings(recs))
    for i, r in enumerate(recs):
        one = sig.process(r)
        np.testing.assert_allclose(batch.prominence[i], one.prominence, rtol=1e-5)
        np.testing.assert_allclose(batch.x_n[i], one.x_n, atol=1e-4)
        np.testing.assert_allclose(stacked.t_peak[i], one.t_peak, atol=1e-6)


def test_padded_length_rounds_up_by_less_than_a_32nd():
    from jaxpalp.signal.process import padded_length

    rng = np.random.default_rng(12)
    ns = np.concatenate([np.arange(1, 5000), rng.integers(5000, 10**7, 2000)])
    m = np.array([padded_length(n) for n in ns])
    assert np.all(m >= ns) and np.all(m - ns < np.maximum(ns / 32, 1))
    np.testing.assert_array_equal(m[ns < 64], ns[ns < 64])
    assert np.all(np.diff(m[:4999]) >= 0)  # monotone
    assert all(padded_length(k) == k for k in m)  # a padded length is its own
    # 32 steps per octave: an octave's lengths round up to its start plus j / 32 of it
    assert {padded_length(k) for k in range(2**14, 2**15)} == {2**14 + 512 * j
                                                            for j in range(33)}


def test_sweeps_a_few_samples_apart_share_one_compiled_pipeline():
    """process pads every stream past the recording's end (outside the sweeping period and
    its guards): the features are the core's on the unpadded arrays, and sweeps of lengths
    in one padded length compile the pipeline once."""
    import jax.numpy as jnp
    from test_signal_traces import make_sweep

    from jaxpalp.signal.process import _inputs, padded_length, process_arrays

    arrays, _ = make_sweep(5, direction="lateral", height_n=0.5, nodule_offset_mm=1.0)
    n = arrays["force"].size
    cuts = [k for k in range(0, 400, 97) if padded_length(n - k) == padded_length(n)]
    assert len(cuts) >= 3
    for i, k in enumerate(cuts):
        cut = dict(arrays)
        for name in ("force_time", "force", "indentation"):
            cut[name] = arrays[name][: n - k]
        cut["position_time"], cut["x"], cut["y"] = (arrays[v][: -1 - k % 3] for v in
                                                    ("position_time", "x", "y"))
        rec = SweepRecording.from_arrays(**cut)
        before = process_arrays._cache_size()
        got = sig.process(rec)
        assert i == 0 or process_arrays._cache_size() == before, f"cut {k}: compiled again"
        if 0 < i < len(cuts) - 1:
            continue  # the reference (one more compiled core per length) at both ends
        args, t_ref = _inputs(rec, jnp.float32, pad=False)
        ref = process_arrays(*args, direction="lateral", force_rate_hz=rec.force_rate_hz,
                             tactile_rate_hz=rec.tactile_rate_hz, nan_free=True)
        assert np.asarray(args[1]).size == n - k
        # equal up to float32 rounding (the filters run over another length): micro-newtons
        for name, tol in (("prominence", 2e-5), ("x_n", 1e-4), ("y_n", 1e-4),
                          ("peak_width_mm", 1e-3), ("sweep_end", 1e-6)):
            want = np.asarray(getattr(ref, name)) + (t_ref if name == "sweep_end" else 0.0)
            np.testing.assert_allclose(getattr(got, name), want, atol=tol,
                                       err_msg=f"cut {k}: {name}")
        np.testing.assert_allclose(got.t_peak, np.asarray(ref.t_peak) + t_ref, atol=1e-5)
        np.testing.assert_allclose(got.tactile_map, ref.tactile_map, atol=1e-6)


def test_nan_free_core_equals_the_gap_filling_core():
    # process() skips the gap filling when the host check finds no NaN; on NaN-free data
    # the two compiled variants must agree exactly.
    import jax.numpy as jnp

    from jaxpalp.signal.process import _inputs, process_arrays

    rec, _ = recording(3, direction="lateral", height_n=0.4, nodule_offset_mm=1.0)
    args, _ = _inputs(rec, jnp.float32)
    kw = dict(direction="lateral", force_rate_hz=rec.force_rate_hz,
              tactile_rate_hz=rec.tactile_rate_hz)
    a = process_arrays(*args, nan_free=True, **kw)
    b = process_arrays(*args, nan_free=False, **kw)
    for name in ("prominence", "t_peak", "x_n", "y_n", "tactile_map"):
        np.testing.assert_array_equal(np.asarray(getattr(a, name)),
                                      np.asarray(getattr(b, name)), err_msg=name)


def test_isolated_nans_are_interpolated_and_flagged():
    arrays, truth = make_sweep(5, height_n=0.5)
    clean = sig.process(SweepRecording.from_arrays(**arrays))
    rng = np.random.default_rng(0)
    for name, frac in (("force", 0.005), ("y", 0.005)):
        idx = rng.choice(arrays[name].size, int(frac * arrays[name].size), replace=False)
        arrays[name] = arrays[name].copy()
        arrays[name][idx] = np.nan
    arrays["tactile"] = arrays["tactile"].copy()
    arrays["tactile"][10, 3] = np.nan
    f = sig.process(SweepRecording.from_arrays(**arrays))
    assert bool(f.nan_interpolated) and not bool(clean.nan_interpolated)
    assert abs(float(f.prominence) - float(clean.prominence)) < 0.005 * 0.5
    assert abs(float(f.x_n) - float(clean.x_n)) < 0.1
    assert np.all(np.isfinite(f.tactile_map))


def test_saturated_taxels_are_flagged_and_left_out():
    arrays, truth = make_sweep(6, height_n=0.5, nodule_offset_mm=-3.0)
    arrays["tactile"] = arrays["tactile"].copy()
    arrays["tactile"][40:, 2] = 0.9  # taxel 2 pinned at full scale mid-sweep
    rec = SweepRecording.from_arrays(**arrays, tactile_full_scale=0.9)
    f = sig.process(rec)
    assert int(f.n_saturated) == 1 and bool(f.saturated[2]) and f.saturated.sum() == 1
    assert float(f.tactile_map_normalised[2]) == 0.0
    assert abs(float(f.x_n) - truth["x_n"]) < 1.0  # still localised from the other six


def test_no_motion_is_an_error_naming_the_axis():
    arrays, _ = make_sweep(7)
    arrays["y"] = np.full_like(arrays["y"], 20.0)
    with pytest.raises(ValueError, match=r"y: expected the probe to move along y .*no motion"):
        sig.process(SweepRecording.from_arrays(**arrays))


def test_too_short_sweeping_period_is_an_error():
    arrays, _ = make_sweep(8)
    t = arrays["position_time"]
    arrays["y"] = 30.0 * np.clip(t - 1.5, 0.0, 0.6)  # moves for 0.6 s only
    with pytest.raises(ValueError, match=r"position_time: expected a sweeping period of at "
                                         r"least 0.5 s after the guards.*too short"):
        sig.process(SweepRecording.from_arrays(**arrays))


def test_wrong_rate_and_too_many_nans_are_errors_at_the_boundary():
    arrays, _ = make_sweep(9)
    bad = dict(arrays, force_time=arrays["force_time"] * 2.0)
    with pytest.raises(ValueError, match=r"force_time: expected a sampling rate of 10000 Hz"):
        SweepRecording.from_arrays(**bad)
    force = arrays["force"].copy()
    force[: int(0.02 * force.size)] = np.nan
    with pytest.raises(ValueError, match=r"force: expected at most 1% missing"):
        SweepRecording.from_arrays(**dict(arrays, force=force))


def test_bad_params_are_errors():
    rec, _ = recording(10)
    with pytest.raises(ValueError, match=r"params.als_p: expected 0 < p < 1"):
        sig.process(rec, sig.SignalParams(als_p=1.5))
    with pytest.raises(ValueError, match=r"params: expected a SignalParams"):
        sig.process(rec, {"als_p": 0.1})
    with pytest.raises(ValueError, match=r"recording: expected a SweepRecording"):
        sig.process(rec.arrays())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_prominence_of_a_sweep_without_a_peak_is_never_negative(seed):
    """No nodule: noise and stick-slip alone give a small, non-negative prominence."""
    rec, _ = recording(seed, direction="longitudinal", height_n=0.0, tactile=False)
    f = sig.process(rec)
    assert 0.0 <= float(f.prominence) < 0.1
