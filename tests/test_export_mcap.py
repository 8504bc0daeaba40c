"""``jaxpalp export LOGDIR --mcap OUT.mcap`` (``hw.export_mcap``): read back with the
``mcap`` package's reader, the counts and values equal the run log's and its recordings'.

The logs are a real session on the SimRig and one aborted by the force limit
(``tests/view_logs.py``, made once per test run)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from view_logs import shared_logs

from hw.runlog import RECORDS_FILE, load_recording, read_log
from jaxpalp.cli import main

mcap_reader = pytest.importorskip("mcap.reader", reason="the mcap extra is not installed")


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """The shared logs' directory (``tests/view_logs.py``)."""
    return shared_logs(tmp_path_factory)["done"].parent


def _read(path):
    out = {}
    with open(path, "rb") as fh:
        reader = mcap_reader.make_reader(fh)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            assert json.loads(schema.data)["type"] == "object"
            out.setdefault(channel.topic, []).append((message.log_time,
                                                      json.loads(message.data)))
    return out


def _nan(v):
    return np.nan if v is None else v


def test_session_records_and_streams_read_back_equal(logs, tmp_path, capsys):
    log = logs / "done"
    out = tmp_path / "s.mcap"
    assert main(["export", str(log), "--mcap", str(out), "--force-block", "100"]) == 0
    assert "messages" in capsys.readouterr().out
    header, records, _ = read_log(log)
    got = _read(out)
    assert [m for _, m in got["/jaxpalp/session"]] == [header]
    for kind in ("sweep", "belief", "result"):
        want = [r for r in records if r["type"] == kind]
        assert [m for _, m in got[f"/jaxpalp/{kind}"]] == want
    sweeps = [r for r in records if r["type"] == "sweep"]
    assert len(sweeps) >= 4
    for s in sweeps:
        rec = load_recording(log, s["recording"])
        seq = s["sequence"]
        force = [m for _, m in got["/jaxpalp/force"] if m["sequence"] == seq]
        assert len(force) == -(-len(rec.force) // 100)
        np.testing.assert_array_equal(np.concatenate([m["t_s"] for m in force]),
                                      np.asarray(rec.force_time, np.float64))
        np.testing.assert_array_equal(
            np.concatenate([[_nan(v) for v in m["force_n"]] for m in force]),
            np.asarray(rec.force, np.float64))
        pos = [(t, m) for t, m in got["/jaxpalp/position"] if m["sequence"] == seq]
        assert len(pos) == len(rec.x)
        np.testing.assert_array_equal([m["x_mm"] for _, m in pos], np.asarray(rec.x))
        np.testing.assert_array_equal([m["y_mm"] for _, m in pos], np.asarray(rec.y))
        # the recording's clock, its last force sample at the sweep record's time
        dt = np.diff([t for t, _ in pos]) * 1e-9
        np.testing.assert_allclose(dt, np.diff(rec.position_time), atol=2e-9)
        t_last = pos[-1][0] * 1e-9 + (rec.force_time[-1] - rec.position_time[-1])
        assert t_last == pytest.approx(s["time_unix_s"], abs=1e-6)
        tac = [m for _, m in got["/jaxpalp/tactile"] if m["sequence"] == seq]
        assert len(tac) == rec.tactile.shape[0]
        np.testing.assert_array_equal([m["taxels"] for m in tac], np.asarray(rec.tactile))


def test_aborted_partial_recording_one_message_per_sample(logs, tmp_path):
    from hw.export_mcap import export_mcap

    log = logs / "aborted"
    _, records, _ = read_log(log)
    abort = next(r for r in records if r["type"] == "abort")
    counts = export_mcap(log, tmp_path / "a.mcap")
    rec = load_recording(log, abort["recording"])
    got = _read(tmp_path / "a.mcap")
    assert [m for _, m in got["/jaxpalp/abort"]] == [abort]
    assert counts["/jaxpalp/force"] == len(got["/jaxpalp/force"]) == len(rec.force)
    np.testing.assert_array_equal([_nan(m["force_n"]) for _, m in got["/jaxpalp/force"]],
                                  np.asarray(rec.force, np.float64))
    np.testing.assert_array_equal([m["t_s"] for _, m in got["/jaxpalp/force"]],
                                  np.asarray(rec.force_time, np.float64))


def test_calibration_log_exports_its_sweeps(logs, tmp_path):
    from hw.export_mcap import export_mcap

    log = logs / "cal"
    _, records, _ = read_log(log)
    sweeps = [r for r in records if r["type"] == "sweep"]
    counts = export_mcap(log, tmp_path / "c.mcap", force_block=1000)
    got = _read(tmp_path / "c.mcap")
    assert [m for _, m in got["/jaxpalp/sweep"]] == sweeps
    n = [len(load_recording(log, r["recording"]).x) for r in sweeps]
    assert counts["/jaxpalp/position"] == sum(n) == len(got["/jaxpalp/position"])


def test_bad_inputs_exit_2(logs, tmp_path, capsys):
    assert main(["export", str(tmp_path), "--mcap", str(tmp_path / "x.mcap")]) == 2
    assert "expected a run log directory" in capsys.readouterr().err
    assert main(["export", str(logs / "done"), "--mcap", str(tmp_path / "x.mcap"),
                 "--force-block", "0"]) == 2
    assert "force_block: expected an integer >= 1" in capsys.readouterr().err
    # a recording changed after it was logged: refused by its SHA-256, nothing written
    import shutil

    log = tmp_path / "changed"
    shutil.copytree(logs / "done", log)
    first = json.loads((log / RECORDS_FILE).read_bytes().splitlines()[0])
    p = log / first["recording"]["file"]
    data = p.read_bytes()
    p.write_bytes(data[:-1] + bytes([data[-1] ^ 1]))
    assert main(["export", str(log), "--mcap", str(tmp_path / "y.mcap")]) == 2
    assert "SHA-256" in capsys.readouterr().err
    assert not (tmp_path / "y.mcap").exists() and not (tmp_path / "y.mcap.tmp").exists()
