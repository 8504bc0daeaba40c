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
    position_fit_of,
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



# -- the lateral tactile bias ---------------------------------------------------------------


def _tactile_campaign(seed=3):
    """A synthetic campaign whose lateral x_n carry a known bias per shift (the nodule at
    x_c, the line at x_c + shift, the estimate x_c + e(shift) + noise)."""
    from fitting.data import synthetic_campaign

    ds = synthetic_campaign(jax.random.PRNGKey(seed), n_trials=25)
    rng = np.random.default_rng(seed)
    t = np.arange(25)
    shift = np.stack([5.0 * (t // 5), 0.0 * t])
    bias = {0.0: -0.8, 5.0: 1.2, 10.0: 1.7, 15.0: 2.2, 20.0: 2.3}
    shape = ds["prominence"].shape  # (direction, stiffness, condition, trial)
    depth = ds["depth_mm"].values
    x_c = np.where(np.isfinite(depth), 30.0 + 10.0 * np.arange(depth.size), np.nan)
    nodule_x = np.broadcast_to(x_c[None, None, :, None], shape).copy()
    e = np.vectorize(bias.get)(shift)[:, None, None, :]
    ds = ds.assign(shift_mm=(("direction", "trial"), shift))
    ds["nodule_x_mm"] = (ds["prominence"].dims, nodule_x)
    ds["x_n_mm"] = (ds["prominence"].dims, nodule_x + e + 0.1 * rng.standard_normal(shape))
    return ds, bias


def test_tactile_bias_per_shift_against_numpy():
    from fitting.position import fit_tactile_bias

    ds, bias = _tactile_campaign()
    fit = fit_campaign_position(ds)
    lat = ds.sel(direction="lateral")
    err = (lat["x_n_mm"] - lat["nodule_x_mm"]).transpose("condition", "stiffness", "trial")
    ok = np.isfinite(err.values) & lat["valid"].transpose(
        "condition", "stiffness", "trial").values.astype(bool)
    shift = lat["shift_mm"].values
    want = []
    for s in sorted(bias):
        m = ok & (shift == s)[None, None, :]
        want.append((err.values[m].mean() - s, err.values[m].mean(), err.values[m].std(ddof=1)))
    want.sort()
    np.testing.assert_allclose(fit.tactile_u_mm, [w[0] for w in want], atol=1e-9)
    np.testing.assert_allclose(fit.tactile_error_mm, [w[1] for w in want], atol=1e-9)
    np.testing.assert_allclose(fit.tactile_sd_mm, [w[2] for w in want], atol=1e-9)
    np.testing.assert_allclose(sorted(fit.tactile_error_mm), sorted(bias.values()), atol=0.03)
    assert fit.meta["tactile_sweeps"] == int(ok.sum())
    # the document round trip keeps it; a campaign without shifts has none
    back = position_fit_from_dict(position_fit_to_dict(fit))
    assert back.tactile_correction() == fit.tactile_correction()
    assert fit_tactile_bias(ds.drop_vars("shift_mm")) is None
    one = ds.assign(shift_mm=(("direction", "trial"), np.zeros((2, 25))))
    assert fit_tactile_bias(one) is None  # one shift: no curve
    assert fit_campaign_position(one).tactile_correction() == ()


def test_pipeline_subtracts_the_tactile_bias_curve_from_a_lateral_sweep():
    from jaxpalp import signal
    from jaxpalp.signal.tactile_correction import corrected_offset
    from jaxpalp.sim import ecoflex_phantom, lateral_protocol, simulate_sweep, vlm_probe

    rec = simulate_sweep(jax.random.PRNGKey(0), ecoflex_phantom(nodule_depth_mm=[4.0],
                                                                nodule_x_mm=[0.0],
                                                                nodule_y_mm=[0.0]),
                         vlm_probe(0.8), lateral_protocol(), (10.0, -60.0))
    c = signal.tactile_correction([-17.0, -8.0, -1.0], [2.2, 1.7, -0.8])
    raw = signal.process(rec)
    got = signal.process(rec, signal.SignalParams(tactile_x_correction=c))
    u = float(raw.x_n - raw.probe_x)
    want = float(raw.probe_x) + u - float(np.interp(u, c[0], c[1]))
    assert float(got.x_n) == pytest.approx(want, abs=1e-4)
    assert float(got.y_n) == float(raw.y_n) and float(got.prominence) == float(raw.prominence)
    assert float(corrected_offset(jnp.float32(u), ())) == pytest.approx(u)


@pytest.mark.parametrize("c, match", [
    (((0.0,), (1.0,)), "length >= 2"),
    (((0.0, 1.0), (1.0,)), "length >= 2"),
    (((1.0, 0.0), (1.0, 2.0)), "strictly increasing"),
    (((0.0, np.nan), (1.0, 2.0)), "finite"),
    ("bad", "expected"),
])
def test_bad_tactile_corrections_are_refused(c, match):
    from jaxpalp.signal.tactile_correction import check_tactile_correction

    with pytest.raises(ValueError, match=match):
        check_tactile_correction(c)


def test_a_curve_of_mismatched_lengths_and_a_partial_fit_are_refused():
    from jaxpalp import signal

    with pytest.raises(ValueError, match="as many errors as knots"):
        signal.tactile_correction([0.0, 1.0], [1.0])
    fit = fit_campaign_position(_tactile_campaign()[0])
    with pytest.raises(ValueError, match="together, or none"):
        PositionFit(fit.depths_mm, fit.stiffnesses, fit.x_offset_mm, fit.x_sd_mm,
                    tactile_u_mm=fit.tactile_u_mm)


def test_palpate_hands_the_models_tactile_curve_to_the_pipeline(monkeypatch, tmp_path):
    import functools

    import hw.runner
    from jaxpalp import signal
    from jaxpalp.cli import main
    from jaxpalp.cli.tables import load_tables, signal_params_for
    from models import load_default

    shipped = load_tables("fitted", None, "nodule")
    params = signal_params_for(shipped)
    want = position_fit_of(load_default("nodule")).tactile_correction()
    assert params is not None and params.tactile_x_correction == want and len(want[0]) == 5
    assert signal_params_for(load_tables("synthetic", None, "start")) is None
    seen = {}

    def fake_run_session(rig, ctrl, log, **kw):
        seen.update(kw)
        raise SystemExit(0)

    monkeypatch.setattr(hw.runner, "run_session", fake_run_session)
    with pytest.raises(SystemExit):
        main(["palpate", "--rig", "sim", "--depth", "4", "--log", str(tmp_path / "s")])
    proc = seen["process"]
    assert isinstance(proc, functools.partial) and proc.func is signal.process
    assert proc.keywords["params"].tactile_x_correction == want
    assert seen["options"]["tactile_x_correction"] == [list(v) for v in want]
