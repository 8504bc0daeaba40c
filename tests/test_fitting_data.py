"""Calibration inputs (fitting.data, models.calibration): campaign Dataset and tidy CSV."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from fitting.data import (
    CSV_COLUMNS,
    from_campaign,
    load_calibration,
    read_csv,
    synthetic_campaign,
    write_csv,
)
from models import validate

DS = synthetic_campaign(jax.random.PRNGKey(3), n_trials=4)


def test_synthetic_campaign_follows_the_schema_and_converts_to_long_form():
    assert DS.attrs["schema"] == "jaxpalp.campaign" and DS.attrs["schema_version"] == 1
    assert DS["prominence"].dims == ("direction", "stiffness", "condition", "trial")
    assert DS["prominence"].shape == (2, 15, 5, 4)
    assert list(DS["condition"].values) == ["d2", "d4", "d6", "d8", "none"]
    assert float(DS["prominence"].min()) >= 0.0  # prominences are non-negative
    cal = from_campaign(DS)
    assert len(cal) == 2 * 15 * 5 * 4 and cal.synthetic
    i = (1, 7, 2, 3)  # longitudinal, K = 0.73, d6, trial 3
    m = ((cal.direction == "longitudinal") & np.isclose(cal.stiffness_nm_per_rad, 0.73)
         & (cal.depth_mm == 6.0))
    assert float(DS["prominence"].values[i]) in cal.prominence_n[m]
    assert int(np.isnan(cal.depth_mm).sum()) == 2 * 15 * 4


def test_campaign_invalid_trials_are_excluded_and_reported():
    ds = DS.copy(deep=True)
    ds["valid"][0, 0, 0, 0] = False
    cal = from_campaign(ds)
    assert len(cal) == 599
    assert any("1 trial(s) marked invalid" in n for n in cal.exclusions)
    ds.attrs["schema_version"] = 2
    with pytest.raises(ValueError, match="schema_version: expected 1, got 2"):
        from_campaign(ds)


def test_csv_round_trip(tmp_path):
    cal = from_campaign(DS)
    write_csv(cal, tmp_path / "cal.csv")
    header = (tmp_path / "cal.csv").read_text().splitlines()[0]
    assert header == ",".join(CSV_COLUMNS)
    back = load_calibration(tmp_path / "cal.csv")
    np.testing.assert_array_equal(back.direction, cal.direction)
    np.testing.assert_array_equal(back.depth_mm, cal.depth_mm)  # NaN <-> empty
    np.testing.assert_allclose(back.prominence_n, cal.prominence_n, rtol=0, atol=0)
    np.testing.assert_allclose(back.stiffness_nm_per_rad, cal.stiffness_nm_per_rad)


def _csv(tmp_path, text):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    return p


GOOD = "lateral,0.68,4,0.5\n" * 3


@pytest.mark.parametrize(
    "text, match",
    [
        ("direction,stiffness_nm_per_rad,prominence_n\nlateral,0.7,0.5\n",
         r"missing \['depth_mm'\]"),
        ("direction,stiffness_nm_per_rad,depth_mm,prominence_n,trial\n" + GOOD.replace(
            "\n", ",1\n"), r"unknown \['trial'\]"),
        ("direction,stiffness_nm_per_rad,depth_mm,prominence_n\n" + GOOD + "lateral,0.68,4,-0.1\n",
         r"prominence_n: expected finite prominences >= 0 N, got -0.1 \(row 3"),
        ("direction,stiffness_nm_per_rad,depth_mm,prominence_n\n" + GOOD + "lateral,0.68,4,nan\n",
         "prominence_n: expected finite"),
        ("direction,stiffness_nm_per_rad,depth_mm,prominence_n\n" + GOOD + "lateral,1.2,4,0.5\n",
         r"stiffness_nm_per_rad: expected a stiffness in the probe's range \[0.65, 0.94\]"),
        ("direction,stiffness_nm_per_rad,depth_mm,prominence_n\n" + GOOD + "sideways,0.7,4,0.5\n",
         "direction: expected one of"),
        ("direction,stiffness_nm_per_rad,depth_mm,prominence_n\n" + GOOD + "lateral,0.7,deep,0.5\n",
         r"line 5: depth_mm: expected a number \(or empty for no nodule\), got 'deep'"),
        ("direction,stiffness_nm_per_rad,depth_mm,prominence_n\n", "expected calibration rows"),
    ],
)
def test_bad_csv_raises_naming_what_is_wrong(tmp_path, text, match):
    with pytest.raises(ValueError, match=match):
        read_csv(_csv(tmp_path, text))


def test_thin_cells_are_excluded_and_reported():
    d = ["lateral"] * 5 + ["longitudinal"] * 2
    k = [0.68] * 7
    depth = [4.0, 4.0, 4.0, np.nan, np.nan, 2.0, 2.0]
    with pytest.warns(UserWarning, match="fewer than the 3"):
        cal = validate(d, k, depth, [0.5] * 7)
    assert len(cal) == 3
    assert sorted(cal.exclusions) == [
        "excluded lateral K=0.68 Nm/rad none: 2 trial(s), fewer than the 3 a density needs",
        "excluded longitudinal K=0.68 Nm/rad d2: 2 trial(s), fewer than the 3 a density needs",
    ]


def test_other_files_raise(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_calibration(tmp_path / "none.csv")
    p = tmp_path / "cal.txt"
    p.write_text("x")
    with pytest.raises(ValueError, match=r"expected a .csv"):
        load_calibration(p)
