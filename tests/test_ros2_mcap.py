"""``jaxpalp export LOGDIR --mcap OUT.mcap --encoding ros2`` (``hw.ros2.export``): read back
with rosbags (its own CDR decoder and msg parser, as for a rosbag2), every record, sample
and stamp equals the run log's and its recordings'.

The logs, made once by the module's fixture: a short session on the table-model SimRig
(30 mm lateral and 12 mm longitudinal sweeps) whose rig trips its own force limit on the
third sweep (sweeps, beliefs, an abort with its partial recording and the result), and a
calibration of one 10 mm sweep.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from hw_reference import scipy_features
from view_logs import CalFeatures

from hw.runlog import load_recording, read_log
from hw.simrig import SimRig
from hw.view.state import depth_summary
from jaxpalp.cli import main

pytest.importorskip("mcap_ros2", reason="the ros2 extra is not installed")
rosbags_hl = pytest.importorskip("rosbags.highlevel", reason="rosbags is not installed")


class _TrippingRig(SimRig):
    """A SimRig whose own force limit drops to 0.5 N after two sweeps (the third aborts)."""

    def sweep(self, command):
        if self.status().sweeps == 2:
            from hw.safety import SafetyLimits

            self.safety = SafetyLimits(max_force_n=0.5)
        return super().sweep(command)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """{"short": the session (2 sweeps, then a force-limit abort), "cal": a calibration}."""
    from hw.calibrate import run_calibration
    from hw.exploration import ExplorationPlan
    from hw.runner import run_session
    from jaxpalp import Controller
    from jaxpalp.io import load_synthetic_tables
    from jaxpalp.lab.calibration_design import make_plan
    from jaxpalp.lab.phantom_map import default_map

    d = tmp_path_factory.mktemp("ros2")
    grid, tables, _ = load_synthetic_tables()
    ctrl = Controller(grid, tables["lateral"], tables["longitudinal"])
    res = run_session(_TrippingRig(4.0, (20.0, 15.0), seed=5, model="table"), ctrl,
                      d / "short", process=scipy_features, progress=False, seed=5,
                      plan=ExplorationPlan(lateral_length_mm=30.0, longitudinal_length_mm=12.0))
    assert res.status == "aborted"
    m = default_map()
    plan = make_plan(m, "sites:1,1", stiffnesses=[0.68], directions=("longitudinal",),
                     length_mm=12.0, seed=3)
    # the table model needs no simulated surface: the map's nodules are not swept here
    cal = run_calibration(SimRig(4.0, seed=1, model="table"), plan, d / "cal", phantom=m,
                          process=CalFeatures, progress=False, stop_after=1)
    assert cal.done == 1
    return {"short": d / "short", "cal": d / "cal"}


#: Topics of the 10 kHz streams: rosbags decodes a seeded sample of their messages (all of
#: them would take tens of seconds); the rest are checked as raw CDR (below).
_BULK = {"/jaxpalp/force": 76, "/jaxpalp/indentation": 36}
_SAMPLE = 1500


def _read(path, seed=0):
    """{topic: [(log_time_ns, message type, message)]} through rosbags; for the 10 kHz
    topics the message is (raw CDR bytes, the decoded message or None)."""
    rng = np.random.default_rng(seed)
    out = {}
    with rosbags_hl.AnyReader([path]) as reader:
        for conn, t, raw in reader.messages():
            assert conn.msgdef.format.name == "MSG"
            if conn.topic in _BULK:
                msg = (raw, reader.deserialize(raw, conn.msgtype)
                       if rng.random() < _SAMPLE / 2e5 else None)
            else:
                msg = reader.deserialize(raw, conn.msgtype)
            out.setdefault(conn.topic, []).append((t, conn.msgtype, msg))
    return out


def _raw_f64(msgs, offset):
    """The float64 at ``offset`` of each raw CDR message (little-endian, its encapsulation
    header 00 01 00 00 checked), and its stamp (int32 sec, uint32 nanosec at 4, 8)."""
    raw = np.frombuffer(b"".join(m[0] for _, _, m in msgs), np.uint8)
    raw = raw.reshape(len(msgs), -1)
    assert (raw[:, :4] == [0, 1, 0, 0]).all()
    sec = raw[:, 4:8].copy().view("<i4")[:, 0].astype(np.int64)
    nsec = raw[:, 8:12].copy().view("<u4")[:, 0].astype(np.int64)
    return raw[:, offset:offset + 8].copy().view("<f8")[:, 0], sec * 10**9 + nsec


def _ns(stamp):
    return stamp.sec * 1_000_000_000 + stamp.nanosec


@pytest.fixture(scope="module")
def short(logs, tmp_path_factory):
    out = tmp_path_factory.mktemp("ros2_out") / "short.mcap"
    assert main(["export", str(logs["short"]), "--mcap", str(out), "--encoding", "ros2"]) == 0
    return out, _read(out)


def test_records_read_back_equal_the_log(logs, short):
    _, got = short
    header, records, _ = read_log(logs["short"])
    (t, typ, s), = got["/jaxpalp/session"]
    assert typ == "jaxpalp_msgs/msg/Session" and json.loads(s.header_json) == header
    assert (s.schema, s.schema_version, s.kind) == ("jaxpalp.run_log", 1, "session")
    assert t == round(header["created_unix_s"] * 1e9)
    sweeps = [r for r in records if r["type"] == "sweep"]
    msgs = got["/jaxpalp/sweep"]
    assert [json.loads(m.record_json) for _, _, m in msgs] == sweeps
    for (t, typ, m), r in zip(msgs, sweeps, strict=True):
        assert typ == "jaxpalp_msgs/msg/SweepRecord" and m.header.frame_id == "stage"
        assert t == _ns(m.header.stamp) == round(r["time_unix_s"] * 1e9)
        c = r["command"]
        assert (m.sequence, m.command.direction, m.command.stiffness_nm_per_rad) == (
            r["sequence"], c["direction"], c["stiffness_nm_per_rad"])
        np.testing.assert_array_equal(m.command.start_mm, c["start_mm"])
        assert m.prominence_n == r["observation"]["prominence_n"]
        assert m.x_n_mm == r["observation"]["x_mm"]
        y = r["observation"]["y_mm"]
        assert np.isnan(m.y_n_mm) if y is None else m.y_n_mm == y
        w = r["observation"].get("peak_width_mm")
        assert np.isnan(m.peak_width_mm) if w is None else m.peak_width_mm == w
        assert m.recording_file == r["recording"]["file"]
        assert m.recording_sha256 == r["recording"]["sha256"]
    beliefs = [r for r in records if r["type"] == "belief"]
    depths = header["controller"]["depths_mm"]
    bm = got["/jaxpalp/belief"]
    assert [json.loads(m.record_json) for _, _, m in bm] == beliefs
    for (_, _, m), r in zip(bm, beliefs, strict=True):
        np.testing.assert_array_equal(m.p_depth, r["p_depth"])
        np.testing.assert_array_equal(m.depths_mm, depths)
        p, d = np.asarray(r["p_depth"]), np.asarray(depths)
        assert m.depth_mm == pytest.approx(float(np.sum(p * d) / np.sum(p)), rel=1e-12)
        want = depth_summary(r["p_depth"], depths)["interval_mm"]
        np.testing.assert_allclose(m.interval_mm, want)
        assert (m.p_nodule, m.info_gain_nats, m.continues) == (
            r["p_nodule"], r["info_gain_nats"], r["continue"])
    # the estimate after each belief: a sphere 16 mm wide at the Eq. 5 depth
    est = got["/jaxpalp/estimate"]
    assert len(est) == len(beliefs)
    _, typ, last = est[-1]
    assert typ == "visualization_msgs/msg/MarkerArray"
    sphere = next(m for m in last.markers if m.type == 2)
    assert sphere.scale.x == pytest.approx(0.016)
    assert sphere.pose.position.z == pytest.approx(-(bm[-1][2].depth_mm + 8.0) * 1e-3)
    assert sphere.pose.position.x == pytest.approx(sweeps[-1]["observation"]["x_mm"] * 1e-3)
    assert sphere.pose.position.y == pytest.approx(sweeps[0]["observation"]["y_mm"] * 1e-3)


def test_streams_read_back_equal_the_recordings(logs, short):
    _, got = short
    _, records, _ = read_log(logs["short"])
    # the records that name a recording: the sweeps and the abort (its partial recording)
    sweeps = [r for r in records if r["type"] in ("sweep", "abort") and r.get("recording")]
    assert [r["type"] for r in sweeps] == ["sweep", "sweep", "abort"]
    recs = [load_recording(logs["short"], r["recording"]) for r in sweeps]
    force, ind = got["/jaxpalp/force"], got["/jaxpalp/indentation"]
    assert {typ for _, typ, _ in force} == {"geometry_msgs/msg/WrenchStamped"}
    assert {typ for _, typ, _ in ind} == {"jaxpalp_msgs/msg/Indentation"}
    # the messages rosbags decoded: fields and stamps as packed
    decoded = [(t, m[1], m[0]) for t, _, m in force if m[1] is not None]
    assert len(decoded) > 500
    for t, m, raw in decoded:
        assert m.header.frame_id == "probe" and _ns(m.header.stamp) == t
        assert (m.wrench.force.x, m.wrench.torque.z) == (0.0, 0.0)
        z = np.frombuffer(raw[44:52], "<f8")[0]
        assert m.wrench.force.z == z or (np.isnan(z) and np.isnan(m.wrench.force.z))
    for t, _, (raw, m) in ind:
        if m is not None:
            assert (_ns(m.header.stamp), m.header.frame_id) == (t, "probe")
            assert m.indentation_mm == np.frombuffer(raw[28:36], "<f8")[0]
    # all samples: (log time, force, indentation) equal the recordings' on their clock, the
    # last force sample of each at its record's time (the recordings may overlap in log
    # time: the simulated rig sweeps faster than real time)
    f, tf = _raw_f64(force, 44)
    d, td = _raw_f64(ind, 28)
    np.testing.assert_array_equal(tf, [t for t, _, _ in force])
    want_t, want_f, want_d = [], [], []
    for r, s in zip(recs, sweeps, strict=True):
        ft = np.asarray(r.force_time, np.float64)
        want_t.append(round(s["time_unix_s"] * 1e9) + np.round(ft * 1e9).astype(np.int64)
                      - round(ft[-1] * 1e9))
        want_f.append(np.asarray(r.force, np.float64))
        want_d.append(np.asarray(r.indentation, np.float64))
    want_t, want_f, want_d = map(np.concatenate, (want_t, want_f, want_d))
    o, w = np.lexsort((f, tf)), np.lexsort((want_f, want_t))
    np.testing.assert_array_equal(tf[o], want_t[w])
    np.testing.assert_array_equal(f[o], want_f[w])
    o, w = np.lexsort((d, td)), np.lexsort((want_d, want_t))
    np.testing.assert_array_equal(td[o], want_t[w])
    np.testing.assert_array_equal(d[o], want_d[w])
    def clock(r, s, t):  # a stream's sample times on the log's clock (ns)
        return (round(s["time_unix_s"] * 1e9) + np.round(np.asarray(t) * 1e9).astype(np.int64)
                - round(float(r.force_time[-1]) * 1e9))

    pose = got["/jaxpalp/probe_pose"]
    assert {m.header.frame_id for _, _, m in pose} == {"stage"}
    have = np.array([(t, m.pose.position.x, m.pose.position.y) for t, _, m in pose])
    want = np.concatenate([np.stack([clock(r, s, r.position_time), np.asarray(r.x) * 1e-3,
                                     np.asarray(r.y) * 1e-3], 1)
                           for r, s in zip(recs, sweeps, strict=True)])
    o, w = np.lexsort(have.T[::-1]), np.lexsort(want.T[::-1])
    np.testing.assert_array_equal(have[o], want[w])
    tac = got["/jaxpalp/tactile"]
    have = np.array([[t, *m.taxels] for t, _, m in tac])
    want = np.concatenate([np.column_stack([clock(r, s, r.tactile_time), r.tactile])
                           for r, s in zip(recs, sweeps, strict=True)])
    o, w = np.lexsort(have.T[::-1]), np.lexsort(want.T[::-1])
    np.testing.assert_array_equal(have[o], want[w])
    np.testing.assert_array_equal(tac[0][2].taxel_x_mm, np.asarray(recs[0].taxel_positions)[:, 0])


def test_bulk_packing_equals_the_generic_encoder():
    """The numpy-packed 10 kHz messages are byte for byte mcap-ros2-support's encoding."""
    from mcap_ros2._dynamic import serialize_dynamic

    from hw.ros2.export import pack_force, pack_indentation
    from hw.ros2.msgs import msgdef

    rng = np.random.default_rng(0)
    ns = rng.integers(0, 2**60, 50)  # int32 seconds
    v = rng.normal(size=50)
    v[3] = np.nan
    enc = serialize_dynamic("geometry_msgs/msg/WrenchStamped",
                            msgdef("geometry_msgs/msg/WrenchStamped"))
    enc = enc["geometry_msgs/msg/WrenchStamped"]
    ind = serialize_dynamic("jaxpalp_msgs/msg/Indentation", msgdef("jaxpalp_msgs/msg/Indentation"))
    ind = ind["jaxpalp_msgs/msg/Indentation"]
    for i, (a, b) in enumerate(zip(pack_force(ns, v), pack_indentation(ns, 7, v), strict=True)):
        h = {"stamp": {"sec": int(ns[i]) // 10**9, "nanosec": int(ns[i]) % 10**9},
             "frame_id": "probe"}
        zero = {"x": 0.0, "y": 0.0, "z": 0.0}
        assert a.tobytes() == enc({"header": h, "wrench": {
            "force": {"x": 0.0, "y": 0.0, "z": float(v[i])}, "torque": zero}})
        assert b.tobytes() == ind({"header": h, "sequence": 7, "indentation_mm": float(v[i])})


def test_abort_result_and_calibration_logs(logs, short, tmp_path):
    _, got = short
    _, records, _ = read_log(logs["short"])
    for kind in ("abort", "result"):
        want = [r for r in records if r["type"] == kind]
        assert [json.loads(m.record_json) for _, _, m in got[f"/jaxpalp/{kind}"]] == want
    (_, _, a), = got["/jaxpalp/abort"]
    assert a.cause == "force_limit" and a.recording_file.endswith("_aborted.nc")
    (_, _, res), = got["/jaxpalp/result"]
    assert res.status == "aborted"
    out = tmp_path / "cal.mcap"
    assert main(["export", str(logs["cal"]), "--mcap", str(out), "--encoding", "ros2"]) == 0
    cal = _read(out)
    header, records, _ = read_log(logs["cal"])
    assert json.loads(cal["/jaxpalp/session"][0][2].header_json) == header
    assert cal["/jaxpalp/session"][0][2].kind == "calibration"
    want = [r for r in records if r["type"] == "sweep"]
    assert [json.loads(m.record_json) for _, _, m in cal["/jaxpalp/sweep"]] == want
    np.testing.assert_array_equal([m.prominence_n for _, _, m in cal["/jaxpalp/sweep"]],
                                  [r["features"]["prominence"] for r in want])
    np.testing.assert_array_equal([m.peak_width_mm for _, _, m in cal["/jaxpalp/sweep"]],
                                  [r["features"].get("peak_width_mm", np.nan) for r in want])
    assert "/jaxpalp/estimate" not in cal
    f, _ = _raw_f64(cal["/jaxpalp/force"], 44)
    np.testing.assert_array_equal(np.sort(f), np.sort(np.concatenate(
        [load_recording(logs["cal"], r["recording"]).force for r in want])))


def test_json_stays_the_default_and_bad_inputs(logs, tmp_path, capsys):
    out = tmp_path / "j.mcap"
    assert main(["export", str(logs["cal"]), "--mcap", str(out)]) == 0
    from mcap.reader import make_reader

    with open(out, "rb") as fh:
        enc = {c.message_encoding for c in make_reader(fh).get_summary().channels.values()}
    assert enc == {"json"}
    with pytest.raises(SystemExit) as e:
        main(["export", str(logs["cal"]), "--mcap", str(out), "--encoding", "ros1"])
    assert e.value.code == 2
    assert main(["export", str(logs["cal"]), "--mcap", str(out), "--encoding", "ros2",
                 "--force-block", "10"]) == 2
    assert "--force-block" in capsys.readouterr().err
    assert main(["export", str(tmp_path), "--mcap", str(out), "--encoding", "ros2"]) == 2


def test_message_package_definitions_parse():
    """Every jaxpalp_msgs message's full definition parses with rosbags' msg parser, and its
    dependencies are listed once each."""
    from rosbags.typesys import get_types_from_msg

    from hw.ros2.msgs import message_types, msgdef

    for t in message_types():
        d = msgdef(t)
        assert get_types_from_msg(d.split("=" * 80)[0], t)
        names = [line for line in d.splitlines() if line.startswith("MSG: ")]
        assert len(names) == len(set(names))
