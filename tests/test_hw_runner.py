"""The online runner on the SimRig: sessions, the run log, resume, safety aborts; and
``hw``'s imports without pyzmq (an optional extra)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest
from hw_reference import scipy_features

from hw.exploration import ExplorationPlan
from hw.rig import SweepCommand
from hw.runlog import RunLogWarning, decode_record, encode_record, load_recording, read_log
from hw.runner import resume, run_session
from hw.safety import SafetyAbort, SafetyLimits, check_command
from hw.session_state import replay_state
from hw.simrig import SimRig
from jaxpalp import Controller
from jaxpalp.io import load_synthetic_tables
from jaxpalp.recording import SweepRecording


@pytest.fixture(scope="module")
def setup():
    grid, tables, _ = load_synthetic_tables()
    return grid, tables, Controller(grid, tables["lateral"], tables["longitudinal"])


def _run(ctrl, tmp_path, name, depth=2.0, seed=3, **kw):
    rig = SimRig(
        depth, (20.0, 60.0), seed=seed, model="table", safety=kw.pop("rig_safety", SafetyLimits())
    )
    return run_session(
        rig, ctrl, tmp_path / name, process=scipy_features, progress=False, seed=seed, **kw
    )


def test_session_completes_and_log_holds_every_sweep(setup, tmp_path):
    grid, tables, ctrl = setup
    res = _run(ctrl, tmp_path, "a", depth=2.0)
    assert res.status == "completed"
    header, records, _ = read_log(res.log_path)
    sweeps = [r for r in records if r["type"] == "sweep"]
    assert len(sweeps) == res.result["sweeps"] == len(res.rows) >= 1
    assert records[-1]["type"] == "result"
    # every raw recording is on disk, its hash verified, and its features re-derive
    for r in sweeps:
        rec = load_recording(res.log_path, r["recording"])
        assert isinstance(rec, SweepRecording)
        f = scipy_features(rec)
        assert r["observation"]["prominence_n"] == float(np.float32(f.prominence))
    # the logged observations replay to the same final state, bit for bit
    state = replay_state(ctrl, records, header["seed"])[0]
    np.testing.assert_array_equal(
        np.asarray(state.belief.log_p_depth), np.asarray(res.state.belief.log_p_depth)
    )
    assert float(state.belief.logit_nodule) == float(res.state.belief.logit_nodule)


def test_resume_after_truncated_record_matches_uninterrupted(setup, tmp_path):
    grid, tables, ctrl = setup
    full = _run(ctrl, tmp_path, "full", depth=4.0, seed=5)
    assert full.result["sweeps"] >= 3
    # simulate a crash after the second sweep: keep its records, then half a line
    src = tmp_path / "full"
    crashed = tmp_path / "crashed"
    crashed.mkdir()
    (crashed / "sweeps").mkdir()
    (crashed / "session.json").write_bytes((src / "session.json").read_bytes())
    lines = (src / "records.jsonl").read_bytes().splitlines(keepends=True)
    keep = [
        ln
        for ln in lines
        if json.loads(ln)["sequence" if b'"sequence"' in ln else "type"] in (0, 1)
    ]
    for ln in keep:
        rec = json.loads(ln)
        if rec["type"] == "sweep":
            f = rec["recording"]["file"]
            (crashed / f).write_bytes((src / f).read_bytes())
    (crashed / "records.jsonl").write_bytes(b"".join(keep) + lines[len(keep)][:40])
    def resume_crashed():
        return resume(crashed, SimRig(4.0, (20.0, 60.0), seed=5, model="table"), ctrl,
                      process=scipy_features, progress=False)

    with pytest.warns(RunLogWarning, match="truncated or corrupt last record"):
        res = resume_crashed()
    assert res.result == full.result
    np.testing.assert_array_equal(
        np.asarray(res.state.belief.log_p_depth), np.asarray(full.state.belief.log_p_depth)
    )
    # the log is valid JSONL again, with the resume marked
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _, records, _ = read_log(crashed)
    assert [r["type"] for r in records].count("resume") == 1
    # resuming a finished session returns it unchanged
    again = resume_crashed()
    assert again.result == full.result


def test_resume_refuses_another_controller(setup, tmp_path):
    grid, tables, ctrl = setup
    res = _run(ctrl, tmp_path, "a", depth=None)
    # only the rule differs ("random" builds no EIG quadrature: cheap to construct)
    other = Controller(grid, tables["lateral"], tables["longitudinal"], rule="random")
    with pytest.raises(ValueError, match="controller.rule: expected 'min_variance'"):
        resume(
            res.log_path, SimRig(None, model="table"), other, process=scipy_features, progress=False
        )


def test_force_limit_trips_in_simulated_overload(setup, tmp_path):
    grid, tables, ctrl = setup
    # the lateral baseline is ~4.6 N at 25 mm: a 3 N limit is an overload
    res = _run(ctrl, tmp_path, "over", rig_safety=SafetyLimits(max_force_n=3.0))
    assert res.status == "aborted" and res.abort["cause"] == "force_limit"
    assert "expected <= 3.0 N" in res.abort["detail"]
    _, records, _ = read_log(res.log_path)
    assert [r["type"] for r in records] == ["abort", "result"]
    assert records[-1]["status"] == "aborted" and records[-1]["sweeps"] == 0
    # the partial recording up to the abort is kept, ending at the first sample over 3 N
    part = load_recording(res.log_path, records[0]["recording"])
    assert float(part.force[-1]) > 3.0 and np.all(part.force[:-1] <= 3.0)


def test_runner_checks_the_force_limit_itself(setup, tmp_path):
    grid, tables, ctrl = setup
    # the rig allows 15 N but the runner's limit is 3 N: the recording is refused
    res = _run(ctrl, tmp_path, "over2", safety=SafetyLimits(max_force_n=3.0))
    assert res.status == "aborted" and res.abort["cause"] == "force_limit"


def test_workspace_and_stiffness_limits(setup, tmp_path):
    grid, tables, ctrl = setup
    res = _run(ctrl, tmp_path, "ws", safety=SafetyLimits(y_range_mm=(-10.0, 100.0)))
    assert res.abort["cause"] == "workspace" and "end y" in res.abort["detail"]
    cmd = SweepCommand(0, "lateral", 0.99, (0.0, 0.0), 120.0, 30.0, 25.0)
    with pytest.raises(SafetyAbort, match=r"stiffness_nm_per_rad: expected a value in \[0.65"):
        check_command(cmd, SafetyLimits())
    with pytest.raises(SafetyAbort, match="indentation_mm: expected <= 30.0"):
        check_command(
            SweepCommand(0, "lateral", 0.7, (0.0, 0.0), 120.0, 30.0, 40.0), SafetyLimits()
        )


def test_bad_commands_and_limits_name_the_field():
    with pytest.raises(ValueError, match="direction: expected one of"):
        SweepCommand(0, "diagonal", 0.7, (0.0, 0.0), 120.0, 30.0, 25.0)
    with pytest.raises(ValueError, match="start_mm: expected 2 finite"):
        SweepCommand(0, "lateral", 0.7, (0.0, math.nan), 120.0, 30.0, 25.0)
    with pytest.raises(ValueError, match="speed_mm_per_s: expected a finite number > 0"):
        SweepCommand(0, "lateral", 0.7, (0.0, 0.0), 120.0, -1.0, 25.0)
    with pytest.raises(ValueError, match="SafetyLimits.max_force_n"):
        SafetyLimits(max_force_n=0.0)
    with pytest.raises(ValueError, match="command: expected keys"):
        SweepCommand.from_dict({"sequence": 0})
    with pytest.raises(ValueError, match="depth_mm: expected a depth in the grid"):
        SimRig(12.0, model="table")
    with pytest.raises(ValueError, match="ExplorationPlan.n_shifts"):
        ExplorationPlan(n_shifts=0)


def test_plan_pattern():
    plan = ExplorationPlan(region_x_mm=10.0, lateral_shift_mm=5.0, n_shifts=5)
    shifts = [plan.lateral_shift(k) for k in range(6)]
    assert shifts == [0.0, 5.0, -5.0, 10.0, -10.0, 0.0]
    c = plan.command(3, "longitudinal", 0.8, 0, (12.5, 61.0))
    assert c.start_mm == (72.5, 61.0) and c.end_mm == (-47.5, 61.0)
    c = plan.command(0, "longitudinal", 0.8, 0, (math.nan, math.nan))
    assert c.start_mm == (70.0, 60.0)


def test_record_crc_detects_corruption():
    line = encode_record({"type": "belief", "sequence": 1, "p_nodule": 0.25})
    assert decode_record(line)["p_nodule"] == 0.25
    with pytest.raises(ValueError, match="record.crc32: expected"):
        decode_record(line.replace(b"0.25", b"0.26"))
    with pytest.raises(ValueError, match="truncated"):
        decode_record(line[:-1])


def test_corrupt_middle_record_raises(setup, tmp_path):
    grid, tables, ctrl = setup
    res = _run(ctrl, tmp_path, "a", depth=None)
    p = tmp_path / "a" / "records.jsonl"
    lines = p.read_bytes().splitlines(keepends=True)
    lines[0] = lines[0].replace(b'"type":"sweep"', b'"type":"swoop"')
    p.write_bytes(b"".join(lines))
    with pytest.raises(ValueError, match="line 1: .*corrupt before its last record"):
        read_log(res.log_path)


def test_log_of_another_schema_version_is_refused(setup, tmp_path):
    grid, tables, ctrl = setup
    res = _run(ctrl, tmp_path, "a", depth=None)
    p = tmp_path / "a" / "session.json"
    h = json.loads(p.read_text())
    h["schema_version"] = 99
    p.write_text(json.dumps(h))
    with pytest.raises(ValueError, match="session.json.schema_version: expected 1, got 99"):
        resume(
            res.log_path, SimRig(None, model="table"), ctrl, process=scipy_features, progress=False
        )
    with pytest.raises(ValueError, match="already holds a run log"):
        _run(ctrl, tmp_path, "a")


def test_each_rig_name_has_one_home():
    """The error and safety names live in hw.errors / hw.safety (hw exports them), not in
    hw.rig; hw.runner re-exports what moved to hw.session_state."""
    import hw.errors
    import hw.rig
    import hw.runner
    import hw.safety
    import hw.session_state

    for name in ("SafetyLimits", "SafetyAbort", "ABORT_CAUSES", "DEFAULT_SAFETY",
                 "check_command", "check_recording", "force_exceedance"):
        assert not hasattr(hw.rig, name), name
    for name in ("RigError", "RigTimeout", "RigProtocolError"):
        assert not hasattr(hw.rig, name), name
        assert getattr(hw.errors, name) is getattr(hw, name), name
    assert hw.SafetyLimits is hw.safety.SafetyLimits and hw.SafetyAbort is hw.safety.SafetyAbort
    for name in ("observation", "controller_fingerprint", "replay_state"):
        assert getattr(hw.runner, name) is getattr(hw.session_state, name), name
    assert issubclass(hw.safety.SafetyAbort, hw.errors.RigError)


def _python(code: str) -> subprocess.CompletedProcess:
    root = Path(__file__).resolve().parent.parent
    env = dict(os.environ, PYTHONPATH=str(root))
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=env,
                          capture_output=True, text=True, timeout=120)


def test_import_hw_does_not_import_pyzmq():
    r = _python("""
        import sys
        import hw, hw.exploration, hw.replay, hw.rig, hw.runlog, hw.runner, hw.safety, hw.simrig
        import hw.zmq, hw.zmq.protocol
        loaded = sorted(m for m in sys.modules if m == "zmq" or m.startswith("zmq."))
        print(loaded)
    """)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == "[]"


def test_without_pyzmq_the_zmq_link_says_how_to_install_it():
    r = _python("""
        import sys

        class NoPyzmq:  # what an environment without pyzmq looks like to an import
            def find_spec(self, name, path=None, target=None):
                if name == "zmq" or name.startswith("zmq."):
                    raise ModuleNotFoundError(f"No module named {name!r}", name=name)
                return None

        sys.meta_path.insert(0, NoPyzmq())
        import hw
        from hw.zmq.protocol import decode, encode
        assert decode(encode("status", 1))[0]["type"] == "status"
        for stmt in ("from hw.zmq.client import ZmqRig", "from hw.zmq.server import RigServer",
                     "from hw.zmq import ZmqRig", "import hw.zmq.server"):
            try:
                exec(stmt)
            except ImportError as e:
                print(type(e).__name__, e, sep=": ")
            else:
                print("imported:", stmt)
    """)
    assert r.returncode == 0, r.stderr[-2000:]
    msg = ("MissingExtraError: zmq is not installed: it comes with the 'rig' extra "
           "(pip install 'jaxpalp[rig]')")
    assert r.stdout.splitlines() == [msg] * 4


def test_longitudinal_zero_over_the_nodule(setup, tmp_path):
    """plan.longitudinal_zero="nodule": the runner finds a longitudinal sweep's zero at the
    line's middle (over the estimate) and the simulated rig finds its sweep's zero there;
    the default plan finds it at the start (zero_along 0, the paper's)."""
    plan = ExplorationPlan(longitudinal_zero="nodule")
    c = plan.command(3, "longitudinal", 0.8, 0, (12.5, 61.0))
    assert plan.zero_point(c) == (12.5, 61.0)
    lat = plan.command(0, "lateral", 0.68, 0, (math.nan, math.nan))
    assert plan.zero_point(lat) == lat.start_mm == ExplorationPlan().zero_point(lat)
    assert ExplorationPlan().zero_point(c) == c.start_mm
    with pytest.raises(ValueError, match="longitudinal_zero"):
        ExplorationPlan(longitudinal_zero="middle")
    rig = SimRig(2.0, (20.0, 60.0), seed=3, model="table")
    rig.find_zero(*plan.zero_point(c))
    assert rig._zero_along(c) == pytest.approx(0.5 * c.length_mm)
    rig.find_zero(*c.start_mm)
    assert rig._zero_along(c) == 0.0
    rig.find_zero(12.5, 70.0)  # off the line: the sweep's own start
    assert rig._zero_along(c) == 0.0

    class Spy(SimRig):
        points: list = []

        def find_zero(self, x_mm, y_mm):
            Spy.points.append((x_mm, y_mm))
            return super().find_zero(x_mm, y_mm)

    ctrl = setup[2]
    run_session(Spy(2.0, (20.0, 60.0), seed=3, model="table"), ctrl, tmp_path / "z",
                process=scipy_features, progress=False, seed=3, plan=plan)
    _, records, _ = read_log(tmp_path / "z")
    sweeps = [r for r in records if r["type"] == "sweep"]
    longs = [SweepCommand.from_dict(r["command"]) for r in sweeps
             if r["command"]["direction"] == "longitudinal"]
    assert longs and plan.zero_point(longs[0]) in Spy.points
    # each later one re-uses a detection within ZERO_REDETECT_MM of its own zero point
    for cmd in longs:
        assert min(math.dist(plan.zero_point(cmd), p) for p in Spy.points) <= 1.0
        assert min(math.dist(cmd.start_mm, p) for p in Spy.points) > 1.0
