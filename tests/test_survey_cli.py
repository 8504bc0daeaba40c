"""``jaxpalp survey`` end to end on the simulated rig (run log, --json, resume with
nothing repeated or lost), its bad inputs (exit 2, nothing moved), and
``palpate --region``."""

from __future__ import annotations

import json

import pytest

from jaxpalp.cli import main
from jaxpalp.cli.palpate import _plan, _region
from jaxpalp.lab.phantom_map import from_dict, save_map
from jaxpalp.lab.specimen import random_specimen


@pytest.fixture(scope="module")
def spec(tmp_path_factory):
    d = tmp_path_factory.mktemp("spec")
    doc = random_specimen(7, area_mm=(0.0, 40.0, 0.0, 30.0), n_nodules=1).to_dict()
    doc["nodules"][0].update(x_mm=20.0, y_mm=15.0, depth_mm=3.0)
    save_map(from_dict(doc), d / "spec.json")
    deep = dict(doc, nodules=[dict(doc["nodules"][0], depth_mm=7.0)])
    save_map(from_dict(deep), d / "deep.json")  # a depth phase of more than one sweep
    close = dict(doc, nodules=[dict(doc["nodules"][0]),
                               dict(doc["nodules"][0], x_mm=38.0, label="n1")])
    close["size_mm"] = [doc["size_mm"][0] + 20, doc["size_mm"][1]]
    save_map(from_dict(close), d / "close.json")
    return d


@pytest.mark.parametrize("extra, match", [
    (["--area", "0,40,0,30", "--budget-s", "0"], "--budget-s"),
    (["--area=-500,40,0,30"], "--area: expected inside the phantom"),
    (["--area", "0,10,0,30"], "--area: expected an area at least"),
    (["--area", "0,40,0,30", "--model", "MODEL"], "offset axis"),
    (["--area", "0,40,0,30", "--rig", "ros2:9lab"],
     "--rig ros2:NAMESPACE: namespace: expected a ROS 2 namespace"),
    (["--area", "0,40,0,30", "--rig", "serial:/dev/tty0"],
     "--rig: expected sim, replay:PATH, zmq:ENDPOINT or ros2:NAMESPACE"),
    (["--area", "0,40,0,30", "--foxglove", "--foxglove-host", "0.0.0.0"],
     "--foxglove-allow-remote"),
])
def test_bad_inputs_exit_2_and_nothing_moves(spec, tmp_path, capsys, extra, match):
    import models

    extra = [models.__path__[0] + "/data/synthetic_vlm_ecoflex_v1.nc" if e == "MODEL" else e
             for e in extra]
    log = tmp_path / "log"
    rc = main(["survey", "--phantom", str(spec / "spec.json"), "--log", str(log), *extra])
    assert rc == 2
    assert match in capsys.readouterr().err
    assert not log.exists()


def test_nodules_closer_than_the_separation_are_refused(spec, tmp_path, capsys):
    log = tmp_path / "log"
    rc = main(["survey", "--phantom", str(spec / "close.json"), "--area", "0,40,0,30",
               "--log", str(log)])
    assert rc == 2 and "expected nodules at least 25.0 mm apart" in capsys.readouterr().err
    assert not log.exists()


def test_survey_runs_logs_and_resumes_without_repeating(spec, tmp_path, capsys):
    log = tmp_path / "log"
    args = ["survey", "--phantom", str(spec / "spec.json"), "--area", "0,40,0,30",
            "--log", str(log), "--budget-s", "70", "--expected-nodules", "0.5", "--json"]
    assert main(args) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(res) == {"nodules", "sweeps", "rig_time_s", "stopped"}
    assert res["stopped"] in ("decided", "budget") and res["sweeps"] >= 2
    assert res["rig_time_s"] <= 70
    for n in res["nodules"]:
        assert set(n) == {"x_mm", "y_mm", "depth_mm", "depth_interval_90_mm", "p_nodule"}
    lines = (log / "records.jsonl").read_text().splitlines()
    types = [json.loads(ln)["type"] for ln in lines]
    assert types.count("sweep") == res["sweeps"] and types[-1] == "result"
    # a crash after the first sweep's records: the rest of the log lost
    first = [i for i, t in enumerate(types) if t == "survey"][0]
    (log / "records.jsonl").write_text("\n".join(lines[:first + 1]) + "\n")
    assert main(["survey", "--log", str(log), "--resume", "--json"]) == 0
    res2 = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res2 == res
    recs = [json.loads(ln) for ln in (log / "records.jsonl").read_text().splitlines()]
    seqs = [r["sequence"] for r in recs if r["type"] == "sweep"]
    assert seqs == list(range(res["sweeps"]))  # none twice, none lost
    # a crash after the last sweep's recording was written, before its sweep record:
    # processed on resume from pending.json, not swept again
    lines = (log / "records.jsonl").read_text().splitlines()
    types = [json.loads(ln)["type"] for ln in lines]
    last = max(i for i, t in enumerate(types) if t == "sweep")
    assert json.loads((log / "pending.json").read_text())["sequence"] == res["sweeps"] - 1
    (log / "records.jsonl").write_text("\n".join(lines[:last]) + "\n")
    assert main(["survey", "--log", str(log), "--resume", "--json"]) == 0
    captured = capsys.readouterr()
    assert "processed now, not swept again" in captured.err
    assert json.loads(captured.out.strip().splitlines()[-1]) == res
    # resuming a finished survey returns its result
    assert main(["survey", "--log", str(log), "--resume", "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1]) == res


def test_a_survey_killed_mid_depth_phase_resumes_to_the_uninterrupted_result(spec, tmp_path,
                                                                             capsys):
    log = tmp_path / "log"
    args = ["survey", "--phantom", str(spec / "deep.json"), "--area", "0,40,0,30",
            "--log", str(log), "--expected-nodules", "0.5", "--json"]
    assert main(args) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    recs = [json.loads(ln) for ln in (log / "records.jsonl").read_text().splitlines()]
    plans = [r["plan"] for r in recs if r["type"] == "sweep"]
    phases = [p["phase"] for p in plans]
    assert "localise" in phases and phases.count("depth") >= 2, phases
    depth = [p for p in plans if p["phase"] == "depth"]
    # the depth phase: palpate's longitudinal sweep through the nodule, zero at its middle
    assert all(p["line"][3] == 120.0 and p["zero_along_mm"] == 60.0 for p in depth)
    assert len({tuple(p["line"]) for p in depth}) == 1
    (n,) = res["nodules"]
    assert abs(n["x_mm"] - 20.0) < 2 and abs(n["y_mm"] - 15.0) < 2
    lo, hi = n["depth_interval_90_mm"]
    assert lo <= n["depth_mm"] <= hi
    last = recs[-2]
    assert last["type"] == "survey" and last["depth_phase"]["depth_mm"] == pytest.approx(
        n["depth_mm"], abs=1e-3)
    # killed after the first depth sweep's records: the phase resumes where it was
    lines = (log / "records.jsonl").read_text().splitlines()
    types = [(json.loads(ln)["type"], json.loads(ln).get("phase")) for ln in lines]
    cut = types.index(("survey", "depth"))
    (log / "records.jsonl").write_text("\n".join(lines[:cut + 1]) + "\n")
    assert main(["survey", "--log", str(log), "--resume", "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1]) == res
    recs = [json.loads(ln) for ln in (log / "records.jsonl").read_text().splitlines()]
    assert [r["sequence"] for r in recs if r["type"] == "sweep"] == list(range(res["sweeps"]))
    assert [r["plan"] for r in recs if r["type"] == "sweep"] == plans
    # killed between a depth sweep's raw recording and its sweep record
    lines = (log / "records.jsonl").read_text().splitlines()
    last = max(i for i, ln in enumerate(lines) if json.loads(ln)["type"] == "sweep")
    (log / "records.jsonl").write_text("\n".join(lines[:last]) + "\n")
    assert main(["survey", "--log", str(log), "--resume", "--json"]) == 0
    captured = capsys.readouterr()
    assert "processed now, not swept again" in captured.err
    assert json.loads(captured.out.strip().splitlines()[-1]) == res


def test_palpate_region_places_the_plan():
    import argparse

    from hw.exploration import ExplorationPlan

    a = argparse.Namespace(longitudinal_zero="start", region=None)
    assert _plan(ExplorationPlan, a) == ExplorationPlan(longitudinal_zero="start")
    a.region = _region("55,40")
    p = _plan(ExplorationPlan, a)
    assert p.region_x_mm == 55.0 and p.region_y_mm + 0.5 * p.lateral_length_mm == 40.0
    with pytest.raises(argparse.ArgumentTypeError, match="X,Y"):
        _region("55")


def test_a_safety_abort_ends_the_survey_with_its_record(spec, tmp_path, capsys):
    log = tmp_path / "log"
    rc = main(["survey", "--phantom", str(spec / "spec.json"), "--area", "0,40,0,30",
               "--log", str(log), "--max-force", "0.5", "--json"])
    assert rc == 3
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["stopped"] == "aborted" and res["sweeps"] == 0
    recs = [json.loads(ln) for ln in (log / "records.jsonl").read_text().splitlines()]
    assert [r["type"] for r in recs] == ["abort", "result"]
    assert recs[0]["cause"] == "force_limit"
