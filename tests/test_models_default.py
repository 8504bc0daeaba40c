"""The shipped model (models/data/synthetic_vlm_ecoflex_v1.nc) and its tables."""

from __future__ import annotations

import numpy as np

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
