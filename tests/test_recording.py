"""SweepRecording: validation at the boundary and lossless netCDF / NumPy / CSV I/O."""

from __future__ import annotations

import jax
import numpy as np
import pytest
import xarray as xr

from jaxpalp import recording as R
from jaxpalp.recording import (
    DEFAULT_TAXEL_POSITIONS_MM,
    SweepRecording,
    load_csv_dir,
    load_netcdf,
    load_npz,
    save_csv_dir,
    save_netcdf,
    save_npz,
    stack_recordings,
)


def _arrays(seed=0, duration_s=4.0, tactile=True, indentation=True):
    """Random streams at the declared rates on one clock (jittered start per stream)."""
    rng = np.random.default_rng(seed)
    nf = int(duration_s * 10_000)
    ft = 0.5 + np.arange(nf) / 10_000.0
    pt = 0.5 + np.arange(int(duration_s * 50)) / 50.0
    kw = dict(
        direction="lateral",
        stiffness=0.68,
        force_time=ft,
        force=2.0 + 0.1 * rng.standard_normal(nf),
        position_time=pt,
        x=np.full(pt.size, 10.0) + 0.01 * rng.standard_normal(pt.size),
        y=30.0 * (pt - pt[0]),
    )
    if indentation:
        kw["indentation"] = 25.0 + 0.01 * rng.standard_normal(nf)
    if tactile:
        tt = 0.5 + np.arange(int(duration_s * 20)) / 20.0
        kw["tactile_time"] = tt
        kw["tactile"] = rng.uniform(0.0, 0.5, (tt.size, 7))
    return kw


def test_from_arrays_holds_the_streams_and_defaults():
    kw = _arrays()
    rec = SweepRecording.from_arrays(**kw, tissue_id="ecoflex-A", extra={"depth_mm": 4.0})
    np.testing.assert_array_equal(rec.force, kw["force"])
    np.testing.assert_array_equal(rec.tactile, kw["tactile"])
    np.testing.assert_array_equal(rec.taxel_positions, DEFAULT_TAXEL_POSITIONS_MM)
    assert rec.direction == "lateral" and float(rec.stiffness) == 0.68
    assert float(rec.commanded_indentation_mm) == 25.0  # lateral default (paper)
    np.testing.assert_array_equal(rec.commanded_start_mm, [kw["x"][0], kw["y"][0]])
    assert rec.extra == (("depth_mm", 4.0),)
    assert rec.n_taxel == 7 and rec.has_tactile
    long = SweepRecording.from_arrays(**{**kw, "direction": "longitudinal"})
    assert float(long.commanded_indentation_mm) == 4.0


def test_default_taxel_layout_is_a_hexagonal_ring_of_six_around_a_centre():
    p = DEFAULT_TAXEL_POSITIONS_MM
    assert p.shape == (7, 2)
    np.testing.assert_allclose(p[0], [0.0, 0.0])
    r = np.hypot(p[1:, 0], p[1:, 1])
    np.testing.assert_allclose(r, R.DEFAULT_TAXEL_PITCH_MM, rtol=1e-12)
    # neighbours in the ring are one pitch apart too (a hexagon)
    d = np.hypot(*(p[1:] - np.roll(p[1:], 1, axis=0)).T)
    np.testing.assert_allclose(d, R.DEFAULT_TAXEL_PITCH_MM, rtol=1e-12)
    with pytest.raises(ValueError):
        p[0, 0] = 1.0


@pytest.mark.parametrize("tactile", [True, False])
def test_netcdf_round_trip_is_lossless(tmp_path, tactile):
    kw = _arrays(seed=1, tactile=tactile, indentation=tactile)
    kw["force"][[10, 5000]] = np.nan  # isolated missing samples survive the trip
    rec = SweepRecording.from_arrays(
        **kw, tissue_id="phantom-3", extra={"depth_mm": 6.0, "nodule": True, "note": "a"}
    )
    path = tmp_path / "sweep.nc"
    save_netcdf(rec, path)
    back = load_netcdf(path)
    assert back == rec
    assert back.extra == rec.extra and isinstance(dict(back.extra)["nodule"], bool)
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        assert ds.attrs["schema"] == R.RECORDING_SCHEMA
        assert int(ds.attrs["schema_version"]) == R.RECORDING_SCHEMA_VERSION
        assert ds["force_n"].attrs["units"] == "N"
        # the file h5netcdf's own API writes is the one xarray's writer would: same dims,
        # variables, values (NaN kept), attributes
        xr.testing.assert_identical(ds.load(), R.to_xarray(rec))
    ref = tmp_path / "xarray.nc"
    R.to_xarray(rec).to_netcdf(ref, engine="h5netcdf")
    assert load_netcdf(ref) == rec  # and a file xarray wrote reads back the same


def test_npz_and_csv_round_trips(tmp_path):
    rec = SweepRecording.from_arrays(**_arrays(seed=2), tissue_id="t", extra={"k": 1})
    save_npz(rec, tmp_path / "s.npz")
    assert load_npz(tmp_path / "s.npz") == rec
    save_csv_dir(rec, tmp_path / "csv")
    assert sorted(p.name for p in (tmp_path / "csv").iterdir()) == [
        "force.csv", "metadata.json", "position.csv", "tactile.csv", "taxels.csv"]
    assert load_csv_dir(tmp_path / "csv") == rec


def test_csv_written_by_hand_in_the_documented_layout(tmp_path):
    """A lab's own export: minimal metadata, no tactile, no indentation."""
    t = np.arange(20_000) / 10_000.0
    pt = np.arange(100) / 50.0
    d = tmp_path / "lab"
    d.mkdir()
    np.savetxt(d / "force.csv", np.stack([t, np.sin(t)], 1), delimiter=",",
               header="time_s,force_n", comments="")
    np.savetxt(d / "position.csv", np.stack([pt, 0 * pt, 30 * pt], 1), delimiter=",",
               header="time_s,x_mm,y_mm", comments="")
    (d / "metadata.json").write_text(
        '{"schema": "jaxpalp.sweep_recording", "schema_version": 1, '
        '"direction": "longitudinal", "stiffness_nm_per_rad": 0.76}')
    rec = load_csv_dir(d)
    assert rec.direction == "longitudinal" and rec.tactile is None
    np.testing.assert_allclose(rec.force, np.sin(t), rtol=1e-15)


def test_recording_is_a_pytree_and_stacks_for_vmap():
    recs = []
    for s, k in ((0, 0.65), (1, 0.8), (2, 0.94)):
        kw = _arrays(seed=s, duration_s=2.0)
        kw["stiffness"] = k
        recs.append(SweepRecording.from_arrays(**kw))
    batch = stack_recordings(recs)
    assert batch.force.shape == (3, 20_000) and batch.tactile.shape == (3, 40, 7)
    np.testing.assert_array_equal(batch.stiffness, [0.65, 0.8, 0.94])
    means = jax.vmap(lambda r: r.force.mean())(batch)
    np.testing.assert_allclose(means, [r.force.mean() for r in recs], rtol=1e-5)
    leaves, tree = jax.tree_util.tree_flatten(recs[0])
    assert jax.tree_util.tree_unflatten(tree, leaves) == recs[0]


def test_stack_rejects_mismatched_recordings():
    a = SweepRecording.from_arrays(**_arrays(seed=0, duration_s=2.0))
    b = SweepRecording.from_arrays(**_arrays(seed=0, duration_s=3.0))
    with pytest.raises(ValueError, match=r"recordings\[1\]\.force_time: expected shape"):
        stack_recordings([a, b])
    c = SweepRecording.from_arrays(**{**_arrays(seed=0, duration_s=2.0),
                                      "direction": "longitudinal"})
    with pytest.raises(ValueError, match=r"recordings\[1\]\.direction"):
        stack_recordings([a, c])
    with pytest.raises(ValueError, match="recordings: expected at least one"):
        stack_recordings([])


def _bad(**changes):
    kw = _arrays(seed=3, duration_s=2.0)
    kw.update(changes)
    return kw


@pytest.mark.parametrize(
    "changes, match",
    [
        (dict(direction="diagonal"), r"direction: expected one of \('lateral', 'longitudinal'\)"),
        (dict(stiffness=1.2), r"stiffness: expected a stiffness in the probe's range"),
        (dict(stiffness=float("nan")), r"stiffness: expected a finite number"),
        (dict(force_time=np.arange(20_000)[::-1] / 1e4), r"force_time: expected strictly"),
        (dict(force_time=np.arange(20_000) / 5e3), r"force_time: expected a sampling rate of "
                                                   r"10000 Hz .*wrong rate"),
        (dict(position_time=0.5 + np.arange(100) / 40.0), r"position_time: expected a "
                                                          r"sampling rate of 50 Hz"),
        (dict(tactile_time=0.5 + np.arange(40) / 25.0), r"tactile_time: expected a sampling "
                                                        r"rate of 20 Hz"),
        (dict(force=np.zeros(10)), r"force: expected shape \(20000,\) to match force_time"),
        (dict(x=np.full(100, np.inf)), r"x: expected finite values, found inf"),
        (dict(tactile=np.zeros((40, 5))), r"taxel_positions: expected an array of shape "
                                          r"\(5, 2\)"),
        (dict(taxel_positions=np.zeros((6, 2))), r"taxel_positions: expected shape \(7, 2\)"),
        (dict(tactile_time=None), r"tactile_time: expected timestamps"),
        (dict(tactile_offset=1.0), r"unknown metadata \['tactile_offset'\]"),
        (dict(commanded_speed_mm_per_s=-1.0), r"commanded_speed_mm_per_s: expected a positive"),
        (dict(tissue_id=3), r"tissue_id: expected a str"),
        (dict(extra={"a": [1]}), r"extra\['a'\]: expected a str, int, float or bool"),
    ],
)
def test_bad_input_names_the_field_and_the_expectation(changes, match):
    with pytest.raises(ValueError, match=match):
        SweepRecording.from_arrays(**_bad(**changes))


def test_too_short_and_too_many_nans_are_errors():
    kw = _arrays(seed=4, duration_s=0.5)
    with pytest.raises(ValueError, match=r"force_time: expected a recording of at least 1.0 s.*"
                                         r"too short"):
        SweepRecording.from_arrays(**kw)
    kw = _arrays(seed=4, duration_s=2.0)
    kw["force"][:300] = np.nan  # 1.5 %
    with pytest.raises(ValueError, match=r"force: expected at most 1% missing \(NaN\) "
                                         r"samples, found 1.50%"):
        SweepRecording.from_arrays(**kw)
    kw = _arrays(seed=4, duration_s=2.0)
    kw["force"][:200] = np.nan  # exactly 1 % is allowed: kept as NaN, processed later
    rec = SweepRecording.from_arrays(**kw)
    assert np.isnan(rec.force).sum() == 200
    kw = _arrays(seed=4, duration_s=2.0)
    kw["position_time"] = kw["position_time"] + 5.0
    with pytest.raises(ValueError, match=r"position_time: expected to overlap force_time"):
        SweepRecording.from_arrays(**kw)


def test_files_with_the_wrong_schema_are_rejected(tmp_path):
    rec = SweepRecording.from_arrays(**_arrays(seed=5, duration_s=2.0))
    ds = R.to_xarray(rec)
    ds.attrs["schema_version"] = 99
    with pytest.raises(ValueError, match=r"schema_version: expected 1, got 99"):
        R.from_xarray(ds)
    ds.attrs["schema"] = "other"
    with pytest.raises(ValueError, match=r"schema: expected 'jaxpalp.sweep_recording'"):
        R.from_xarray(ds)
    save_csv_dir(rec, tmp_path / "c")
    (tmp_path / "c" / "position.csv").write_text("time,x,y\n0,0,0\n")
    with pytest.raises(ValueError, match=r"position.csv: expected header time_s,x_mm,y_mm"):
        load_csv_dir(tmp_path / "c")
