"""The longitudinal peak's x offset: its fit against numpy on a campaign with known nodule
positions, its grid interpolation against np.interp, its document, and the controller's
correction against the posterior expectation computed in numpy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fitting.position import fit_campaign_position
from jaxpalp.controller import Action, Controller
from jaxpalp.grid import Grid
from models.position import (
    PositionFit,
    position_fit_from_dict,
    position_fit_to_dict,
)


@pytest.fixture(scope="module")
def campaign_ds():
    from fitting.data import synthetic_campaign

    ds = synthetic_campaign(jax.random.PRNGKey(2), n_trials=6)
    rng = np.random.default_rng(0)
    shape = ds["prominence"].shape
    depth = ds["depth_mm"].values
    nodule_x = np.broadcast_to(np.where(np.isfinite(depth), 10.0 * np.arange(depth.size),
                                        np.nan)[None, None, :, None], shape).copy()
    k = ds["stiffness"].values
    true_off = 0.1 * np.nan_to_num(depth)[None, None, :, None] + 0.5 * k[None, :, None, None]
    ds["nodule_x_mm"] = (ds["prominence"].dims, nodule_x)
    ds["x_n_mm"] = (ds["prominence"].dims, nodule_x + true_off
                    + 0.05 * rng.standard_normal(shape))
    return ds


def test_fit_matches_numpy_means_per_condition_and_stiffness(campaign_ds):
    fit = fit_campaign_position(campaign_ds)
    lon = campaign_ds.sel(direction="longitudinal")
    err = (lon["x_n_mm"] - lon["nodule_x_mm"]).transpose("condition", "stiffness", "trial")
    valid = lon["valid"].transpose("condition", "stiffness", "trial").values.astype(bool)
    depth = lon["depth_mm"].values
    for i, c in enumerate(np.flatnonzero(np.isfinite(depth))):
        for j in range(lon.sizes["stiffness"]):
            e = err.values[c, j][valid[c, j]]
            assert fit.x_offset_mm[i, j] == pytest.approx(e.mean(), abs=1e-9)
            assert fit.x_sd_mm[i, j] == pytest.approx(e.std(ddof=1), abs=1e-9)
    assert fit_campaign_position(campaign_ds.drop_vars("nodule_x_mm")) is None
    assert fit_campaign_position(campaign_ds, min_sweeps=100) is None


def test_offset_on_a_grid_and_the_document(campaign_ds):
    fit = fit_campaign_position(campaign_ds)
    g = np.linspace(2, 8, 13)
    ks = [0.65, 0.7, 0.94]
    got = fit.offset_on(g, ks)
    per_k = np.stack([np.interp(g, fit.depths_mm, fit.x_offset_mm[:, j])
                      for j in range(fit.stiffnesses.size)])
    want = np.stack([[np.interp(k, fit.stiffnesses, per_k[:, i]) for i in range(g.size)]
                     for k in ks])
    np.testing.assert_allclose(got, want, atol=1e-12)
    back = position_fit_from_dict(position_fit_to_dict(fit))
    np.testing.assert_allclose(back.x_offset_mm, fit.x_offset_mm)
    with pytest.raises(ValueError, match="missing field 'x_sd_mm'"):
        position_fit_from_dict({k: v for k, v in position_fit_to_dict(fit).items()
                                if k != "x_sd_mm"})
    with pytest.raises(ValueError, match="PositionFit.x_offset_mm"):
        PositionFit(fit.depths_mm, fit.stiffnesses, fit.x_offset_mm[:1], fit.x_sd_mm)


def test_controller_subtracts_the_expected_offset_under_the_posterior():
    from jaxpalp import MixtureTable

    grid = Grid(np.asarray([2.0, 4.0, 6.0, 8.0]), np.asarray([0.68, 0.8]), k_detect=0.68)
    means = np.broadcast_to([0.6, 0.5, 0.45, 0.42, 0.05], (2, 5))[..., None].copy()
    table = MixtureTable(np.ones_like(means), means, 0.15 * means, family="truncnormal")
    off = np.asarray([[0.2, 0.4, 0.6, 0.5], [0.3, 0.5, 0.7, 0.6]])
    ctrl = Controller(grid, table, table, x_offset=off)
    plain = Controller(grid, table, table)
    st = ctrl.observe(ctrl.init(), Action(jnp.int32(0), jnp.int32(0)), 0.5, 3.0, 7.0)
    st0 = plain.observe(plain.init(), Action(jnp.int32(0), jnp.int32(0)), 0.5, 3.0, 7.0)
    assert float(st.x) == float(st0.x) == 3.0  # a lateral sweep's x: as measured
    lon = Action(jnp.int32(1), jnp.int32(1))
    st = ctrl.observe(st, lon, 0.47, 12.0)
    p = np.exp(np.asarray(st.belief.log_p_depth, np.float64))
    assert float(st.x) == pytest.approx(12.0 - float(p @ off[1]), abs=1e-5)
    assert float(st.y) == 7.0
    with pytest.raises(ValueError, match="x_offset: expected finite values of shape"):
        Controller(grid, table, table, x_offset=off[:, :3])

