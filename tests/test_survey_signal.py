"""Survey specimens and the line profile's peaks: jaxpalp.lab.specimen and
jaxpalp.signal.peaks against scipy.signal.find_peaks / peak_prominences."""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest
from scipy import signal as sps

from jaxpalp.lab.phantom_map import from_dict, to_sim_phantom
from jaxpalp.lab.specimen import check_separation, random_specimen, simulate_line
from jaxpalp.signal.peaks import (
    LineProfile,
    find_peaks,
    find_peaks_arrays,
    line_profile,
    window_observation,
)
from jaxpalp.survey.line import Line


@pytest.mark.parametrize("seed", range(12))
def test_random_specimen_obeys_its_constraints(seed):
    m = random_specimen(seed)
    assert len(m.nodules) <= 4
    assert m.size_mm[0] >= 100 and m.size_mm[1] >= 80
    for n in m.nodules:
        assert 0 + 8 <= n.x_mm <= 100 - 8 and 0 + 8 <= n.y_mm <= 80 - 8
        assert 2.0 <= n.depth_mm <= 8.0
    check_separation(m.nodules, 25.0)
    assert "surface_seed" in m.simulation


def test_random_specimen_counts_and_bad_inputs():
    counts = [len(random_specimen(s).nodules) for s in range(200)]
    assert 0.15 < counts.count(0) / 200 < 0.35 and max(counts) == 4
    assert len(random_specimen(1, n_nodules=3).nodules) == 3
    with pytest.raises(ValueError, match="random_specimen.n_nodules"):
        random_specimen(0, n_nodules=40)
    with pytest.raises(ValueError, match="random_specimen.area_mm"):
        random_specimen(0, area_mm=(0, 10, 0, 80))
    with pytest.raises(ValueError, match="line.length_mm"):
        Line("lateral", 0.0, 0.0, -1.0).check()
    with pytest.raises(ValueError, match="line.direction"):
        Line("diagonal", 0.0, 0.0, 10.0).check()


def test_check_separation_names_the_pair():
    doc = random_specimen(0, n_nodules=2).to_dict()
    doc["nodules"][1].update(x_mm=doc["nodules"][0]["x_mm"] + 20.0,
                             y_mm=doc["nodules"][0]["y_mm"])
    doc["nodules"][1]["x_mm"] = min(doc["nodules"][1]["x_mm"], 92.0)
    m = from_dict(doc)
    d = math.hypot(m.nodules[0].x_mm - m.nodules[1].x_mm, m.nodules[0].y_mm - m.nodules[1].y_mm)
    if d < 25:
        with pytest.raises(ValueError, match=r"phantom.nodules\[1\]"):
            check_separation(m.nodules, 25.0)


def _random_profile(rng, m=300):
    t = np.linspace(0, 1, m)
    x = sum(rng.uniform(0.05, 0.6) * np.exp(-0.5 * ((t - c) / rng.uniform(0.01, 0.08)) ** 2)
            for c in rng.uniform(0, 1, rng.integers(1, 6)))
    x = x + 0.01 * rng.standard_normal(m)
    valid = np.zeros(m, bool)
    lo, hi = rng.integers(0, 40), rng.integers(m - 40, m)
    valid[lo:hi] = True
    return t * 100.0, x.astype(np.float32), valid, lo, hi


@pytest.mark.parametrize("seed", range(20))
def test_find_peaks_matches_scipy(seed):
    rng = np.random.default_rng(seed)
    s, x, valid, lo, hi = _random_profile(rng)
    thr = 0.03
    out = find_peaks_arrays(s, x, valid, thr, max_peaks=64)
    seg = x[lo:hi].astype(np.float64)
    idx, props = sps.find_peaks(seg, prominence=thr)
    ref_prom = sps.peak_prominences(seg, idx)[0]
    np.testing.assert_allclose(props["prominences"], ref_prom)
    ok = np.asarray(out.valid)
    assert ok.sum() == idx.size
    order = np.argsort(-ref_prom, kind="stable")
    np.testing.assert_allclose(np.asarray(out.prominence_n)[ok], ref_prom[order], atol=1e-5)
    np.testing.assert_allclose(np.asarray(out.height_n)[ok], seg[idx][order], atol=1e-6)
    # the refined position lies within half a sample of scipy's peak sample
    ds = s[1] - s[0]
    assert np.all(np.abs(np.asarray(out.position_mm)[ok] - s[lo + idx[order]]) <= 0.5 * ds + 1e-4)


def test_find_peaks_bad_inputs():
    prof = LineProfile(np.arange(10.0), np.zeros(10), np.ones(10, bool))
    with pytest.raises(ValueError, match="min_prominence_n"):
        find_peaks(prof, -1.0)
    with pytest.raises(ValueError, match="max_peaks"):
        find_peaks(prof, 0.1, 0)


def test_window_observation_against_numpy():
    rng = np.random.default_rng(3)
    s, x, valid, lo, hi = _random_profile(rng)
    prof = LineProfile(s, np.where(valid, x, 0.0), valid)
    q = rng.uniform(0, 100, 50)
    obs = window_observation(prof, q, 6.0)
    for i, qi in enumerate(q):
        inside = (np.abs(s - qi) <= 6.0) & valid
        if not inside.any():
            continue
        j = np.flatnonzero(inside)[np.argmax(x[inside])]
        assert np.isclose(obs.f_n[i], max(x[j], 0.0), atol=1e-6)
        assert np.isclose(obs.delta_mm[i], s[j] - qi, atol=1e-4)
        assert bool(obs.covered[i]) == (qi - 6 >= s[lo] and qi + 6 <= s[hi - 1])


def test_a_longitudinal_sweep_over_two_nodules_has_two_peaks():
    doc = random_specimen(5, n_nodules=2).to_dict()
    doc["nodules"][0].update(x_mm=25.0, y_mm=40.0, depth_mm=3.0)
    doc["nodules"][1].update(x_mm=70.0, y_mm=40.0, depth_mm=4.0)
    ph = to_sim_phantom(from_dict(doc))
    rec = simulate_line(jax.random.key(0), ph, Line("longitudinal", 40.0, 105.0, 105.0), 0.68)
    pk = find_peaks(line_profile(rec), 0.05)
    pos = np.sort(pk.position_mm[pk.valid])
    assert pos.size == 2
    np.testing.assert_allclose(pos, [25.0, 70.0], atol=3.0)
    # beside the line by 30 mm: no peak
    rec = simulate_line(jax.random.key(1), ph, Line("longitudinal", 10.0, 105.0, 105.0), 0.68)
    assert not find_peaks(line_profile(rec), 0.05).valid.any()
