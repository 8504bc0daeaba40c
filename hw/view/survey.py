"""A survey's page state, from its run log alone: the P(nodule) map after each sweep, the
swept lines, the found nodules, sweeps / rig time / budget and the stop reason.

A survey's log (``hw.survey``: header ``kind`` "survey") holds, per sweep, the planned
line and stiffness (``sweep`` record, with the recording's file and SHA-256) and the
belief's summary (``survey`` record: information, cells undecided, nodules found). The
map is not logged: :class:`SurveyReplay` rebuilds it as ``hw.survey.resume`` rebuilds the
belief, a :class:`jaxpalp.survey.Surveyor` made from the log's header (by the caller's
``make_surveyor``, the same one ``jaxpalp survey --resume`` uses) and every logged
sweep's recording (name and SHA-256 checked) replayed in order by
:func:`hw.survey.replay_sweep`, resume's own step: the planner's next step (which also
opens a found nodule's depth phase where the survey opened it) checked against the logged
line, then the logged recording observed with its logged rig time: the same evidence
through the same update, so the same P(nodule) per cell as the survey's own belief after
that sweep. The replay is incremental: a sweep appended is one more observation; a log
that changed under it (another header, fewer sweeps) is replayed from the start. Nothing
is sent to a rig.

This module loads JAX (the belief update) only when a survey's map is first asked for.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..rig import SweepCommand

#: The header ``kind`` of a survey run log (``hw.survey.run_survey`` writes it).
SURVEY_KIND = "survey"


class SurveyReplay:
    """The survey belief of a run log, replayed from its logged sweeps (thread-safe).

    Args:
        path: the run log directory.
        make_surveyor: builds a fresh :class:`jaxpalp.survey.Surveyor` from the log's
            header (``jaxpalp.cli.survey.surveyor_of_header``); None: no map (the page
            says why).
    """

    def __init__(self, path: str | Path, make_surveyor: Callable[[dict], object] | None):
        self.path = Path(path)
        self.make_surveyor = make_surveyor
        self._lock = threading.Lock()
        self._key = None
        self._surveyor = None
        self._maps: list[np.ndarray] = []
        self._refs: list[tuple] = []

    def maps(self, header: dict, sweeps: list[dict]) -> list[np.ndarray]:
        """P(nodule) (ny, nx) after each of ``sweeps`` (the log's ``sweep`` records, in
        order).

        Raises:
            ValueError: no ``make_surveyor``, a recording that fails its check, or a
                header the surveyor cannot be built from (naming the field).
        """
        from hw.runlog import load_recording
        from hw.survey import replay_sweep

        if self.make_surveyor is None:
            raise ValueError("map: this view was started without the survey's model "
                             "(serve it with `jaxpalp view LOG` or `jaxpalp survey --view`)")
        key = repr(sorted(header.items()))
        refs = [(r["sequence"], r["recording"]["file"], r["recording"]["sha256"])
                for r in sweeps]
        with self._lock:
            if self._key != key or self._refs != refs[:len(self._refs)]:
                self._key, self._surveyor = key, self.make_surveyor(header)
                self._maps, self._refs = [], []
            s = self._surveyor
            for r, ref in zip(sweeps[len(self._refs):], refs[len(self._refs):], strict=True):
                replay_sweep(s, r, load_recording(self.path, r["recording"]))
                self._maps.append(np.asarray(s.p_map(), np.float64))
                self._refs.append(ref)
            return list(self._maps)

    def grid(self):
        """The replayed surveyor's :class:`jaxpalp.survey.AreaGrid` (None before a map)."""
        return None if self._surveyor is None else self._surveyor.grid


def observed_sweeps(records: list[dict]) -> list[dict]:
    """The ``sweep`` records the survey's belief had observed when it last logged it: every
    one up to the latest ``survey`` record's sequence, or all of them once the result is
    logged. (The last sweep record may still wait for its belief; a sweep whose belief a
    crash kept from being logged was observed on resume all the same.)"""
    sweeps = [r for r in records if r["type"] == "sweep"]
    if any(r["type"] == "result" for r in records):
        return sweeps
    seqs = [r["sequence"] for r in records if r["type"] == "survey"]
    return [] if not seqs else [r for r in sweeps if r["sequence"] <= max(seqs)]


def survey_map(header: dict, records: list[dict], replay: SurveyReplay,
               sweep: int | None = None) -> dict:
    """The P(nodule) map after ``sweep`` (1-based; None: the latest observed):
    {sweep, sequence, shape (ny, nx), x_mm (nx,), y_mm (ny,), p (ny rows of nx), found
    (the nodules the log's ``survey`` record of that sweep names, or None)}.

    Raises:
        ValueError: a sweep not yet observed, or as :meth:`SurveyReplay.maps`.
    """
    observed = observed_sweeps(records)
    maps = replay.maps(header, observed)
    n = len(maps) if sweep is None else sweep
    if not (isinstance(n, int) and 1 <= n <= len(maps)):
        raise ValueError(f"sweep: expected 1 .. {len(maps)} (the sweeps observed), got "
                         f"{sweep!r}")
    g = replay.grid()
    ny, nx = g.shape
    seq = observed[n - 1]["sequence"]
    b = next((r for r in records if r["type"] == "survey" and r["sequence"] == seq), None)
    return {"sweep": n, "sequence": seq, "shape": [ny, nx],
            "x_mm": [float(v) for v in g.cx_mm[:nx]], "y_mm": [float(v) for v in g.cy_mm[::nx]],
            "p": [[float(v) for v in row] for row in maps[n - 1]],
            "found": None if b is None else [_nodule(f) for f in b["found"]]}


def _nodule(n: dict) -> dict:
    lo, hi = n["depth_interval_90_mm"]
    return {"x_mm": float(n["x_mm"]), "y_mm": float(n["y_mm"]),
            "depth_mm": float(n["depth_mm"]), "interval_mm": [float(lo), float(hi)],
            "p_nodule": float(n["p_nodule"])}


def survey_state(header: dict, records: list[dict], replay: SurveyReplay | None,
                 status: dict) -> dict:
    """A survey: its area, sweeps (joined with their ``survey`` records), the current
    P(nodule) map, the nodules found, rig time, budget, result, status.

    Keys: kind "survey", status, area_mm, cell_mm, budget_s, rig_time_s, stopped (the
    result's, or None while running), sweeps (list of {sequence, sweep, direction,
    stiffness_nm_per_rad, start_mm, end_mm, length_mm, offset_mm, seconds,
    planned_information_nats, information_nats, undecided_cells, rig_time_s, found};
    survey fields None until the belief is logged), found (the latest nodules: x_mm, y_mm,
    depth_mm, interval_mm (90 %), p_nodule), map ({sweep, shape (ny, nx), x_mm (nx,),
    y_mm (ny,), p (ny rows of nx)} after the latest sweep whose belief is logged, or
    None), map_error (why there is no map, or None), result, aborts, resumes, rig,
    workspace.
    """
    o = header.get("options", {})
    beliefs = {r["sequence"]: r for r in records if r["type"] == "survey"}
    sweep_recs = [r for r in records if r["type"] == "sweep"]
    rows = []
    for r in sweep_recs:
        cmd, plan = r["command"], r.get("plan", {})
        b = beliefs.get(r["sequence"])
        line = plan.get("line") or [cmd["direction"], None, None, cmd["length_mm"]]
        rows.append({
            "sequence": r["sequence"], "sweep": r["sequence"] + 1,
            "direction": cmd["direction"],
            "stiffness_nm_per_rad": float(cmd["stiffness_nm_per_rad"]),
            "start_mm": list(cmd["start_mm"]),
            "end_mm": list(SweepCommand.from_dict(cmd).end_mm),
            "length_mm": float(cmd["length_mm"]), "offset_mm": line[1],
            "seconds": plan.get("seconds"), "planned_information_nats": plan.get("information"),
            "information_nats": None if b is None else b["information_nats"],
            "undecided_cells": None if b is None else b["undecided_cells"],
            "rig_time_s": None if b is None else b["rig_time_s"],
            "found": None if b is None else len(b["found"])})
    results = [r for r in records if r["type"] == "result"]
    result = results[-1] if results else None
    last_b = beliefs[max(beliefs)] if beliefs else None
    if result is not None:
        found = [_nodule(n) for n in result["nodules"]]
        rig_time = float(result["rig_time_s"])
    else:
        found = [] if last_b is None else [_nodule(n) for n in last_b["found"]]
        rig_time = 0.0 if last_b is None else float(last_b["rig_time_s"])
    observed = observed_sweeps(records)
    the_map, err = None, None
    if replay is None:
        err = "map: no replay of this log"
    elif observed:
        try:
            the_map = survey_map(header, records, replay)
        except (ValueError, OSError, KeyError, TypeError) as e:
            err = str(e)
    safety = header.get("safety", {})
    return {
        "kind": "survey", "status": status, "area_mm": list(o.get("area", [])),
        "cell_mm": o.get("cell_mm"), "budget_s": o.get("budget_s"),
        "expected_nodules": o.get("expected_nodules"), "rig_time_s": rig_time,
        "stopped": None if result is None else result.get("stopped"),
        "sweeps": rows, "found": found, "map": the_map, "map_error": err,
        "result": result,
        "aborts": [{k: r.get(k) for k in ("sequence", "cause", "detail", "recording")}
                   for r in records if r["type"] == "abort"],
        "resumes": [r for r in records if r["type"] == "resume"],
        "rig": header.get("rig", {}),
        "workspace": {"x_range_mm": safety.get("x_range_mm"),
                      "y_range_mm": safety.get("y_range_mm")},
        "created_unix_s": header.get("created_unix_s"),
    }
