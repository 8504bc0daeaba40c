"""The paper's KDE route (models.kde) against scipy.stats.gaussian_kde and a numpy
re-derivation of the linear interpolation in depth."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from jaxpalp.grid import Grid
from models import bandwidth, fit_kde, to_table, validate

RNG = np.random.default_rng(7)
KS = (0.65, 0.7, 0.94)
DEPTHS = (2.0, 4.0, 6.0, 8.0)


def _calibration(n=12):
    rows = []
    for direction in ("lateral", "longitudinal"):
        for k in KS:
            for d in (*DEPTHS, np.nan):
                mu = 0.05 if np.isnan(d) else 0.6 - 0.05 * d + 0.2 * (k - 0.65)
                for f in np.abs(RNG.normal(mu, 0.04, n)):
                    rows.append((direction, k, d, f))
    cols = list(zip(*rows, strict=True))
    return validate(*map(np.asarray, cols))


CAL = _calibration()
KDE = fit_kde(CAL, rule="scott")


def _cell(direction, k, d):
    sub = CAL.where_direction(direction)
    m = sub.stiffness_nm_per_rad == k
    m &= np.isnan(sub.depth_mm) if np.isnan(d) else sub.depth_mm == d
    return sub.prominence_n[m]


def test_bandwidth_rules_match_scipy_and_matlab():
    x = RNG.gamma(3.0, 0.1, 25)
    s = np.std(x, ddof=1)
    assert bandwidth(x, "scott") == pytest.approx(stats.gaussian_kde(x).factor * s, rel=1e-12)
    kde_s = stats.gaussian_kde(x, bw_method="silverman")
    assert bandwidth(x, "silverman") == pytest.approx(kde_s.factor * s, rel=1e-12)
    mad = np.median(np.abs(x - np.median(x)))  # Matlab ksdensity: robust sigma
    assert bandwidth(x, "matlab") == pytest.approx(mad / 0.6745 * (4 / (3 * 25)) ** 0.2)
    with pytest.raises(ValueError, match="bandwidth"):
        bandwidth(x, "plugin")
    with pytest.raises(ValueError, match="samples"):
        bandwidth([0.3, 0.3, 0.3], "scott")


def test_calibrated_cells_match_scipy_gaussian_kde():
    f = RNG.uniform(0.0, 0.8, 30)
    for direction in ("lateral", "longitudinal"):
        for k in KS:
            for d in (*DEPTHS, np.nan):
                ref = stats.gaussian_kde(_cell(direction, k, d))
                got = KDE.log_prob(direction, f, np.full(f.size, d), np.full(f.size, k))
                np.testing.assert_allclose(got, ref.logpdf(f), rtol=1e-9, atol=1e-9)


def test_depths_between_calibrated_ones_interpolate_densities_linearly():
    f = RNG.uniform(0.2, 0.7, 20)
    for d, (lo, hi, t) in ((3.0, (2.0, 4.0, 0.5)), (6.5, (6.0, 8.0, 0.25)), (7.9, (6.0, 8.0,
                                                                                  0.95))):
        p_lo = stats.gaussian_kde(_cell("longitudinal", 0.7, lo)).pdf(f)
        p_hi = stats.gaussian_kde(_cell("longitudinal", 0.7, hi)).pdf(f)
        got = KDE.log_prob("longitudinal", f, np.full(f.size, d), np.full(f.size, 0.7))
        np.testing.assert_allclose(got, np.log((1 - t) * p_lo + t * p_hi), rtol=1e-9)


def test_table_is_exact_on_the_grid():
    grid = Grid(depths=np.linspace(2, 8, 7), stiffnesses=KS, k_detect=0.7)
    table = to_table(KDE, grid, "lateral")
    assert table.family == "normal" and table.weights.shape == (3, 8, 24)
    f = np.array([0.02, 0.31, 0.55])
    cells = np.append(grid.depths, np.nan)
    for i, k in enumerate(KS):
        want = np.stack([KDE.log_prob("lateral", f, np.full(3, d), np.full(3, k)) for d in cells],
                        axis=-1)
        np.testing.assert_allclose(np.asarray(table.log_prob(f))[:, i], want, rtol=1e-4,
                                   atol=1e-4)


def test_outside_the_calibrated_domain_raises():
    with pytest.raises(ValueError, match="stiffness_nm_per_rad.*calibrated levels"):
        KDE.log_prob("lateral", [0.3], [4.0], [0.8])
    with pytest.raises(ValueError, match="depth_mm.*calibrated depths"):
        KDE.log_prob("lateral", [0.3], [9.0], [0.7])
    with pytest.raises(ValueError, match="rule"):
        fit_kde(CAL, rule="nrd0")
    incomplete = CAL.select(~((CAL.depth_mm == 4.0) & (CAL.stiffness_nm_per_rad == 0.7)))
    with pytest.raises(ValueError, match="K=0.7 Nm/rad d4"):
        fit_kde(incomplete)
