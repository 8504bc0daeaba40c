"""The shipped model (models/data/synthetic_vlm_ecoflex_v1.nc) and its tables."""

from __future__ import annotations

import numpy as np
import pytest

from jaxpalp.grid import Grid
from jaxpalp.sensor import MixtureTable
from models import DEFAULT_MODEL, default_tables, load_default


def test_shipped_model_is_synthetic_small_and_gives_tables_on_any_grid():
    from importlib import resources

    path = resources.files("models") / "data" / DEFAULT_MODEL
    assert path.stat().st_size < 2 * 1024 * 1024
    model = load_default()
    assert model.meta["synthetic"] is True and "synthetic" in model.meta["name"]
    assert set(model.fits) == {"lateral", "longitudinal"}
    tables = default_tables()
    for d, t in tables.items():
        assert isinstance(t, MixtureTable) and t.weights.shape[:2] == (15, 32)
        mean = np.asarray(t.mean())
        assert np.all(mean[:, -1] < mean[:, :-1].min(axis=1)), d  # no nodule: smallest F
        assert np.all(mean[:, 0] > mean[:, -2]), d  # 2 mm deep: larger F than 8 mm
    coarse = Grid(depths=[2.0, 5.0, 8.0], stiffnesses=[0.65, 0.8], k_detect=0.65)
    assert default_tables(coarse)["lateral"].weights.shape[:2] == (2, 4)


#: Values of the shipped tables (Grid.paper()) recorded before the families refactor
#: (commit 07c3152): log p_K(F | cell) at (F in N, stiffness index, cell), the mean (N)
#: and variance (N^2) of cell (7, 10), and the sum of the component locations.
_RECORDED = {
    "lateral": {
        "log_prob": [(0.0, 0, 31, 3.868204116821289), (0.003, 3, 31, 3.6512491703033447),
                     (0.05, 7, 15, -7.510591983795166), (0.3, 0, 0, 0.2620405852794647),
                     (1.2, 14, 5, -1.9574896097183228)],
        "mean": 0.5106199383735657, "variance": 0.011191198602318764,
        "sum_means": 681.8334943726077,
    },
    "longitudinal": {
        "log_prob": [(0.0, 0, 31, 1.9012523889541626), (0.003, 3, 31, 2.66599440574646),
                     (0.05, 7, 15, -26.71042823791504), (0.3, 0, 0, 3.10730242729187),
                     (1.2, 14, 5, -225.00733947753906)],
        "mean": 0.2555513083934784, "variance": 0.00033574679400771856,
        "sum_means": 360.9687881581485,
    },
}


def test_shipped_tables_are_the_recorded_ones():
    """The shipped model's tables did not move (float32: 1e-6 relative, as recorded)."""
    tables = default_tables()
    for d, want in _RECORDED.items():
        t = tables[d]
        for f, k, cell, lp in want["log_prob"]:
            got = float(t.log_prob(f)[k, cell])
            assert abs(got - lp) <= 1e-6 * max(1.0, abs(lp)), (d, f, k, cell, got, lp)
        assert float(t.mean()[7, 10]) == pytest.approx(want["mean"], rel=1e-6)
        assert float(t.variance()[7, 10]) == pytest.approx(want["variance"], rel=1e-6)
        got_sum = float(np.asarray(t.means, np.float64).sum())
        assert got_sum == pytest.approx(want["sum_means"], rel=1e-6)
