"""The survey's offset protocol on a rig: ``jaxpalp calibrate --protocol offsets`` (the
simulated rig, table model, a small phantom map, one stiffness level, every 10th offset,
2 trials) into an offset campaign, killed and resumed (the same windows), then ``jaxpalp
fit --offsets`` (per-cell moments against numpy from the campaign's windows), the model
taken by the survey; and the bad inputs (exit 2, named)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hw.runlog import load_recording, read_log
from hw.simrig import SimRig
from jaxpalp.cli import main
from jaxpalp.grid import DIRECTIONS
from jaxpalp.lab.phantom_map import default_map, from_dict, save_map
from jaxpalp.sim.offset_campaign import load_offset_observations

PROTOCOL = ["--protocol", "offsets:2,10", "--stiffness", "0.76", "--sim-model", "table",
            "--no-progress"]


def _map(tmp, name, **kw):
    d = default_map().to_dict()
    d.update(name="offset-test", origin_mm=[0.0, 0.0], size_mm=[200.0, 180.0],
             nodules=[{"x_mm": 50.0, "y_mm": 90.0, "depth_mm": 4.0, "diameter_mm": 16.0,
                       "label": "d4"}],
             empty_sites=[{"x_mm": 140.0, "y_mm": 90.0, "label": "none"}], sweep_lines=[])
    d.update(kw)
    save_map(from_dict(d), tmp / name)
    return str(tmp / name)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """An uninterrupted campaign and one killed at its 7th sweep then resumed."""
    tmp = tmp_path_factory.mktemp("offsets")
    phantom = _map(tmp, "map.json")
    base = ["calibrate", "--phantom", phantom, *PROTOCOL]
    assert main([*base, "--log", str(tmp / "log"), "--out", str(tmp / "camp.nc")]) == 0
    sweep, calls = SimRig.sweep, []

    def killed(self, command):
        calls.append(command.sequence)
        if len(calls) == 7:
            raise KeyboardInterrupt
        return sweep(self, command)

    mp = pytest.MonkeyPatch()
    mp.setattr(SimRig, "sweep", killed)
    try:
        assert main([*base, "--log", str(tmp / "killed")]) == 130
    finally:
        mp.undo()
    assert main(["calibrate", "--log", str(tmp / "killed"), "--resume", "--no-progress",
                 "--out", str(tmp / "resumed.nc")]) == 0
    return tmp


def test_the_campaign_holds_the_windows_of_every_sweep(runs):
    header, records, _ = read_log(runs / "log")
    plan = header["plan"]
    sweeps = [r for r in records if r["type"] == "sweep"]
    assert plan["design"] == "offsets:2,10" and len(sweeps) == len(plan["sweeps"]) == 18
    obs = load_offset_observations(runs / "camp.nc")
    n_rows = sum(sum(w["covered"]) for w in (r["windows"] for r in sweeps))
    assert obs.f_n.size == n_rows > 0
    # lateral offsets -24, 16, 56 from the nodule at x 50; longitudinal |u| 0, 20
    lat = obs.direction == 0
    assert sorted(set(obs.offset_mm[lat & (obs.kind == 0)])) == [-24.0, 16.0, 56.0]
    assert sorted(set(obs.offset_mm[~lat & (obs.kind == 0)])) == [0.0, 20.0]
    # one window, independently: the highest profile value within +-6 mm of its query
    from jaxpalp.signal.peaks import line_profile

    r = next(r for r in sweeps if r["cell"]["condition"] == "d4")
    prof = line_profile(load_recording(runs / "log", r["recording"]))
    s, v = np.asarray(prof.s_mm), np.asarray(prof.residual_n)
    ok = np.asarray(prof.valid)
    q = r["windows"]["query_mm"][0]
    inside = ok & (np.abs(s - q) <= 6.0)
    assert r["windows"]["f_n"][0] == pytest.approx(float(v[inside].max()), rel=1e-6)
    assert r["windows"]["delta_mm"][0] == pytest.approx(
        float(s[inside][np.argmax(v[inside])] - q), abs=1e-4)


def test_the_live_view_plots_the_windows_against_the_offset(runs):
    import shutil

    from hw.view import ViewServer, state
    from hw.view.state import read_snapshot

    st = state(read_snapshot(runs / "log"), runs / "log", False)
    obs = load_offset_observations(runs / "camp.nc")
    assert st["kind"] == "calibration" and len(st["windows"]) == obs.f_n.size
    assert sorted(w["f_n"] for w in st["windows"]) == sorted(obs.f_n.tolist())
    chromium = shutil.which("chromium")
    if chromium is None:
        pytest.skip("chromium is not installed")
    from playwright.sync_api import sync_playwright

    with ViewServer(runs / "log", 0) as srv, sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=chromium)
        page = b.new_page()
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(srv.url)
        page.wait_for_selector("#distributions circle.window", timeout=10000)
        assert len(page.query_selector_all("circle.window")) == int((obs.kind == 0).sum())
        assert len(page.query_selector_all("line.background")) == 2
        assert errors == []
        b.close()


def test_a_killed_campaign_resumes_to_the_same_windows(runs):
    _, records, _ = read_log(runs / "killed")
    seqs = [r["sequence"] for r in records if r["type"] == "sweep"]
    assert sorted(seqs) == list(range(18)) and len(set(seqs)) == 18  # none twice or lost
    assert [r["cause"] for r in records if r["type"] == "abort"] == ["interrupted"]
    a, b = load_offset_observations(runs / "camp.nc"), load_offset_observations(
        runs / "resumed.nc")
    for f in ("direction", "stiffness", "depth_mm", "offset_mm", "kind", "f_n", "delta_mm"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)


def test_fit_offsets_moments_equal_numpy_and_the_survey_takes_it(runs, capsys):
    out = runs / "offsets.nc"
    assert main(["fit", "--offsets", str(runs / "camp.nc"), "--out", str(out)]) == 0
    assert "schema jaxpalp.offset_model" in capsys.readouterr().out
    from models.offset import load_offset_table

    t = load_offset_table(out)
    obs = load_offset_observations(runs / "camp.nc")
    z = np.log(np.maximum(obs.f_n, 0.0) + 0.01)
    assert list(t.stiffnesses) == [0.76] and list(t.depths_mm) == [4.0]
    for di, d in enumerate(DIRECTIONS):
        sel = (obs.direction == di) & (obs.kind == 0)
        us = np.unique(obs.offset_mm[sel])
        np.testing.assert_array_equal(t.offsets_mm[d], us)
        means = np.array([z[sel & (obs.offset_mm == u)].mean() for u in us])
        sds = np.array([z[sel & (obs.offset_mm == u)].std(ddof=1) for u in us])
        np.testing.assert_allclose(t.z_mean[d][0, 0], means, rtol=1e-12)
        # the sd shrunk halfway to its 3-point median over the offsets, floored at 0.12
        pad = np.concatenate([sds[:1], sds, sds[-1:]])
        med = np.median(np.stack([pad[:-2], pad[1:-1], pad[2:]]), axis=0)
        np.testing.assert_allclose(t.z_sd[d][0, 0], np.maximum(0.5 * (sds + med), 0.12),
                                   rtol=1e-12)
        bg = z[(obs.direction == di) & (obs.kind == 2)]
        assert t.bg_mean[di, 0] == pytest.approx(bg.mean(), rel=1e-12)
        assert t.bg_sd[di, 0] == pytest.approx(max(bg.std(ddof=1), 0.12), rel=1e-12)
    assert t.meta["source"] == f"jaxpalp fit --offsets {runs / 'camp.nc'}"
    # what `jaxpalp survey --model` builds from it
    from jaxpalp.cli.survey import _surveyor

    s = _surveyor({"model": str(out), "area": (0.0, 40.0, 0.0, 30.0), "cell_mm": 2.0,
                   "expected_nodules": 1.0, "budget_s": None})
    assert s.next().line is not None


def test_collect_writes_the_partial_offset_campaign(runs, tmp_path, capsys):
    import shutil

    log = tmp_path / "log"
    shutil.copytree(runs / "log", log)
    lines = (log / "records.jsonl").read_text().splitlines()
    (log / "records.jsonl").write_text("\n".join(lines[:5]) + "\n")
    assert main(["calibrate", "--log", str(log), "--collect", "--out",
                 str(tmp_path / "c.nc")]) == 0
    assert "of 5 of 18 sweeps" in capsys.readouterr().out
    n = sum(sum(json.loads(ln)["windows"]["covered"]) for ln in lines[:5])
    assert load_offset_observations(tmp_path / "c.nc").f_n.size == n


@pytest.mark.parametrize("what, match", [
    ("no-nodules", "the offset protocol sweeps lines at offsets from nodules"),
    ("no-empty", "the offset protocol needs the background"),
    ("no-none", "the offset protocol needs the background"),
    ("bad-protocol", "'offsets[:T[,E]]' (T, E >= 1)"),
    ("length", "--length: the offset protocol's sweeps are 108 mm"),
    ("fit-campaign", "schema: expected 'jaxpalp.offset_campaign'"),
    ("fit-both", "--offsets: fits the offset campaign alone"),
])
def test_bad_inputs_exit_2_with_a_clear_message(tmp_path, capsys, what, match):
    args = ["calibrate", "--phantom", _map(tmp_path, "m.json"), *PROTOCOL, "--dry-run"]
    if what == "no-nodules":
        args[2] = _map(tmp_path, "n.json", nodules=[])
    elif what == "no-empty":
        args[2] = _map(tmp_path, "e.json", empty_sites=[])
    elif what == "no-none":
        args += ["--conditions", "d4"]
    elif what == "bad-protocol":
        args[4] = "offsets:0"
    elif what == "length":
        args += ["--length", "120"]
    elif what == "fit-campaign":
        import xarray as xr

        xr.Dataset(attrs={"schema": "jaxpalp.campaign"}).to_netcdf(tmp_path / "c.nc",
                                                                   engine="h5netcdf")
        args = ["fit", "--offsets", str(tmp_path / "c.nc"), "--out", str(tmp_path / "o.nc")]
    else:
        args = ["fit", "cal.csv", "--offsets", "c.nc", "--out", str(tmp_path / "o.nc")]
    assert main(args) == 2
    assert match in capsys.readouterr().err
    assert not (tmp_path / "o.nc").exists()


def test_dry_run_prints_the_plan_and_the_shipped_map_fits_the_workspace(tmp_path, capsys):
    from hw.calibrate import check_plan_safety
    from hw.safety import DEFAULT_SAFETY as S
    from jaxpalp.lab.calibration_design import make_plan
    from jaxpalp.lab.calibration_plan import format_duration
    from jaxpalp.sim.offset_campaign import CAL_STIFFNESSES

    assert main(["calibrate", "--phantom", _map(tmp_path, "m.json"), *PROTOCOL,
                 "--dry-run"]) == 0
    out = capsys.readouterr().out
    plan = make_plan(from_dict(json.loads((tmp_path / "m.json").read_text())),
                     "offsets:2,10", stiffnesses=[0.76],
                     workspace_mm=(S.x_range_mm, S.y_range_mm))
    # 3 lateral offsets x 2 trials + 4 background; 2 longitudinal x 2 + 4
    assert "18 sweeps (10 lateral, 8 longitudinal)" in out
    assert f"estimated rig time: {format_duration(plan.estimate_s())}" in out
    assert "lateral offsets (mm): -24, 16, 56" in out
    assert "longitudinal offsets (mm): 0, 20" in out
    # the full protocol on the shipped map: every line on the phantom and in the workspace
    full = make_plan(default_map(), "offsets", stiffnesses=CAL_STIFFNESSES,
                     workspace_mm=(S.x_range_mm, S.y_range_mm))
    check_plan_safety(full, S)
    assert len(full) == 4 * (4 * (21 + 13) * 8 + 2 * 2 * 8)
    assert {s.length_mm for s in full.sweeps} == {108.0}
    for s in full.sweeps:
        x, y, _ = default_map().targets()[s.target]
        along = y - s.start_mm[1] if s.direction == "lateral" else s.start_mm[0] - x
        assert 24.0 <= along <= 80.0
        u = s.start_mm[0] - x if s.direction == "lateral" else abs(s.start_mm[1] - y)
        if s.condition == "none":
            assert u == pytest.approx(0.0)
        else:
            from jaxpalp.sim.offset_campaign import OFFSETS_MM

            assert min(abs(u - v) for v in OFFSETS_MM[s.direction]) < 1e-9
