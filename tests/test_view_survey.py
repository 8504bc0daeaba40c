"""The live view of a survey (``hw.view.survey``): its P(nodule) map, replayed from the run
log alone, equals the surveyor's own belief after the same sweep; the page draws the map,
the swept lines (the last highlighted), the found nodules and the stop reason.

The log is real: ``jaxpalp survey`` on the simulated rig, the surveyor's ``p_map()``
captured after every sweep while it runs (the reference)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from hw.runlog import RECORDS_FILE, read_log
from hw.view import SurveyReplay, ViewServer, state
from hw.view.state import read_snapshot
from jaxpalp.cli import main
from jaxpalp.cli.survey import surveyor_of_header

CHROMIUM = shutil.which("chromium")


def _state_after(log, n_survey: int | None, replay):
    """The page state of the log cut after its ``n_survey``-th survey record."""
    snap = read_snapshot(log)
    if n_survey is not None:
        idx = [i for i, r in enumerate(snap.records) if r["type"] == "survey"]
        snap = snap._replace(records=snap.records[:idx[n_survey - 1] + 1])
    return state(snap, log, True, replay)


def test_the_map_replayed_from_the_log_is_the_surveyors_own(survey_log):
    log, maps = survey_log
    header, records, _ = read_log(log)
    replay = SurveyReplay(log, surveyor_of_header)
    for n in range(1, len(maps) + 1):  # incrementally, sweep after sweep
        st = _state_after(log, n, replay)
        assert st["kind"] == "survey" and st["map"]["sweep"] == n
        p = np.asarray(st["map"]["p"])
        assert p.shape == maps[n - 1].shape == tuple(st["map"]["shape"])
        np.testing.assert_array_equal(p, maps[n - 1])
        surveys = [r for r in records if r["type"] == "survey"]
        assert st["status"]["state"] == "running"
        assert [f["x_mm"] for f in st["found"]] == [f["x_mm"] for f in surveys[n - 1]["found"]]
        assert st["rig_time_s"] == surveys[n - 1]["rig_time_s"]
    # the finished log: the result's nodules and stop reason; a fresh replay agrees
    st = _state_after(log, None, SurveyReplay(log, surveyor_of_header))
    res = records[-1]
    np.testing.assert_array_equal(np.asarray(st["map"]["p"]), maps[-1])
    assert st["stopped"] == res["stopped"] and st["status"]["state"] == "completed"
    assert st["budget_s"] == 90.0 and st["rig_time_s"] == res["rig_time_s"]
    assert [(f["x_mm"], f["y_mm"], f["depth_mm"], f["interval_mm"], f["p_nodule"])
            for f in st["found"]] == [(n["x_mm"], n["y_mm"], n["depth_mm"],
                                       n["depth_interval_90_mm"], n["p_nodule"])
                                      for n in res["nodules"]]
    # cell centres: the area's 2 mm lattice from (x0, y0)
    assert st["map"]["x_mm"] == [2.0 * j for j in range(21)]
    assert st["map"]["y_mm"] == [2.0 * i for i in range(16)]
    assert len(st["sweeps"]) == res["sweeps"]
    assert json.dumps(st, allow_nan=False)


def test_a_sweep_whose_belief_a_crash_left_unlogged_still_counts(survey_log):
    # a crash between a sweep record and its survey record: the resume observes that
    # sweep and goes on, logging no survey record for it
    log, maps = survey_log
    snap = read_snapshot(log)
    first = next(i for i, r in enumerate(snap.records) if r["type"] == "survey")
    recs = snap.records[:first] + snap.records[first + 1:]
    cut = next(i for i, r in enumerate(recs) if r["type"] == "survey")
    st = state(snap._replace(records=recs[:cut + 1]), log, True,
               SurveyReplay(log, surveyor_of_header))
    assert st["map"]["sweep"] == 2 and st["sweeps"][0]["information_nats"] is None
    np.testing.assert_array_equal(np.asarray(st["map"]["p"]), maps[1])
    # while a sweep's belief is not logged yet, the map is the one before it
    sweep2 = next(i for i, r in enumerate(snap.records) if r["type"] == "sweep"
                  and r["sequence"] == 1)
    st = state(snap._replace(records=snap.records[:sweep2 + 1]), log, True,
               SurveyReplay(log, surveyor_of_header))
    assert st["map"]["sweep"] == 1 and len(st["sweeps"]) == 2
    np.testing.assert_array_equal(np.asarray(st["map"]["p"]), maps[0])


def test_the_map_after_any_sweep_is_served(survey_log):
    import urllib.error
    import urllib.request

    log, maps = survey_log
    with ViewServer(log, 0, make_surveyor=surveyor_of_header) as srv:
        for n in (1, len(maps)):
            with urllib.request.urlopen(f"{srv.url}api/survey_map?sweep={n}") as r:
                m = json.load(r)
            assert m["sweep"] == n and m["sequence"] == n - 1
            np.testing.assert_array_equal(np.asarray(m["p"]), maps[n - 1])
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(f"{srv.url}api/survey_map?sweep={len(maps) + 1}")
        assert e.value.code == 422 and "the sweeps observed" in json.load(e.value)["error"]


def test_a_changed_recording_or_no_model_is_reported_not_raised(survey_log, tmp_path):
    log, _ = survey_log
    st = _state_after(log, None, SurveyReplay(log, None))
    assert st["map"] is None and "without the survey's model" in st["map_error"]
    bad = tmp_path / "log"
    shutil.copytree(log, bad)
    rec = json.loads(next(ln for ln in (bad / RECORDS_FILE).read_text().splitlines()
                          if json.loads(ln)["type"] == "sweep"))
    f = bad / rec["recording"]["file"]
    f.write_bytes(f.read_bytes() + b"\0")
    st = _state_after(bad, None, SurveyReplay(bad, surveyor_of_header))
    assert st["map"] is None and "recording changed or corrupt" in st["map_error"]
    assert len(st["sweeps"]) >= 2  # the rest of the page still drawn


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed")
def test_the_page_draws_the_map_lines_and_nodules(survey_log):
    from playwright.sync_api import sync_playwright

    log, maps = survey_log
    _, records, _ = read_log(log)
    res = records[-1]
    with ViewServer(log, 0, make_surveyor=surveyor_of_header) as srv, \
            sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM)
        page = b.new_page(viewport={"width": 1300, "height": 900})
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto(srv.url)
        page.wait_for_selector("#survey:not([hidden]) #pmap rect[data-p]", timeout=20000)
        assert page.get_attribute("#status", "data-state") == "completed"
        cells = page.eval_on_selector_all(
            "#pmap rect[data-p]", "rs => rs.map(r => [+r.dataset.i, +r.dataset.j, +r.dataset.p])")
        assert len(cells) == maps[-1].size
        for i, j, p in cells:
            assert p == maps[-1][i, j]
        assert page.get_attribute("#map-title", "data-sweep") == str(len(maps))
        assert len(page.query_selector_all("#pmap line.swept")) == res["sweeps"]
        last = page.query_selector_all("#pmap line.last")
        assert len(last) == 1 and last[0].get_attribute("data-sequence") == str(
            res["sweeps"] - 1)
        assert len(page.query_selector_all("#pmap circle.found")) == len(res["nodules"])
        assert len(page.query_selector_all("#nodules tbody tr")) == len(res["nodules"])
        # an earlier sweep's map: the slider, through /api/survey_map
        pick = "(e, v) => { e.value = v; e.dispatchEvent(new Event('input')); }"
        page.eval_on_selector("#map-sweep", pick, 1)
        page.wait_for_selector('#map-title[data-sweep="1"]', timeout=10000)
        cells = page.eval_on_selector_all(
            "#pmap rect[data-p]", "rs => rs.map(r => [+r.dataset.i, +r.dataset.j, +r.dataset.p])")
        assert all(p == maps[0][i, j] for i, j, p in cells)
        assert len(page.query_selector_all("#pmap line.swept")) == 1
        page.eval_on_selector("#map-sweep", pick, len(maps))
        page.wait_for_selector(f'#map-title[data-sweep="{len(maps)}"]', timeout=10000)
        summary = page.inner_text("#survey-summary")
        assert f"stopped: {res['stopped']}" in summary and "budget 90 s" in summary
        page.screenshot(path=str(log.parent / "survey_view.png"))
        assert errors == []
        b.close()


def test_export_publishes_the_map_after_each_sweep(survey_log, tmp_path, capsys):
    reader = pytest.importorskip("mcap.reader", reason="the mcap extra is not installed")
    log, maps = survey_log
    out = tmp_path / "s.mcap"
    assert main(["export", str(log), "--mcap", str(out), "--force-block", "1000"]) == 0
    assert "/jaxpalp/survey_map" in capsys.readouterr().out
    with open(out, "rb") as fh:
        got = [json.loads(m.data) for _, ch, m in reader.make_reader(fh).iter_messages()
               if ch.topic == "/jaxpalp/survey_map"]
    assert [g["sweep"] for g in got] == list(range(1, len(maps) + 1))
    for g, m in zip(got, maps, strict=True):
        assert g["shape"] == list(m.shape)
        np.testing.assert_array_equal(np.asarray(g["p"]), m)
