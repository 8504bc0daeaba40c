"""The rig over ROS 2: the interface's conversions and checks (no rclpy needed), the
missing-extra messages, and, where rclpy and the built jaxpalp_msgs import, the reference
node and its client end to end (a session on the node equals the same session on --rig
sim; timeouts, the watchdog, refusals, a bad recording)."""

from __future__ import annotations

import importlib
import json
import sys
import threading
import types
import uuid
from types import SimpleNamespace

import numpy as np
import pytest

from hw.rig import RigStatus, SweepCommand
from hw.ros2 import import_rclpy
from hw.ros2.interface import (
    abort_from_reply,
    check_namespace,
    command_from_msg,
    fill_command,
    fill_recording,
    fill_status,
    limits_from_json,
    recording_from_msg,
    reply_number,
    status_from_msg,
)
from hw.safety import SafetyAbort, SafetyLimits
from hw.simrig import SimRig
from hw.zmq.protocol import WireError
from jaxpalp.extras import MissingExtraError

LATERAL = SweepCommand(0, "lateral", 0.68, (31.9, 0.0), 120.0, 30.0, 25.0)


def _recording_msg():
    return SimpleNamespace(direction="", stiffness_nm_per_rad=0.0, metadata_json="",
                           force_time=(), force=(), has_indentation=False, indentation=(),
                           position_time=(), x=(), y=(), has_tactile=False, tactile_time=(),
                           n_taxels=0, tactile=(), taxel_positions=())


@pytest.fixture(scope="module")
def recording():
    rig = SimRig(4.0, seed=1, model="table")
    rig.set_stiffness(0.68)
    return rig.sweep(LATERAL)


# -- the interface, on plain message objects ---------------------------------------------

def test_command_status_and_recording_round_trip(recording):
    back = command_from_msg(fill_command(SimpleNamespace(), LATERAL))
    assert back == LATERAL
    status = RigStatus("aborted", True, 0.7, (1.5, -2.0), float("nan"), 3, "force_limit", "x")
    got = status_from_msg(fill_status(SimpleNamespace(), status))
    assert got[:4] == status[:4] and got[5:] == status[5:] and np.isnan(got.zero_mm)
    msg = fill_recording(_recording_msg(), recording)
    assert recording.tactile is not None and msg.n_taxels == recording.tactile.shape[1]
    assert recording_from_msg(msg) == recording  # every stream and field, bit for bit


@pytest.mark.parametrize(("change", "match"), [
    ({"n_taxels": 5}, r"recording.tactile: expected frames x n_taxels \(5\)"),
    ({"metadata_json": "[1, 2]"}, "recording.metadata_json: expected a JSON object"),
    ({"metadata_json": "{"}, "recording.metadata_json: expected a JSON object"),
    ({"metadata_json": "[" * 40 + "]" * 40}, "metadata_json.*nest"),
    ({"direction": "diagonal"}, "recording: ValueError: direction"),
    ({"force": (1.0, 2.0)}, "recording: ValueError"),
    ({"direction": 3}, "recording.direction: expected a string"),
])
def test_a_bad_recording_names_its_field(recording, change, match):
    msg = fill_recording(_recording_msg(), recording)
    for k, v in change.items():
        setattr(msg, k, v)
    with pytest.raises(WireError, match=match):
        recording_from_msg(msg)


def test_replies_are_checked():
    ok = SimpleNamespace(ok=True, abort_cause="", error="")
    assert abort_from_reply(ok, "find_zero") is None
    abort = abort_from_reply(SimpleNamespace(ok=False, abort_cause="workspace",
                                             error="x: expected within"), "find_zero")
    assert isinstance(abort, SafetyAbort) and abort.cause == "workspace"
    with pytest.raises(WireError, match="find_zero.abort_cause: expected one of"):
        abort_from_reply(SimpleNamespace(ok=False, abort_cause="meltdown", error=""),
                         "find_zero")
    from hw.errors import RigError

    with pytest.raises(RigError, match="set_stiffness: busy"):
        abort_from_reply(SimpleNamespace(ok=False, abort_cause="", error="busy"),
                         "set_stiffness")
    for bad in (float("nan"), float("inf"), True, "1"):
        with pytest.raises(WireError, match="zero_mm: expected a finite number"):
            reply_number(bad, "zero_mm")
    status = fill_status(SimpleNamespace(), RigStatus("idle", True, 0.7, (0, 0), 0.0, 0, None))
    for field, value, match in (("state", "dancing", "status.state: expected idle"),
                                ("last_abort", "oops", "status.last_abort: expected one of"),
                                ("position_mm", [1.0], "status.position_mm: expected 2")):
        bad = SimpleNamespace(**{**vars(status), field: value})
        with pytest.raises(WireError, match=match):
            status_from_msg(bad)
    limits = SafetyLimits(max_force_n=9.0)
    assert limits_from_json(json.dumps(limits.to_dict())) == limits
    with pytest.raises(WireError, match="limits_json: safety: unknown keys"):
        limits_from_json('{"max_torque": 1}')


@pytest.mark.parametrize("bad", ["", "/", "9rig", "a//b", "a-b", None])
def test_namespace_must_be_a_ros_name(bad):
    with pytest.raises(ValueError, match="namespace: expected a ROS 2 namespace|namespace: "
                                         "expected a string"):
        check_namespace(bad)
    assert check_namespace("jaxpalp/rig_1/") == "/jaxpalp/rig_1"


# -- missing pieces ----------------------------------------------------------------------

def test_missing_rclpy_names_the_extra_and_a_missing_build_says_how(monkeypatch, tmp_path,
                                                                     capsys):
    from jaxpalp.cli import main

    monkeypatch.setitem(sys.modules, "rclpy", None)
    with pytest.raises(MissingExtraError, match=r"rclpy is not installed: it comes with the "
                                                r"'ros2-rig' extra \(pip install "
                                                r"'jaxpalp\[ros2-rig\]'\)"):
        import_rclpy()
    argv = ["palpate", "--rig", "ros2:/lab/rig", "--sim-model", "table", "--log",
            str(tmp_path / "log")]
    assert main(argv) == 2
    assert "jaxpalp[ros2-rig]" in capsys.readouterr().err
    assert not (tmp_path / "log").exists()  # nothing started
    monkeypatch.setitem(sys.modules, "rclpy", types.ModuleType("rclpy"))
    monkeypatch.setitem(sys.modules, "jaxpalp_msgs", None)
    with pytest.raises(MissingExtraError, match="jaxpalp_msgs .* is not built for this Python"
                                                ".*tools/build_jaxpalp_msgs.sh"):
        import_rclpy()
    assert main(["palpate", "--rig", "ros2:9lab", "--sim-model", "table", "--log",
                 str(tmp_path / "log")]) == 2
    assert "--rig ros2:NAMESPACE: namespace: expected a ROS 2 namespace" in \
        capsys.readouterr().err


# -- end to end over ROS 2 (rclpy and the built jaxpalp_msgs) ----------------------------

def _ros2():
    try:
        return import_rclpy()
    except MissingExtraError as e:
        pytest.skip(str(e))


@pytest.fixture(scope="module")
def ros2():
    _ros2()
    return importlib.import_module("hw.ros2.node"), importlib.import_module("hw.ros2.client")


def _namespace() -> str:
    return f"/jaxpalp_test_{uuid.uuid4().hex[:12]}"


def _comparable(records):
    """Records without what differs between two runs of one session (wall-clock times)."""
    drop = {"time_unix_s", "compute_s", "crc32"}
    return [{k: v for k, v in r.items() if k not in drop} for r in records]


def test_session_on_the_node_equals_the_session_on_sim(ros2, tmp_path):
    """``rig-server --ros2 NS`` in its own process, ``palpate --rig ros2:NS`` in this one:
    the records and recording files of ``palpate --rig sim``."""
    import os
    import signal
    import subprocess

    from hw.runlog import read_log
    from jaxpalp.cli import main

    ns = _namespace()
    phantom = ["--sim-model", "table", "--depth", "2", "--seed", "3"]
    server = subprocess.Popen(
        [sys.executable, "-m", "jaxpalp.cli", "rig-server", "--ros2", ns, *phantom,
         "--idle-timeout", "120"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    try:
        banner = server.stdout.readline()
        assert f"as the ROS 2 node {ns}/rig" in banner, server.stderr.read()
        argv = ["palpate", *phantom, "--timeout", "20", "--log", str(tmp_path / "ros2")]
        assert main([*argv[:-2], "--rig", f"ros2:{ns}", *argv[-2:]]) == 0
    finally:
        server.send_signal(signal.SIGINT)
        assert server.wait(30) == 0
    assert main(["palpate", *phantom, "--rig", "sim", "--log", str(tmp_path / "sim")]) == 0
    h2, r2, _ = read_log(tmp_path / "ros2")
    hs, rs, _ = read_log(tmp_path / "sim")
    assert h2["rig"]["kind"] == "ros2" and h2["rig"]["remote"]["kind"] == "sim"
    assert len(r2) > 2 and _comparable(r2) == _comparable(rs)
    names = sorted(p.name for p in (tmp_path / "sim" / "sweeps").iterdir())
    assert names == sorted(p.name for p in (tmp_path / "ros2" / "sweeps").iterdir())
    for name in names:
        assert (tmp_path / "ros2" / "sweeps" / name).read_bytes() == \
            (tmp_path / "sim" / "sweeps" / name).read_bytes()


class _SlowRig(SimRig):
    """A SimRig whose sweeps last until stopped (a rig that answers but never ends)."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.stops = 0
        self._released = threading.Event()

    def sweep(self, command):
        self._released.wait(30.0)
        self._released.clear()
        raise SafetyAbort("stop", f"sweep {command.sequence} stopped on request")

    def stop(self):
        self.stops += 1
        self._released.set()


def test_timeouts_watchdog_refusals_and_a_bad_recording(ros2, monkeypatch):
    from hw.errors import RigProtocolError, RigTimeout

    node_mod, client_mod = ros2
    with pytest.raises(RigTimeout, match="no rig node within 0.3 s"):
        client_mod.Ros2Rig(_namespace(), timeout_s=0.3)
    short = SweepCommand(0, "lateral", 0.68, (31.9, 0.0), 3.0, 30.0, 25.0)
    ns = _namespace()
    slow = _SlowRig(4.0, seed=1, model="table")
    with node_mod.RigNode(slow, ns, feedback_s=0.05, sweep_overhead_s=0.1), \
            client_mod.Ros2Rig(ns, timeout_s=2.0, watchdog_s=0.3) as rig:
        assert rig.set_stiffness(0.68) == 0.68
        with pytest.raises(SafetyAbort, match="watchdog: .* not finished within"):
            rig.sweep(short)
        assert slow.stops >= 1  # the client stopped the rig on its way out
    ns = _namespace()
    strict = SafetyLimits(max_force_n=1.0)
    with node_mod.RigNode(SimRig(4.0, seed=1, model="table"), ns, safety=strict), \
            client_mod.Ros2Rig(ns, timeout_s=5.0, safety=SafetyLimits(max_force_n=12.0)) as rig:
        assert rig.limits.max_force_n == 1.0 and rig.remote["kind"] == "sim"
        with pytest.raises(SafetyAbort, match="stiffness: .*got 2.0"):
            rig.set_stiffness(2.0)
        with pytest.raises(SafetyAbort, match="workspace: find_zero y"):
            rig.find_zero(0.0, 900.0)
        rig.set_stiffness(0.68)
        with pytest.raises(SafetyAbort, match="force_limit") as e:
            rig.sweep(LATERAL)
        assert e.value.recording is not None
        rig.stop()
        assert rig.status().sweeps == 1
        real = node_mod.fill_recording

        def garbled(msg, rec):
            real(msg, rec)
            msg.n_taxels = msg.n_taxels + 1
            return msg

        monkeypatch.setattr(node_mod, "fill_recording", garbled)
        with pytest.raises(RigProtocolError, match="recording.tactile: expected frames"):
            rig.sweep(SweepCommand(1, "longitudinal", 0.68, (40.0, 60.0), 3.0, 30.0, 4.0))
