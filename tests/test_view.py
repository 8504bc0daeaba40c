"""The live view (``hw.view``, ``jaxpalp view``) in a real browser: headless Chromium (the
distribution's, ``make test`` installs it) driven by playwright, never a downloaded one.

The logs are real (``tests/view_logs.py``: the runner on the SimRig, made once per test
run); the "running" session is the completed session's log written again, record by
record, while the page is open, then torn, resumed through ``RunLog.open`` and
finished."""

from __future__ import annotations

import fcntl
import json
import math
import os
import shutil
import socket
import threading
import time
import urllib.error
import urllib.request
import warnings

import numpy as np
import pytest
from hw_reference import sweeping_period
from scipy.signal import savgol_filter
from view_logs import calibration_plan, shared_logs

from hw.runlog import (
    HEADER_FILE,
    LOCK_FILE,
    RECORDS_FILE,
    RunLog,
    RunLogWarning,
    load_recording,
    read_log,
)
from hw.view import LogFollower, ViewServer, state
from jaxpalp.cli import main

CHROMIUM = shutil.which("chromium")
needs_browser = pytest.mark.skipif(
    CHROMIUM is None, reason="chromium is not installed (make test installs it with apt-get)")


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """A completed and an aborted session's logs, a partial calibration's (shared)."""
    return shared_logs(tmp_path_factory)


@pytest.fixture(scope="module")
def browser():
    if CHROMIUM is None:
        pytest.skip("chromium is not installed (make test installs it with apt-get)")
    from playwright.sync_api import sync_playwright

    pw = sync_playwright().start()
    b = pw.chromium.launch(executable_path=CHROMIUM)
    yield b
    b.close()
    pw.stop()


def _page(browser, url):
    page = browser.new_page(viewport={"width": 1300, "height": 900})
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    return page, errors


def _row_cells(page, seq):
    return page.eval_on_selector_all(
        f'#sweeps tbody tr[data-sequence="{seq}"] td',
        "tds => tds.map(td => [td.className, td.textContent, td.dataset.value ?? null])")


def _check_row(page, sweep, belief):
    """The row of a sweep shows the log's numbers (text and exact value)."""
    cells = {c: (t, v) for c, t, v in _row_cells(page, sweep["sequence"])}
    obs, cmd = sweep["observation"], sweep["command"]
    want = {"direction": (cmd["direction"], None),
            "stiffness": (cmd["stiffness_nm_per_rad"], 2),
            "prominence": (obs["prominence_n"], 3), "p_nodule": (belief["p_nodule"], 5),
            "max_p_depth": (belief["max_p_depth"], 3),
            "info_gain": (belief["info_gain_nats"], 3),
            "compute_ms": (1e3 * belief["compute_s"], 1)}
    w = obs.get("peak_width_mm")
    if w is not None:  # a longitudinal sweep's peak width (the belief's second observation)
        want["peak_width"] = (w, 2)
    else:
        assert cells["peak_width"] == ("-", "")
    for name, (v, d) in want.items():
        text, value = cells[name]
        if d is None:
            assert text == v
        else:
            assert text == f"{v:.{d}f}", name
            assert float(value) == pytest.approx(v, rel=1e-12, abs=0), name


def _wait_rows(page, n, timeout_ms=20000):
    page.wait_for_function(
        f"""() => {{ const r = document.querySelectorAll('#sweeps tbody tr');
                     return r.length >= {n} &&
                       r[{n - 1}].querySelector('td.info_gain').dataset.value !== ''; }}""",
        timeout=timeout_ms)


def _lines(log):
    return (log / RECORDS_FILE).read_bytes().splitlines(keepends=True)


@needs_browser
def test_running_session_follows_appends_a_torn_line_and_a_resume(logs, browser, tmp_path):
    src = logs["done"]
    header, records, _ = read_log(src)
    lines = _lines(src)
    live = tmp_path / "live"
    (live / "sweeps").mkdir(parents=True)
    (live / HEADER_FILE).write_bytes((src / HEADER_FILE).read_bytes())
    (live / RECORDS_FILE).write_bytes(b"")

    def write(i):  # record i as the runner wrote it: its recording first
        ref = records[i].get("recording")
        if ref is not None:
            shutil.copy(src / ref["file"], live / ref["file"])
        with open(live / RECORDS_FILE, "ab") as fh:
            fh.write(lines[i])

    # the first three sweeps (sweep + belief records), appended over time
    first = [i for i, r in enumerate(records) if r["type"] == "belief"][2] + 1
    paused = threading.Event()

    def writer():
        for i in range(first):
            write(i)
            time.sleep(0.05)
        paused.set()

    # the writing process holds the log's lock, as RunLog does
    lock = os.open(live / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    fcntl.flock(lock, fcntl.LOCK_EX)
    with ViewServer(live, 0) as srv:
        page, errors = _page(browser, srv.url)
        threading.Thread(target=writer, daemon=True).start()
        _wait_rows(page, 3)
        assert paused.wait(5)
        assert page.get_attribute("#status", "data-state") == "running"
        sweeps = [r for r in records if r["type"] == "sweep"]
        beliefs = {r["sequence"]: r for r in records if r["type"] == "belief"}
        for s in sweeps[:3]:
            _check_row(page, s, beliefs[s["sequence"]])
        # the third sweep's curves (the one JAX compilation of a longitudinal sweep's
        # length), then one more sweep: on the page within a second of its append
        page.wait_for_function(
            "document.querySelector('#signal').dataset.file === "
            f"'{sweeps[2]['recording']['file']}'", timeout=40000)
        nxt = [i for i, r in enumerate(records) if r["type"] == "belief"][3]
        t0 = time.monotonic()
        for i in range(first, nxt + 1):
            write(i)
        _wait_rows(page, 4, timeout_ms=5000)
        assert time.monotonic() - t0 < 1.0
        # a torn last line (a crash mid-append): shown as such, the sweeps stay
        torn = lines[nxt + 1][: len(lines[nxt + 1]) // 2]
        with open(live / RECORDS_FILE, "ab") as fh:
            fh.write(torn)
        page.wait_for_selector("#corrupt:not([hidden])", timeout=5000)
        assert "truncated" in page.inner_text("#corrupt")
        assert len(page.query_selector_all("#sweeps tbody tr")) == 4
        # ... and the writer dies: nobody holds the lock, the session is not running
        os.close(lock)
        page.wait_for_selector('#status[data-state="stopped"]', timeout=5000)
        # another process resumes: the torn line is cut off, a resume record, the rest
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RunLogWarning)  # the torn line, cut off
            log = RunLog.open(live)
        with log:
            log.append({"type": "resume", "time_unix_s": time.time(), "sweeps": 4,
                        "rig": header["rig"], "safety": header["safety"]})
            for i in range(nxt + 1, len(records)):
                ref = records[i].get("recording")
                if ref is not None:
                    shutil.copy(src / ref["file"], live / ref["file"])
                log.append(records[i])
        page.wait_for_selector('#status[data-state="completed"]', timeout=5000)
        assert "resumed 1x" in page.inner_text("#status")
        assert page.is_hidden("#corrupt")
        _wait_rows(page, len(sweeps))
        for s in sweeps:
            _check_row(page, s, beliefs[s["sequence"]])
        # the last sweep's force, its curves and the logged peak (jaxpalp.signal compiles)
        last = sweeps[-1]
        page.wait_for_function(
            f"document.querySelector('#signal').dataset.file === '{last['recording']['file']}'",
            timeout=40000)
        prom = float(page.get_attribute("#signal-title", "data-prominence"))
        assert prom == last["features"]["prominence"]
        assert len(page.query_selector_all("#signal path")) >= 3  # raw, smoothed, baseline
        # the drawn curves against scipy: Savitzky-Golay (float32 pipeline) and P3
        with urllib.request.urlopen(srv.url + "api/signal?file=" + last["recording"]["file"],
                                    timeout=30) as r:
            g = json.loads(r.read())
        rec = load_recording(src, last["recording"])
        ref = savgol_filter(np.asarray(rec.force, np.float64), 1501, 3, mode="interp")
        t = np.asarray(rec.force_time) - rec.force_time[0]
        i = np.searchsorted(t, g["smoothed"]["t_s"])
        np.testing.assert_allclose(g["smoothed"]["force_n"], ref[i], atol=2e-4)
        t0, t1 = sweeping_period(rec)
        np.testing.assert_allclose(g["p3_s"], [t0 - rec.force_time[0], t1 - rec.force_time[0]],
                                   atol=0.021)  # one 50 Hz sample
        page.wait_for_selector('#tactile[data-sequence="0"] circle', timeout=10000)
        assert len(page.query_selector_all("#tactile circle")) == 7  # the lateral sweep's
        shot = tmp_path / "view.png"
        page.screenshot(path=str(shot), full_page=True)
        assert shot.stat().st_size > 30_000
        assert errors == []
        page.close()


@needs_browser
def test_finished_session_shows_the_estimate(logs, browser):
    header, records, _ = read_log(logs["done"])
    result = records[-1]
    depths = np.asarray(header["controller"]["depths_mm"])
    last_belief = [r for r in records if r["type"] == "belief"][-1]
    with ViewServer(logs["done"], 0) as srv:
        page, errors = _page(browser, srv.url)
        page.wait_for_selector('#status[data-state="completed"]', timeout=10000)
        n = result["sweeps"]
        _wait_rows(page, n)
        assert len(page.query_selector_all("#sweeps tbody tr")) == n
        text = page.inner_text("#result")
        assert f"depth {result['depth_mm']:.2f} mm" in text
        assert f"({result['x_mm']:.1f}, {result['y_mm']:.1f}) mm" in text
        # Eq. 5 from the logged P(d), independently
        p = np.asarray(last_belief["p_depth"])
        eq5 = float(np.sum(p * depths) / np.sum(p))
        assert float(page.get_attribute("#estimate", "data-depth")) == pytest.approx(eq5,
                                                                                     abs=1e-12)
        assert abs(eq5 - result["depth_mm"]) < 1e-5
        # heat strip: one row of cells per belief; plan view: one line per sweep
        assert len(page.query_selector_all("#heat rect")) == n * len(depths)
        assert len(page.query_selector_all("#plan line[stroke-width='2']")) == n
        assert len(page.query_selector_all("#plan circle.nodule")) == 1  # the rig's nodule
        assert errors == []
        page.close()


@needs_browser
def test_aborted_session_shows_its_cause_and_partial_recording(logs, browser):
    _, records, _ = read_log(logs["aborted"])
    abort = next(r for r in records if r["type"] == "abort")
    with ViewServer(logs["aborted"], 0) as srv:
        page, errors = _page(browser, srv.url)
        page.wait_for_selector('#status[data-state="aborted"]', timeout=10000)
        assert f"force_limit: {abort['detail']}" in page.inner_text("#status")
        assert page.query_selector_all("#sweeps tbody tr") == []
        page.wait_for_function(
            f"document.querySelector('#signal').dataset.file === '{abort['recording']['file']}'",
            timeout=40000)
        title = page.inner_text("#signal-title")
        assert "(aborted, partial)" in title and "no sweeping period" in title
        assert len(page.query_selector_all("#signal path")) >= 1  # the raw force
        assert errors == []
        page.close()


@needs_browser
def test_calibration_progress_eta_and_distributions(logs, browser):
    from jaxpalp.lab.calibration_plan import format_duration

    plan = calibration_plan()
    header, records, _ = read_log(logs["cal"])
    eta = sum(plan.sweep_s(i, header["overhead_s"]) for i in range(4, len(plan)))
    with ViewServer(logs["cal"], 0) as srv:
        page, errors = _page(browser, srv.url)
        page.wait_for_selector("#calibration:not([hidden])", timeout=10000)
        assert page.inner_text("#progress") == f"4 / {len(plan)}"
        # stopped after 4 sweeps (stop_after), no process writing it
        assert page.get_attribute("#status", "data-state") == "stopped"
        assert float(page.get_attribute("#eta", "data-seconds")) == pytest.approx(eta)
        assert page.inner_text("#eta") == format_duration(eta)
        finite = [r for r in records if r["type"] == "sweep"
                  and r["features"]["prominence"] is not None]
        assert len(page.query_selector_all("circle.point")) == len(finite)
        assert errors == []
        page.close()


# -- bad input (no browser) ------------------------------------------------------------


def test_not_a_run_log_other_version_and_port_in_use_exit_2(logs, tmp_path, capsys):
    assert main(["view", str(tmp_path)]) == 2
    assert "expected a run log directory with session.json" in capsys.readouterr().err
    other = tmp_path / "v2"
    other.mkdir()
    h = json.loads((logs["done"] / HEADER_FILE).read_text())
    (other / HEADER_FILE).write_text(json.dumps({**h, "schema_version": 2}))
    assert main(["view", str(other)]) == 2
    assert "schema_version" in capsys.readouterr().err
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert main(["view", str(logs["done"]), "--port", str(port)]) == 2
    assert f"127.0.0.1:{port} is in use" in capsys.readouterr().err


def test_follower_reports_corruption_and_the_server_refuses_unnamed_files(logs, tmp_path):
    log = tmp_path / "c"
    shutil.copytree(logs["done"], log)
    follower = LogFollower(log)
    lines = _lines(log)
    st = state(follower.snapshot(), log)
    assert st["corrupt"] is None and len(st["sweeps"]) == sum(
        json.loads(ln)["type"] == "sweep" for ln in lines)
    # a corrupt last line: the state says so and keeps every earlier record
    (log / RECORDS_FILE).write_bytes(b"".join(lines[:-1]) + b'{"type": "result"}\n')
    st = state(follower.snapshot(), log)
    assert "crc32" in st["corrupt"] and st["result"] is None
    # corruption before the last line: an error, not a crash, and refused at start
    bad = lines[:2] + [b"garbage\n"] + lines[2:]
    (log / RECORDS_FILE).write_bytes(b"".join(bad))
    st = state(follower.snapshot(), log)
    assert "corrupt before its last record" in st["error"]
    with pytest.raises(ValueError, match="corrupt before its last record"):
        LogFollower(log)
    with ViewServer(logs["done"], 0) as srv:
        for name in ("../session.json", "sweeps/sweep_9999.nc"):
            with pytest.raises(urllib.error.HTTPError) as e:
                urllib.request.urlopen(srv.url + "api/signal?file=" + name, timeout=5)
            assert e.value.code == 422
            assert "expected a recording named by the log" in json.loads(e.value.read())["error"]
        with urllib.request.urlopen(srv.url + "api/state", timeout=5) as r:
            st = json.loads(r.read())
        assert st["status"]["state"] == "completed" and not math.isnan(st["sweeps"][0]["p_nodule"])


def test_palpate_view_serves_before_the_log_exists_then_follows_it(logs, tmp_path, capsys):
    from argparse import Namespace

    from jaxpalp.cli import build_parser
    from jaxpalp.cli.palpate import _start_view

    args = build_parser(["palpate"]).parse_args(
        ["palpate", "--log", str(tmp_path / "new"), "--view", "--view-port", "0"])
    assert (args.view, args.view_port) == (True, 0)
    assert _start_view(Namespace(view=False)) is None
    view = _start_view(args)
    try:
        url = capsys.readouterr().err.split("live view ")[1].split()[0]

        def get():
            with urllib.request.urlopen(url + "api/state", timeout=5) as r:
                return json.loads(r.read())

        assert get()["kind"] == "waiting"
        shutil.copytree(logs["done"], tmp_path / "new")
        st = get()
        assert st["kind"] == "session" and st["status"]["state"] == "completed"
    finally:
        view.stop()


def test_status_running_interrupted_resumed_aborted(logs):
    from hw.view import session_state
    from hw.view.state import read_snapshot, writer_holds_lock

    header, records, _ = read_log(logs["done"])
    part = records[:4]  # two sweeps and their beliefs
    assert session_state(header, part)["status"]["state"] == "running"
    failure = {"type": "abort", "sequence": 2, "cause": "rig_timeout", "detail": "no reply",
               "command": records[4]["command"], "recording": None, "time_unix_s": 1.0}
    st = session_state(header, [*part, failure])["status"]
    assert (st["state"], st["cause"], st["resumed"]) == ("interrupted", "rig_timeout", 0)
    resumed = [*part, failure, {"type": "resume", "time_unix_s": 2.0, "sweeps": 2}]
    st = session_state(header, resumed)["status"]
    assert (st["state"], st["resumed"]) == ("running", 1)
    st = session_state(header, [*resumed, *records[4:]])["status"]
    assert (st["state"], st["cause"], st["resumed"]) == ("completed", None, 1)
    snap = read_snapshot(logs["done"])._replace(records=resumed)
    assert state(snap, logs["done"], writing=True)["status"]["state"] == "running"
    assert state(snap, logs["done"], writing=False)["status"]["state"] == "stopped"
    assert writer_holds_lock(logs["done"]) is False
    _, aborted, _ = read_log(logs["aborted"])
    st = session_state(header, aborted)["status"]
    assert (st["state"], st["cause"]) == ("aborted", "force_limit")


def test_session_rows_carry_the_logged_peak_width(logs):
    import copy

    from hw.view import session_state

    header, records, _ = read_log(logs["done"])
    recs = copy.deepcopy(records)
    sweeps = [r for r in recs if r["type"] == "sweep"]
    lon = [r for r in sweeps if r["command"]["direction"] == "longitudinal"]
    assert lon, "the shared session has a longitudinal sweep"
    lon[0]["observation"]["peak_width_mm"] = 14.25
    rows = {r["sequence"]: r for r in session_state(header, recs)["sweeps"]}
    assert rows[lon[0]["sequence"]]["peak_width_mm"] == 14.25
    lat = [r for r in sweeps if r["command"]["direction"] == "lateral"]
    assert all(rows[r["sequence"]]["peak_width_mm"] is None for r in lat)
