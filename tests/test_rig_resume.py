"""Resume that can neither repeat nor lose a sweep: kill points around every append of
the run log (between an abort and its result included), a full disk, a raw recording
whose processing failed, a tampered sweep file, a ``../`` file name, two resumers,
limits made stricter (never looser) on resume."""

from __future__ import annotations

import json
import os
import warnings

import pytest
from hw_reference import scipy_features

from hw.faults import CountingRig, Crash, write_faults
from hw.runlog import RunLog, RunLogBusy, RunLogWarning, encode_record, read_log
from hw.runner import resume, run_session
from hw.safety import SafetyLimits
from hw.simrig import SimRig

#: (depth mm, seed, force limit N): a session of three sweeps; one aborted at its first.
SCENARIOS = {"completed": (2.0, 3, 15.0), "aborted": (2.0, 3, 3.0)}


def _rig(scenario):
    depth, seed, force = SCENARIOS[scenario]
    return CountingRig(SimRig(depth, (20.0, 60.0), seed=seed, model="table",
                              safety=SafetyLimits(max_force_n=force)))


def _run(ctrl, scenario, log, rig=None):
    return run_session(rig or _rig(scenario), ctrl, log, seed=SCENARIOS[scenario][1],
                       process=scipy_features, progress=False)


def _resume(ctrl, scenario, log, rig=None, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RunLogWarning)  # the torn last line
        return resume(log, rig or _rig(scenario), ctrl, process=scipy_features,
                      progress=False, **kw)


def _durable(log):
    """Sequences whose raw recording (a sweep record, or the pending file) or abort the
    log holds: the rig must not be asked for them again."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RunLogWarning)
        _, records, _ = read_log(log)
    pending = log / "pending.json"
    extra = {json.loads(pending.read_text())["sequence"]} if pending.exists() else set()
    return {r["sequence"] for r in records if r["type"] in ("sweep", "abort")} | extra


def _types(log):
    """(type, sequence) of a log's records but its "resume" ones."""
    _, records, _ = read_log(log)
    return [(r["type"], r.get("sequence")) for r in records if r["type"] != "resume"]


def _sweeps(log):
    _, records, _ = read_log(log)
    return [(r["sequence"], r["observation"], r["recording"]["sha256"])
            for r in records if r["type"] == "sweep"]


@pytest.fixture(scope="module")
def references(ctrl, tmp_path_factory):
    out = {}
    for scenario in SCENARIOS:
        log = tmp_path_factory.mktemp("ref") / scenario
        with write_faults(None) as count:
            res = _run(ctrl, scenario, log)
        out[scenario] = (res, _sweeps(log), count.appends, log)
    return out


def _resume_checked(ctrl, scenario, log, at, mode):
    """Resume with a fault at append ``at`` of the resumed process; returns the result or
    None (killed again). The rig must not be asked for a sweep the log already holds."""
    durable, rig = _durable(log), _rig(scenario)
    try:
        with write_faults(at, mode):
            res = _resume(ctrl, scenario, log, rig)
    except (Crash, OSError):
        res = None
    assert not durable & set(rig.swept), (at, mode, durable, rig.swept)  # none repeated
    return res


@pytest.mark.parametrize("mode", ["torn", "after", "enospc"])
def test_kill_at_every_append_in_a_chain_of_resumes(ctrl, references, tmp_path, mode):
    """Killed at the first append, then each resume killed one append further (the resume
    record itself too), until a resume completes: every append of the session is a kill
    point once ("enospc": a full disk), and the end is the uninterrupted session's."""
    ref, ref_sweeps, appends, _ = references["completed"]
    log = tmp_path / "log"
    with write_faults(0, mode), pytest.raises((Crash, OSError)):
        _run(ctrl, "completed", log)
    assert _resume_checked(ctrl, "completed", log, 0, mode) is None  # at the resume record
    # a torn or failed append is redone by the next resume (its append 1): strike after it
    at, kills, res = (1 if mode == "after" else 2), 2, None
    while res is None:
        res = _resume_checked(ctrl, "completed", log, at, mode)
        kills += res is None
        assert kills <= 2 * appends, "the resumes make no progress"
    assert kills >= appends  # each append of the session struck once (and resume records)
    assert (res.status, res.result) == (ref.status, ref.result)
    assert _sweeps(log) == ref_sweeps  # none lost, none twice
    assert _types(log) == _types(references["completed"][3])  # every record, once


@pytest.mark.parametrize("mode", ["torn", "line", "after", "enospc"])
def test_kill_an_aborting_session_at_its_append(ctrl, references, tmp_path, mode):
    ref, _, appends, _ = references["aborted"]
    assert appends == 1  # the abort and the result: one write
    log = tmp_path / "log"
    with write_faults(0, mode), pytest.raises((Crash, OSError)):
        _run(ctrl, "aborted", log)
    res = _resume_checked(ctrl, "aborted", log, None, mode)
    assert (res.status, res.result, res.abort["cause"]) == (ref.status, ref.result,
                                                            "force_limit")
    assert _types(log) == [("abort", 0), ("result", None)]


def test_abort_and_result_are_one_append_and_the_abort_is_terminal(ctrl, references, tmp_path):
    ref, _, appends, _ = references["aborted"]
    assert ref.status == "aborted" and appends == 1  # abort + result: one write
    log = tmp_path / "a"
    with write_faults(0, "line"), pytest.raises(Crash):  # the abort durable, not the result
        _run(ctrl, "aborted", log)
    rig = _rig("aborted")
    res = _resume(ctrl, "aborted", log, rig)
    assert res.status == "aborted" and res.abort["cause"] == "force_limit"
    assert rig.swept == []  # the aborted command is not sent again
    _, records, _ = read_log(log)
    assert [r["type"] for r in records] == ["abort", "result"]


def test_a_sweep_whose_processing_raises_is_processed_on_resume_not_swept_again(
        ctrl, references, tmp_path):
    ref, ref_sweeps, _, _ = references["completed"]
    calls = {"n": 0}

    def flaky(rec):
        calls["n"] += 1
        if calls["n"] == 2:
            raise RuntimeError("feature extraction failed")
        return scipy_features(rec)

    log = tmp_path / "a"
    with pytest.raises(RuntimeError, match="feature extraction failed"):
        run_session(_rig("completed"), ctrl, log, seed=3, process=flaky, progress=False)
    _, records, _ = read_log(log)
    assert [r["type"] for r in records][-1] == "belief"  # of sweep 0; sweep 1 is pending:
    assert json.loads((log / "pending.json").read_text())["sequence"] == 1  # fsynced first
    rig = _rig("completed")
    res = _resume(ctrl, "completed", log, rig)
    assert res.result == ref.result and _sweeps(log) == ref_sweeps
    assert 1 not in rig.swept


def _crashed_after_two_sweeps(ctrl, log):
    with write_faults(3, "after"), pytest.raises(Crash):  # sweep, belief x 2 written
        _run(ctrl, "completed", log)


def _rewrite_record(log, index, change):
    p = log / "records.jsonl"
    lines = p.read_bytes().splitlines(keepends=True)
    rec = json.loads(lines[index])
    rec.pop("crc32")
    change(rec)
    lines[index] = encode_record(rec)
    p.write_bytes(b"".join(lines))


def test_resume_refuses_a_tampered_file_and_a_name_outside_sweeps(ctrl, tmp_path):
    log = tmp_path / "a"
    _crashed_after_two_sweeps(ctrl, log)
    f = log / "sweeps" / "sweep_0001.nc"
    data = bytearray(f.read_bytes())
    data[len(data) // 2] ^= 0xFF
    f.write_bytes(bytes(data))
    with pytest.raises(ValueError, match=r"records\[sweep 1\]: sweeps/sweep_0001.nc: "
                                         r"expected SHA-256"):
        _resume(ctrl, "completed", log)
    log = tmp_path / "b"
    _crashed_after_two_sweeps(ctrl, log)
    (tmp_path / "outside.nc").write_bytes((log / "sweeps" / "sweep_0000.nc").read_bytes())
    for name in ("../outside.nc", "sweeps/../../outside.nc", str(tmp_path / "outside.nc")):
        _rewrite_record(log, 0, lambda r, n=name: r["recording"].update(file=n))
        with pytest.raises(ValueError, match=r"records\[sweep 0\]: recording.file: expected "
                                             r"sweeps/sweep_NNNN"):
            _resume(ctrl, "completed", log)
    os.symlink(tmp_path / "outside.nc", log / "sweeps" / "sweep_0009.nc")
    _rewrite_record(log, 0, lambda r: r["recording"].update(file="sweeps/sweep_0009.nc"))
    with pytest.raises(ValueError, match="resolves outside sweeps/"):
        _resume(ctrl, "completed", log)


def test_two_resumers_on_one_log(ctrl, tmp_path):
    log = tmp_path / "a"
    _crashed_after_two_sweeps(ctrl, log)
    size = (log / "records.jsonl").stat().st_size
    with RunLog.open(log):  # the first resumer holds the lock
        with pytest.raises(RunLogBusy, match="is open in another process"):
            _resume(ctrl, "completed", log)
    assert (log / "records.jsonl").stat().st_size == size  # the second wrote nothing
    assert _resume(ctrl, "completed", log).status == "completed"  # lock released


def test_limits_may_be_made_stricter_on_resume_never_looser(ctrl, tmp_path):
    log = tmp_path / "a"
    _crashed_after_two_sweeps(ctrl, log)
    with pytest.raises(ValueError, match=r"safety.max_force_n: expected <= 15.0, got 20.0"):
        _resume(ctrl, "completed", log, safety=SafetyLimits(max_force_n=20.0))
    with pytest.raises(ValueError, match=r"safety.x_range_mm: expected within \[-150.0, 200.0"):
        _resume(ctrl, "completed", log, safety=SafetyLimits(x_range_mm=(-200.0, 0.0)))
    strict = SafetyLimits(max_force_n=14.0, watchdog_s=5.0)
    with write_faults(0, "after"), pytest.raises(Crash):  # crash right after the resume record
        _resume(ctrl, "completed", log, safety=strict)
    _, records, _ = read_log(log)
    assert records[-1]["type"] == "resume" and records[-1]["safety"] == strict.to_dict()
    with pytest.raises(ValueError, match=r"safety.max_force_n: expected <= 14.0, got 15.0"):
        _resume(ctrl, "completed", log, safety=SafetyLimits())  # the header's: now looser
    assert _resume(ctrl, "completed", log).status == "completed"  # 14 N, as last resumed
