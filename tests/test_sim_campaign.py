"""A reduced campaign: schema, determinism, netCDF round trip, bad inputs."""

import jax
import numpy as np
import pytest
from scipy.signal import savgol_filter

from jaxpalp.sim.campaign import campaign, unstack
from jaxpalp.sim.campaign_io import CAMPAIGN_SCHEMA, check_campaign, load_campaign, save_campaign

SHORT = dict(length_mm=48.0, approach_s=0.1, hold_s=0.1)
BATCH_SIZES = []  # of every stack provisional_features is given


def provisional_features(stacked):
    """Test-only features (the campaign's default is the signal pipeline): scipy
    Savitzky-Golay on the sweeping period, peak minus the lower of the two end levels."""
    n = stacked.force.shape[0]
    BATCH_SIZES.append(n)
    out = {k: np.full(n, np.nan) for k in ("prominence", "t_peak_s", "x_n_mm", "y_n_mm")}
    for i in range(n):
        rec = unstack(stacked, i)
        t = rec.force_time
        t3 = 0.1 + (4.6 if rec.direction == "lateral" else 0.6)
        m = (t >= t3) & (t < t3 + 48.0 / 30.0)
        fs = savgol_filter(rec.force[m], 501, 3)
        j = int(np.argmax(fs))
        out["prominence"][i] = fs[j] - min(fs[:1000].mean(), fs[-1000:].mean())
        out["t_peak_s"][i] = t[m][j]
        out["y_n_mm"][i] = np.interp(t[m][j], rec.position_time, rec.y)
    out["valid"] = np.ones(n)
    return out


@pytest.fixture(scope="module")
def small():
    return campaign(
        jax.random.PRNGKey(7), stiffnesses=[0.68, 0.87], conditions=["d2", "none"],
        n_trials=2, protocol_overrides=SHORT, features_fn=provisional_features,
        batch_size=5, keep_raw=1, progress=False,  # 2 batches, one padded
    )


def test_schema_and_contents(small):
    ds, kept = small
    check_campaign(ds)
    # the short last batch is processed padded, as it is simulated: one batch shape
    assert set(BATCH_SIZES) == {5} and len(BATCH_SIZES) >= 4
    assert ds.attrs["schema"] == CAMPAIGN_SCHEMA and ds.attrs["schema_version"] == 1
    assert ds.prominence.dims == ("direction", "stiffness", "condition", "trial")
    assert ds.prominence.shape == (2, 2, 2, 2)
    assert list(ds.condition.values) == ["d2", "none"]
    np.testing.assert_array_equal(ds.depth_mm.values[:1], [2.0])
    assert np.isnan(ds.depth_mm.values[1])
    assert ds.valid.dtype == bool and bool(ds.valid.all())
    np.testing.assert_array_equal(ds.shift_mm.sel(direction="longitudinal"), [0.0, 0.0])
    # Nodule against none, both directions, each stiffness.
    p = ds.prominence
    assert bool((p.sel(condition="d2").min("trial") > p.sel(condition="none").max("trial")).all())
    assert ds.attrs["n_raw_kept"] == len(kept) == 2 * 2 * 2
    rec = kept[("lateral", 0.68, "d2", 0)]
    assert rec.direction == "lateral" and float(rec.stiffness) == pytest.approx(0.68)


def test_deterministic_for_a_key(small):
    again = campaign(
        jax.random.PRNGKey(7), stiffnesses=[0.68, 0.87], conditions=["d2", "none"],
        n_trials=2, protocol_overrides=SHORT, features_fn=provisional_features,
        batch_size=5, progress=False, directions=["longitudinal"],
    ).dataset
    np.testing.assert_array_equal(
        again.prominence.sel(direction="longitudinal").values,
        small.dataset.prominence.sel(direction="longitudinal").values,
    )


def test_netcdf_round_trip_and_schema_errors(small, tmp_path):
    path = tmp_path / "campaign.nc"
    save_campaign(small.dataset, path)
    back = load_campaign(path)
    np.testing.assert_array_equal(back.prominence.values, small.dataset.prominence.values)
    assert back.valid.dtype == bool
    assert list(back.direction.values) == ["lateral", "longitudinal"]
    bad = small.dataset.copy()
    bad.attrs["schema_version"] = 2
    with pytest.raises(ValueError, match=r"campaign.attrs.schema_version: expected 1, got 2"):
        save_campaign(bad, tmp_path / "bad.nc")
    bad.attrs["schema_version"] = 1
    bad.attrs["schema"] = "other"
    bad.to_netcdf(tmp_path / "bad.nc", engine="h5netcdf")
    with pytest.raises(ValueError, match=r"campaign.attrs.schema: expected 'jaxpalp.campaign'"):
        load_campaign(tmp_path / "bad.nc")
    with pytest.raises(ValueError, match="campaign.prominence"):
        check_campaign(small.dataset.drop_vars("prominence"))


def test_bad_arguments_name_the_field():
    key = jax.random.PRNGKey(0)
    with pytest.raises(ValueError, match="campaign.conditions"):
        campaign(key, conditions=["d3"], features_fn=provisional_features)
    with pytest.raises(ValueError, match="campaign.n_trials"):
        campaign(key, n_trials=0, features_fn=provisional_features)
    with pytest.raises(ValueError, match="Probe.stiffness"):
        campaign(key, stiffnesses=[0.5], n_trials=1, conditions=["none"],
                 features_fn=provisional_features, protocol_overrides=SHORT)
    with pytest.raises(ValueError, match="campaign.directions"):
        campaign(key, directions=["up"], features_fn=provisional_features)
