"""A reduced calibration campaign on the simulated rig (table model: no simulator
compile): uninterrupted, killed at several points and resumed (the same campaign, sweep
for sweep), over ZeroMQ, from a partial log, and every refusal (nothing moved)."""

import dataclasses
import fcntl
import json
import warnings

import numpy as np
import pytest

from hw.calibrate import campaign_from_log, run_calibration
from hw.errors import RigProtocolError
from hw.rig import SweepCommand
from hw.runlog import RECORDS_FILE, RunLogWarning, read_log
from hw.safety import SafetyLimits
from hw.simrig import SimRig
from jaxpalp.cli import main
from jaxpalp.lab.calibration_design import make_plan
from jaxpalp.lab.phantom_map import default_map, to_sim_phantom
from jaxpalp.sim.campaign_io import load_campaign, quality_names, save_campaign

MAP = default_map()
# 2 stiffnesses x 5 conditions x 2 sites x 2 directions = 40 sweeps (the paper's 120 mm
# sweeps: the signal pipeline's programs are the ones other test files compile)
PLAN = make_plan(MAP, "sites:2,1", stiffnesses=[0.68, 0.87], seed=3)
PHANTOM = to_sim_phantom(MAP)


def sim_rig(seed=1, **kw):
    return SimRig(seed=seed, model="table", phantom=PHANTOM, **kw)


class Crash(Exception):
    """An injected crash (not a RigError: nothing logs it)."""


class CrashingRig:
    """A rig that crashes on its ``crash_at``-th sweep call (0-based), before sweeping."""

    def __init__(self, rig, crash_at):
        self.rig, self.crash_at, self.calls = rig, crash_at, 0

    def __getattr__(self, name):
        return getattr(self.rig, name)

    def sweep(self, command):
        if self.calls == self.crash_at:
            raise Crash(f"killed before sweep {command.sequence}")
        self.calls += 1
        return self.rig.sweep(command)


def same_campaign(a, b):
    for v in a.data_vars:
        np.testing.assert_array_equal(a[v].values, b[v].values, err_msg=v)
    for c in ("site", "repeat", "stiffness", "condition", "depth_mm"):
        np.testing.assert_array_equal(a[c].values, b[c].values, err_msg=c)


@pytest.fixture(scope="module")
def reference(shared_tmp):
    """The uninterrupted campaign, run once for all xdist workers (a file lock in their
    shared temporary directory; the run log is read-only to the tests)."""
    shared = shared_tmp
    log = shared / "calibrate-reference"
    with open(shared / "calibrate-reference.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (log / "done").exists():
            res = run_calibration(sim_rig(), PLAN, log, phantom=MAP, progress=False)
            assert (res.status, res.done, res.total) == ("completed", 40, 40)
            (log / "done").write_text("")
        fcntl.flock(lock, fcntl.LOCK_UN)
    return log, campaign_from_log(log)


def test_campaign_schema_cells_and_quality(reference, tmp_path):
    log, ds = reference
    assert ds.prominence.shape == (2, 2, 5, 2) and bool(ds.valid.all())
    assert list(ds.site.values[0]) == [0, 1] and list(ds.repeat.values[0]) == [0, 0]
    np.testing.assert_array_equal(ds.shift_mm.sel(direction="lateral"), [0.0, 5.0])
    assert sorted(ds.sequence.values.ravel()) == list(range(40))
    assert ds.quality.attrs["flag_meanings"].split()[0] == "no_peak"
    # every recording is the logged one and its features are the pipeline's on it
    _, records, _ = read_log(log)
    by_seq = {r["sequence"]: r for r in records if r["type"] == "sweep"}
    s = PLAN.sweeps[7]
    cell = ds.sel(direction=s.direction, stiffness=s.stiffness, condition=s.condition,
                  trial=s.trial)
    assert str(cell.recording.values) == by_seq[7]["recording"]["file"]
    from hw.runlog import load_recording
    from jaxpalp.signal import process

    f = process(load_recording(log, by_seq[7]["recording"]))
    assert float(cell.prominence) == float(np.float32(f.prominence))
    # nodules stand out from no nodule, lateral and longitudinal, at both levels
    med = ds.prominence.median("trial")
    assert bool((med.sel(condition="d2") > 3 * med.sel(condition="none")).all())
    # the file round trip, and fit's reader takes it
    save_campaign(ds, tmp_path / "c.nc")
    back = load_campaign(tmp_path / "c.nc")
    same_campaign(ds, back)
    from fitting.data import load_calibration

    cal = load_calibration(tmp_path / "c.nc", min_trials=1)
    assert len(cal) == 40 and not cal.exclusions


def test_killed_at_several_points_and_resumed_equals_the_uninterrupted_run(reference,
                                                                           tmp_path):
    _, ref = reference
    log = tmp_path / "killed"
    # kill before the first sweep, then after 7 and 9 more, then cut the last record line
    for crash_at in (0, 7, 9):
        with pytest.raises(Crash):
            run_calibration(CrashingRig(sim_rig(), crash_at), PLAN, log, phantom=MAP,
                            progress=False, resume=(log / "session.json").exists())
    _, records, _ = read_log(log)
    assert len([r for r in records if r["type"] == "sweep"]) == 16
    partial = campaign_from_log(log)
    assert int(partial.valid.sum()) == 16 and int((partial.sequence >= 0).sum()) == 16
    assert int(np.isnan(partial.prominence).sum()) == 24
    rp = log / RECORDS_FILE
    data = rp.read_bytes()
    rp.write_bytes(data[:-20])  # a crash while appending sweep 16's record
    (log / "sweeps" / "sweep_0039.nc").write_bytes(b"half a recording")  # orphan file
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        res = run_calibration(sim_rig(), PLAN, log, phantom=MAP, progress=False, resume=True)
    assert any(issubclass(x.category, RunLogWarning) for x in w)
    assert (res.status, res.done) == ("completed", 40)
    _, records, _ = read_log(log)
    seqs = [r["sequence"] for r in records if r["type"] == "sweep"]
    assert sorted(seqs) == list(range(40))  # nothing repeated, nothing lost
    assert [r["type"] for r in records].count("resume") == 3
    same_campaign(ref, campaign_from_log(log))
    # a completed campaign resumed again does nothing
    again = run_calibration(sim_rig(), PLAN, log, phantom=MAP, progress=False, resume=True)
    assert again.done == 40


def test_over_zeromq_equals_the_direct_rig(tmp_path):
    pytest.importorskip("zmq", reason="pyzmq (the 'rig' extra) is not installed")
    from hw.zmq import RigServer, ZmqRig

    plan = make_plan(MAP, "few-shot:6", stiffnesses=[0.68, 0.87], seed=3)
    srv = RigServer(sim_rig(), "tcp://127.0.0.1:*", idle_timeout_s=30.0,
                    heartbeat_s=0.05).start()
    try:
        with ZmqRig(srv.endpoint, timeout_s=10.0) as rig:
            net = run_calibration(rig, plan, tmp_path / "net", phantom=MAP, progress=False)
    finally:
        srv.stop()
    direct = run_calibration(sim_rig(), plan, tmp_path / "direct", phantom=MAP,
                             progress=False)
    assert net.status == direct.status == "completed"
    same_campaign(campaign_from_log(tmp_path / "direct"), campaign_from_log(tmp_path / "net"))


def test_safety_abort_stops_logs_and_is_retried_on_resume(tmp_path):
    plan = make_plan(MAP, "few-shot:2", stiffnesses=[0.68], seed=0)
    log = tmp_path / "abort"
    low = SafetyLimits(max_force_n=0.05)
    res = run_calibration(sim_rig(safety=low), plan, log, phantom=MAP, safety=low,
                          progress=False)
    assert res.status == "aborted" and res.abort["cause"] == "force_limit" and res.done == 0
    _, records, _ = read_log(log)
    assert [r["type"] for r in records] == ["abort"]
    res = run_calibration(sim_rig(), plan, log, phantom=MAP, progress=False, resume=True)
    assert (res.status, res.done) == ("completed", 2)


class MisbehavingRig:
    """A simulated rig that misbehaves in one way (``how``) and counts its stops."""

    def __init__(self, rig, how):
        self.rig, self.how, self.stops = rig, how, 0

    def __getattr__(self, name):
        return getattr(self.rig, name)

    def set_stiffness(self, k):
        got = self.rig.set_stiffness(k)
        return got + 0.05 if self.how == "stiffness" else got

    def sweep(self, command):
        if self.how == "ctrl-c":
            raise KeyboardInterrupt
        rec = self.rig.sweep(command)
        if self.how == "direction":
            other = "longitudinal" if command.direction == "lateral" else "lateral"
            rec = dataclasses.replace(rec, direction=other)
        return rec

    def stop(self):
        self.stops += 1
        return self.rig.stop()


def test_client_side_safety_abort_stops_the_rig(tmp_path):
    """Limits stricter on the client than on the rig: the campaign's own check aborts,
    and the rig is asked to stop (retract) once."""
    plan = make_plan(MAP, "few-shot:2", stiffnesses=[0.68], seed=0)
    rig = MisbehavingRig(sim_rig(), None)
    res = run_calibration(rig, plan, tmp_path / "log", phantom=MAP,
                          safety=SafetyLimits(max_force_n=0.05), progress=False)
    assert res.status == "aborted" and res.abort["cause"] == "force_limit"
    assert rig.stops == 1
    _, records, _ = read_log(tmp_path / "log")
    assert [r["type"] for r in records] == ["abort"]
    assert records[0]["recording"] is not None  # the partial recording is kept


@pytest.mark.parametrize("how,detail", [
    ("stiffness", "set_stiffness: expected the rig to set 0.68 Nm/rad, it reports 0.73"),
    ("direction", "recording.direction of sweep 0: expected"),
])
def test_a_rig_that_answers_another_command_is_refused(tmp_path, how, detail):
    plan = make_plan(MAP, "few-shot:2", stiffnesses=[0.68], seed=0)
    rig = MisbehavingRig(sim_rig(), how)
    with pytest.raises(RigProtocolError, match=detail.split(",")[0]):
        run_calibration(rig, plan, tmp_path / "log", phantom=MAP, progress=False)
    _, records, _ = read_log(tmp_path / "log")
    assert [r["type"] for r in records] == ["abort"]  # no sweep filed under a wrong cell
    assert records[0]["cause"] == "rig_protocol" and detail[:40] in records[0]["detail"]


def test_an_interrupted_campaign_says_so_and_resumes(tmp_path):
    plan = make_plan(MAP, "few-shot:2", stiffnesses=[0.68], seed=0)
    with pytest.raises(KeyboardInterrupt):
        run_calibration(MisbehavingRig(sim_rig(), "ctrl-c"), plan, tmp_path / "log",
                        phantom=MAP, progress=False)
    _, records, _ = read_log(tmp_path / "log")
    assert [(r["type"], r["cause"]) for r in records] == [("abort", "interrupted")]
    res = run_calibration(sim_rig(), plan, tmp_path / "log", phantom=MAP, progress=False,
                          resume=True)
    assert (res.status, res.done) == ("completed", 2)


class CountingRig:
    def __init__(self, rig):
        self.rig, self.moves = rig, 0

    def __getattr__(self, name):
        return getattr(self.rig, name)

    def sweep(self, command):
        self.moves += 1
        return self.rig.sweep(command)

    def find_zero(self, x, y):
        self.moves += 1
        return self.rig.find_zero(x, y)


def test_refusals_name_the_field_and_move_nothing(reference, tmp_path):
    log, _ = reference
    rig = CountingRig(sim_rig())
    tight = SafetyLimits(y_range_mm=(0.0, 200.0))  # the d2 lateral sweeps start at y < 0
    with pytest.raises(ValueError, match=r"protocol: sweep .* would leave the safety limits "
                                         r"\(workspace\): start y"):
        run_calibration(rig, PLAN, tmp_path / "x", phantom=MAP, safety=tight, progress=False)
    other = make_plan(MAP, "sites:2,1", stiffnesses=[0.68, 0.87], seed=4)
    before = (log / RECORDS_FILE).read_bytes()
    with pytest.raises(ValueError, match=r"log\.plan_fingerprint: the log holds another plan"):
        run_calibration(rig, other, log, phantom=MAP, progress=False, resume=True)
    assert (log / RECORDS_FILE).read_bytes() == before  # nothing in the log lost or added
    with pytest.raises(ValueError, match="already holds a run log"):
        run_calibration(rig, PLAN, log, phantom=MAP, progress=False)
    palp = tmp_path / "palp"
    palp.mkdir()
    hdr = json.loads((log / "session.json").read_text())
    hdr.pop("kind")
    (palp / "session.json").write_text(json.dumps(hdr))
    (palp / RECORDS_FILE).write_bytes(b"")
    with pytest.raises(ValueError, match=r"log\.kind: expected a 'calibration' run log"):
        run_calibration(rig, PLAN, palp, phantom=MAP, progress=False, resume=True)
    assert rig.moves == 0


def test_cli_dry_run_run_collect_and_bad_input(tmp_path, capsys):
    common = ["--protocol", "few-shot:4", "--stiffness", "0.68,0.87", "--sim-model", "table",
              "--seed", "3"]
    assert main(["calibrate", *common, "--dry-run", "--list", "--save-plan",
                 str(tmp_path / "p.json")]) == 0
    out = capsys.readouterr().out
    assert "4 sweeps (2 lateral, 2 longitudinal)" in out and "estimated rig time" in out
    # the zero over the nodule by default, said and saved with the plan
    assert "longitudinal zero: over the target" in out
    saved = json.loads((tmp_path / "p.json").read_text())
    assert saved["schema"] == "jaxpalp.calibration_plan"
    assert saved["longitudinal_zero"] == "nodule"
    log, out_nc = tmp_path / "log", tmp_path / "c.nc"
    assert main(["calibrate", *common, "--log", str(log), "--out", str(out_nc),
                 "--no-progress"]) == 0
    ds = load_campaign(out_nc)
    assert int(ds.valid.sum()) == 4 and ds.attrs["design"] == "few-shot:4"
    assert ds.attrs["longitudinal_zero"] == "nodule"
    # the saved plan runs with its zero; the paper's is one flag away, the plan's another
    # refused; the zero is not the plan's fingerprint (a log of the same sweeps resumes)
    from jaxpalp.lab.calibration_plan import load_plan

    plan = load_plan(tmp_path / "p.json")
    assert plan.longitudinal_zero == "nodule"
    assert plan.fingerprint() == plan.with_zero(None).fingerprint()
    assert main(["calibrate", "--plan", str(tmp_path / "p.json"), "--sim-model", "table",
                 "--longitudinal-zero", "start", "--log", str(tmp_path / "l2")]) == 2
    assert "the plan finds its zero at 'nodule'" in capsys.readouterr().err
    assert not (tmp_path / "l2").exists()
    assert main(["calibrate", *common, "--longitudinal-zero", "start", "--dry-run",
                 "--save-plan", str(tmp_path / "p0.json")]) == 0
    assert load_plan(tmp_path / "p0.json").longitudinal_zero == "start"
    bad_zero = dict(saved, longitudinal_zero="middle")
    (tmp_path / "pz.json").write_text(json.dumps(bad_zero))
    with pytest.raises(ValueError, match=r"pz\.json\.longitudinal_zero: expected one of"):
        load_plan(tmp_path / "pz.json")
    assert all(set(quality_names(q)) <= {"no_peak", "clipped"} for q in ds.quality.values.ravel())
    # resume of a completed log with the stored options; --collect rewrites the campaign
    assert main(["calibrate", "--log", str(log), "--resume", "--no-progress"]) == 0
    assert main(["calibrate", "--log", str(log), "--collect", "--out",
                 str(tmp_path / "again.nc")]) == 0
    same_campaign(ds, load_campaign(tmp_path / "again.nc"))
    capsys.readouterr()
    # another plan on resume, a stiffness off the range, a bad map: exit 2, named
    assert main(["calibrate", "--log", str(log), "--resume", "--protocol", "paper"]) == 2
    assert "--protocol: the log" in capsys.readouterr().err
    assert main(["calibrate", *common[:2], "--stiffness", "0.99", "--dry-run"]) == 2
    assert "protocol.stiffness: expected levels in the probe's range" in capsys.readouterr().err
    bad = MAP.to_dict()
    bad["nodules"][0]["depth_mm"] = 12.0
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    assert main(["calibrate", "--phantom", str(tmp_path / "bad.json"), "--dry-run"]) == 2
    assert "bad.json.nodules[0].depth_mm" in capsys.readouterr().err
    assert not (tmp_path / "bad-log").exists()


def test_replayed_campaign_is_the_logged_one(reference, tmp_path):
    log, ref = reference
    from hw.replay import ReplayRig

    res = run_calibration(ReplayRig(log), PLAN, tmp_path / "replay", phantom=MAP,
                          progress=False, stop_after=6)
    assert (res.status, res.done) == ("stopped", 6)
    part = campaign_from_log(tmp_path / "replay")
    seen = part.sequence.values >= 0
    assert int(seen.sum()) == 6
    for v in ("prominence", "t_peak_s", "x_n_mm", "y_n_mm", "quality", "sequence"):
        np.testing.assert_array_equal(part[v].values[seen], ref[v].values[seen], err_msg=v)
    # a replay of a command the log does not hold is refused by the replay rig
    rig = ReplayRig(log)
    rig.set_stiffness(0.68)
    with pytest.raises(ValueError, match="command.start_mm"):
        rig.sweep(SweepCommand(0, PLAN.sweeps[0].direction, PLAN.sweeps[0].stiffness,
                               (0.0, 0.0), 120.0, 30.0, PLAN.sweeps[0].indentation_mm))


def test_palpate_and_rig_server_take_the_map_for_their_simulated_rig():
    from pathlib import Path

    from jaxpalp.cli import build_parser
    from jaxpalp.cli._rig import sim_rig
    from jaxpalp.io import load_synthetic_tables

    path = str(Path(__file__).parents[1] / "jaxpalp" / "data" / "phantom_map_v1.json")
    for cmd in (["rig-server"], ["palpate", "--log", "x"]):
        args = build_parser(cmd).parse_args([*cmd, "--phantom", path, "--sim-model", "table"])
        grid, tables, _ = load_synthetic_tables()
        rig = sim_rig(args, grid, tables)
        nodules = rig.describe()["phantom"]
        assert sorted(n["depth_mm"] for n in nodules) == [2.0, 4.0, 6.0, 8.0]
        assert rig.describe()["nodule"] is None


class ZeroSpy:
    """A rig that records where each zero indentation was asked for."""

    def __init__(self, rig):
        self.rig, self.asked = rig, []

    def __getattr__(self, name):
        return getattr(self.rig, name)

    def find_zero(self, x, y):
        self.asked.append((float(x), float(y)))
        return self.rig.find_zero(x, y)


def test_longitudinal_zero_over_the_target_is_run_logged_collected_and_fitted(tmp_path,
                                                                                capsys,
                                                                                monkeypatch):
    """``calibrate --longitudinal-zero nodule``: each longitudinal sweep's zero at its
    line's middle (over its target), each lateral one's at its start; the log, the
    campaign and the fitted model say so, and ``palpate --longitudinal-zero auto`` uses it
    with that model."""
    from hw.exploration import ExplorationPlan
    from jaxpalp.cli.fit import campaign_zero
    from jaxpalp.cli.tables import model_zero, resolve_zero

    plan = make_plan(MAP, "sites:3,1", stiffnesses=[0.68], seed=3)  # 3 trials a cell
    rig = ZeroSpy(sim_rig())
    res = run_calibration(rig, plan, tmp_path / "log", phantom=MAP, progress=False,
                          longitudinal_zero="nodule")
    assert res.status == "completed"
    header, records, _ = read_log(tmp_path / "log")
    assert header["longitudinal_zero"] == "nodule"
    want = []
    for r in (r for r in records if r["type"] == "sweep"):
        cmd = SweepCommand.from_dict(r["command"])
        (x0, y0), (x1, y1) = cmd.start_mm, cmd.end_mm
        mid = (0.5 * (x0 + x1), 0.5 * (y0 + y1))
        want.append(mid if cmd.direction == "longitudinal" else tuple(cmd.start_mm))
        assert ExplorationPlan(longitudinal_zero="nodule").zero_point(cmd) == pytest.approx(
            want[-1])
    np.testing.assert_allclose(rig.asked, want)  # each sweep at its own point
    ds = campaign_from_log(tmp_path / "log")
    assert ds.attrs["longitudinal_zero"] == "nodule"
    save_campaign(ds, tmp_path / "c.nc")
    assert campaign_zero(tmp_path / "c.nc") == "nodule"
    # the paper's zero by default: the campaign says "start"
    run_calibration(sim_rig(), make_plan(MAP, "few-shot:4", stiffnesses=[0.68], seed=3),
                    tmp_path / "log0", phantom=MAP, progress=False)
    assert campaign_from_log(tmp_path / "log0").attrs["longitudinal_zero"] == "start"
    # fit records it in the model (the shipped model stands in for the fit itself);
    # palpate's auto takes it from there
    import fitting.svi
    import models

    monkeypatch.setattr(fitting.svi, "fit_svi", lambda cal, **kw: models.load_default())
    assert main(["fit", str(tmp_path / "c.nc"), "--out", str(tmp_path / "m.nc"),
                 "--site-effect", "none"]) == 0
    assert model_zero(str(tmp_path / "m.nc")) == "nodule"
    assert resolve_zero("auto", False, str(tmp_path / "m.nc")) == "nodule"
    assert resolve_zero("start", False, str(tmp_path / "m.nc")) == "start"
    assert resolve_zero("auto", False, None) == "start"
    capsys.readouterr()
    with pytest.raises(ValueError, match="longitudinal_zero: expected one of"):
        run_calibration(sim_rig(), plan, tmp_path / "bad", phantom=MAP, progress=False,
                        longitudinal_zero="middle")
    assert main(["calibrate", "--protocol", "offsets:2,4", "--longitudinal-zero", "nodule",
                 "--sim-model", "table", "--log", str(tmp_path / "off"), "--no-progress"]) == 2
    assert "--longitudinal-zero: the offset protocol" in capsys.readouterr().err
    assert not (tmp_path / "off").exists() and not (tmp_path / "bad").exists()
    # a resumed campaign keeps its own zero; another one given is refused
    assert main(["calibrate", "--log", str(tmp_path / "log0"), "--resume",
                 "--longitudinal-zero", "nodule", "--no-progress"]) == 2
    assert "--longitudinal-zero: the log's campaign finds its zero at 'start'" in \
        capsys.readouterr().err
