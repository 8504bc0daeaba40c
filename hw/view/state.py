"""What the live view shows, from the run log alone: a follower and the page's state.

:class:`LogFollower` re-reads a run log (:func:`hw.runlog.read_log`, the one reader: CRC,
schema and version checks) whenever its files change on disk: the records file's inode,
size or modification time, or the header's. A resume by another process (which may cut
off a torn last line and then appends a ``resume`` record) changes them like any append,
so the follower needs no cooperation from the writer, and it never takes the log's lock
(a viewer must not stop a session from resuming): whether a writer holds it is read from
``/proc/locks`` (:func:`writer_holds_lock`), so that a crashed session reads "stopped",
not "running". A truncated or corrupt last line
(``RunLogWarning``) is reported in the state, not raised; corruption before the last
line, or a header replaced by another schema, is reported as the state's ``error``.

:func:`session_state` and :func:`calibration_state` turn (header, records) into the plain
JSON the page draws: the per-sweep table (direction, stiffness, prominence, P(N), max
P(d), information gain, compute time), P(d) after each sweep with its Eq. 5 estimate and
90 % credible interval (:func:`jaxpalp.grid.credible_interval`), the sweep lines, the
status; for a calibration, progress, the rig time left
(:meth:`jaxpalp.lab.calibration_plan.CalibrationPlan.sweep_s` of the sweeps not logged) and
the logged prominences per direction, stiffness and condition. Plain Python and numpy: no
JAX. A survey's state is :func:`hw.view.survey.survey_state` (its P(nodule) map replays
the logged sweeps through the survey belief, which loads JAX).
"""

from __future__ import annotations

import os
import threading
import time
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np

from ..calibrate import LOG_KIND as CALIBRATION_KIND
from ..rig import SweepCommand
from ..runlog import HEADER_FILE, LOCK_FILE, RECORDS_FILE, RunLogWarning, read_log
from ..safety import ABORT_CAUSES
from .survey import SURVEY_KIND, SurveyReplay, survey_state

#: Central mass of the credible interval drawn on the P(d) bar chart (Fig. 14A).
INTERVAL_MASS = 0.9


class Snapshot(NamedTuple):
    """One reading of the log.

    Attributes:
        version: increases by one each time the log's files changed on disk.
        header, records: as :func:`hw.runlog.read_log` returns them (None, [] before
            the log exists or when it cannot be read).
        corrupt: the reader's warning about a discarded truncated / corrupt last line.
        error: why the log cannot be read now (corruption before the last line, another
            schema, the directory gone), or None.
        read_unix_s: when the files were last read.
    """

    version: int
    header: dict | None
    records: list
    corrupt: str | None
    error: str | None
    read_unix_s: float


def read_snapshot(path: str | os.PathLike, version: int = 0) -> Snapshot:
    """Read a run log once, the corrupt last line as a message (raises as ``read_log``)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RunLogWarning)
        header, records, _ = read_log(path)
    corrupt = next((str(w.message) for w in caught
                    if issubclass(w.category, RunLogWarning)), None)
    return Snapshot(version, header, records, corrupt, None, time.time())


def _stamp(path: Path) -> tuple:
    out = []
    for name in (HEADER_FILE, RECORDS_FILE):
        try:
            st = os.stat(path / name)
        except FileNotFoundError:
            out.append(None)
        else:
            out.append((st.st_ino, st.st_size, st.st_mtime_ns))
    return tuple(out)


class LogFollower:
    """A run log followed on disk (thread-safe; one reading per change).

    Args:
        path: the run log directory.
        wait: accept a directory without a log yet (``jaxpalp palpate --view`` starts the
            page before the session creates its log); the state says "waiting".

    Raises:
        FileNotFoundError: no run log there (unless ``wait``).
        ValueError: another schema or version, or corruption before the last record.
    """

    def __init__(self, path: str | os.PathLike, *, wait: bool = False):
        self.path = Path(path)
        self._lock = threading.Lock()
        self._stamp: tuple | None = None
        self._snap = Snapshot(0, None, [], None, None, time.time())
        if not wait or (self.path / HEADER_FILE).exists():
            self._snap = read_snapshot(self.path, 1)
            self._stamp = _stamp(self.path)

    def snapshot(self) -> Snapshot:
        """The log as it is now (re-read only if its files changed since the last call)."""
        with self._lock:
            stamp = _stamp(self.path)
            if stamp == self._stamp:
                return self._snap
            version = self._snap.version + 1
            if stamp[0] is None:
                snap = Snapshot(version, None, [], None, None, time.time())
            else:
                try:
                    snap = read_snapshot(self.path, version)
                except (OSError, ValueError) as e:
                    snap = Snapshot(version, self._snap.header, self._snap.records, None,
                                    str(e), time.time())
            self._stamp, self._snap = stamp, snap
            return snap


def writer_holds_lock(path: str | os.PathLike) -> bool | None:
    """Whether a process holds the log's ``flock`` (it has the log open for appending), read
    from Linux's ``/proc/locks`` without taking the lock; None where that cannot be told."""
    try:
        st = os.stat(Path(path) / LOCK_FILE)
    except FileNotFoundError:
        return False
    except OSError:
        return None
    try:
        with open("/proc/locks") as fh:
            text = fh.read()
    except OSError:
        return None
    dev = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    return any("FLOCK" in line.split() and dev in line.split() for line in text.splitlines())


def log_kind(header: dict | None) -> str:
    """"calibration" for a ``hw.calibrate`` log, "survey" for a ``hw.survey`` log,
    "session" for a palpation session."""
    kind = (header or {}).get("kind")
    if kind == CALIBRATION_KIND:
        return "calibration"
    return "survey" if kind == SURVEY_KIND else "session"


def state(snap: Snapshot, path: str | os.PathLike = "", writing: bool | None = None,
          replay: SurveyReplay | None = None) -> dict:
    """The page's JSON for a snapshot (a session's, a calibration's or a survey's).

    ``writing``: whether a process has the log open (:func:`writer_holds_lock`); a log
    that has not ended and that no process writes is "stopped" (crashed, interrupted or
    stopped: resume it to go on), not "running". None: unknown (taken as running).
    ``replay``: a survey's belief replay (:class:`hw.view.survey.SurveyReplay`; its
    P(nodule) map), None for no map.
    """
    base = {"version": snap.version, "log": str(path), "read_unix_s": snap.read_unix_s,
            "corrupt": snap.corrupt, "error": snap.error, "writing": writing}
    if snap.header is None:
        return {**base, "kind": "waiting", "status": {"state": "waiting"}}
    kind = log_kind(snap.header)
    if kind == "calibration":
        out = {**base, **calibration_state(snap.header, snap.records)}
    elif kind == "survey":
        out = {**base, **survey_state(snap.header, snap.records, replay,
                                      _status(snap.records))}
    else:
        out = {**base, **session_state(snap.header, snap.records)}
    if writing is False and out["status"]["state"] == "running":
        out["status"] = {**out["status"], "state": "stopped"}
    return out


def _num(v) -> float | None:
    return None if v is None else float(v)


def _status(records: list[dict], result_type: str = "result") -> dict:
    """running / completed / aborted (with cause) / interrupted (a rig failure or Ctrl-C,
    resumable), and how many times it was resumed."""
    resumes = [r for r in records if r["type"] == "resume"]
    out = {"state": "running", "cause": None, "detail": None, "resumed": len(resumes),
           "last_record_unix_s": next((r["time_unix_s"] for r in reversed(records)
                                       if r.get("time_unix_s") is not None), None)}
    results = [r for r in records if r["type"] == result_type]
    last = next((r for r in reversed(records) if r["type"] != "resume"), None)
    if results:
        out["state"] = results[-1].get("status", "completed")
    resumed_since = bool(records) and records[-1]["type"] == "resume"
    if last is not None and last["type"] == "abort" and not results and not resumed_since:
        # a safety abort ends the session (its result follows in the same append);
        # any other cause (rig failure, Ctrl-C) leaves it resumable
        out["state"] = "aborted" if last["cause"] in ABORT_CAUSES else "interrupted"
    aborts = [r for r in records if r["type"] == "abort"]
    if aborts and out["state"] in ("aborted", "interrupted"):
        out["cause"], out["detail"] = aborts[-1]["cause"], aborts[-1]["detail"]
    return out


def depth_summary(p_depth, depths_mm) -> dict:
    """Eq. 5 estimate and the central 90 % interval (mm) of one P(d)."""
    from jaxpalp.grid import credible_interval

    p = np.asarray(p_depth, np.float64)
    d = np.asarray(depths_mm, np.float64)
    lo, hi = credible_interval(p[None], d, INTERVAL_MASS)
    return {"depth_mm": float(np.sum(p * d) / np.sum(p)), "interval_mm": [float(lo[0]),
                                                                          float(hi[0])]}


def session_state(header: dict, records: list[dict]) -> dict:
    """A palpation session: sweeps (joined with their beliefs), result, status, geometry.

    Keys: kind "session", status, depths_mm, thresholds (P_N, P_d, IG), sweeps (list of
    {sequence, direction, stiffness_nm_per_rad, prominence_n, peak_width_mm (None for a
    lateral sweep or a log without widths), x_n_mm, y_n_mm, start_mm,
    length_mm, end_mm, recording, p_nodule, max_p_depth, info_gain_nats, compute_ms, valid,
    p_depth, depth_mm, interval_mm}; belief fields None until the belief is logged),
    result, aborts (with their partial recordings), resumes, rig, plan, workspace.
    """
    ctrl = header.get("controller", {})
    depths = ctrl.get("depths_mm", [])
    beliefs = {r["sequence"]: r for r in records if r["type"] == "belief"}
    sweeps = []
    for r in records:
        if r["type"] != "sweep":
            continue
        cmd, obs = r["command"], r.get("observation", {})
        b = beliefs.get(r["sequence"])
        row = {"sequence": r["sequence"], "sweep": r["sequence"] + 1,
               "direction": cmd["direction"],
               "stiffness_nm_per_rad": float(cmd["stiffness_nm_per_rad"]),
               "prominence_n": _num(obs.get("prominence_n")),
               "peak_width_mm": _num(obs.get("peak_width_mm")),
               "x_n_mm": _num(obs.get("x_mm")), "y_n_mm": _num(obs.get("y_mm")),
               "start_mm": cmd["start_mm"], "length_mm": cmd["length_mm"],
               "end_mm": list(SweepCommand.from_dict(cmd).end_mm),
               "recording": r.get("recording"), "time_unix_s": r.get("time_unix_s"),
               "p_nodule": None, "max_p_depth": None, "info_gain_nats": None,
               "compute_ms": None, "valid": None, "p_depth": None, "depth_mm": None,
               "interval_mm": None}
        if b is not None:
            row.update(p_nodule=b["p_nodule"], max_p_depth=b["max_p_depth"],
                       info_gain_nats=b["info_gain_nats"], valid=b["valid"],
                       compute_ms=None if b.get("compute_s") is None
                       else 1e3 * b["compute_s"], p_depth=b["p_depth"])
            if b["p_depth"] and depths:
                row.update(depth_summary(b["p_depth"], depths))
        sweeps.append(row)
    results = [r for r in records if r["type"] == "result"]
    aborts = [{k: r.get(k) for k in ("sequence", "cause", "detail", "command", "recording",
                                     "time_unix_s")} for r in records if r["type"] == "abort"]
    th = ctrl.get("thresholds") or [None, None, None]
    safety = header.get("safety", {})
    return {
        "kind": "session", "status": _status(records), "depths_mm": depths,
        "thresholds": {"p_nodule": th[0], "p_depth": th[1], "info_gain": th[2]},
        "rule": ctrl.get("rule"), "sweeps": sweeps,
        "result": results[-1] if results else None, "aborts": aborts,
        "resumes": [r for r in records if r["type"] == "resume"],
        "rig": header.get("rig", {}), "plan": header.get("plan", {}),
        "workspace": {"x_range_mm": safety.get("x_range_mm"),
                      "y_range_mm": safety.get("y_range_mm")},
        "created_unix_s": header.get("created_unix_s"),
    }


def _offset_windows(sweeps: list[dict]) -> list[dict] | None:
    """The covered windows of an offset campaign's sweep records (None: not one)."""
    if not any("windows" in r for r in sweeps):
        return None
    out = []
    for r in sweeps:
        w, c = r.get("windows") or {}, r["cell"]
        for kind, f, cov in zip(w.get("kind", []), w.get("f_n", []), w.get("covered", []),
                                strict=True):
            if cov and f is not None:
                out.append({"direction": c["direction"], "stiffness": c["stiffness"],
                            "condition": c["condition"], "offset_mm": w.get("offset_mm"),
                            "kind": kind, "f_n": f})
    return out


def calibration_state(header: dict, records: list[dict]) -> dict:
    """A calibration campaign: progress, rig time left, prominences per cell.

    Keys: kind "calibration", status, done, total, eta_s (rig time of the plan's sweeps
    not logged, s), eta (formatted), stiffnesses, conditions, directions, points (one per
    logged sweep: sequence, direction, stiffness, condition, prominence_n or None,
    quality), counts ({direction: {stiffness: {condition: n}}}), last (the latest sweep
    record's cell and recording), windows (an offset campaign's covered windows:
    direction, stiffness, condition, offset_mm, kind, f_n; None for other designs).
    """
    from jaxpalp.lab.calibration_plan import CalibrationPlan, PlannedSweep, format_duration

    plan = header["plan"]
    planned = tuple(PlannedSweep(**{**s, "start_mm": tuple(s["start_mm"])})
                    for s in plan["sweeps"])
    cp = CalibrationPlan(plan["design"], plan["seed"], plan["block_by_stiffness"],
                         tuple(plan["stiffnesses"]), tuple(plan["conditions"]),
                         tuple(plan["directions"]), plan["n_trials"], plan["phantom"],
                         planned)
    overhead = float(header.get("overhead_s", 0.0))
    sweeps = [r for r in records if r["type"] == "sweep"]
    done = {int(r["sequence"]) for r in sweeps}
    eta = sum(cp.sweep_s(i, overhead) for i in range(len(cp)) if i not in done)
    points, counts = [], {}
    for r in sweeps:
        c = r["cell"]
        prom = r["features"].get("prominence")
        points.append({"sequence": r["sequence"], "direction": c["direction"],
                       "stiffness": c["stiffness"], "condition": c["condition"],
                       "prominence_n": _num(prom), "quality": r.get("quality")})
        cell = counts.setdefault(c["direction"], {}).setdefault(f"{c['stiffness']:g}", {})
        cell[c["condition"]] = cell.get(c["condition"], 0) + 1
    last = sweeps[-1] if sweeps else None
    return {
        "windows": _offset_windows(sweeps),
        "kind": "calibration", "status": _status(records), "done": len(done),
        "total": len(cp), "eta_s": eta, "eta": format_duration(eta),
        "design": cp.design, "stiffnesses": list(cp.stiffnesses),
        "conditions": list(cp.conditions), "directions": list(cp.directions),
        "points": points, "counts": counts,
        "last": None if last is None else {"sequence": last["sequence"], **last["cell"],
                                           "recording": last["recording"]},
        "aborts": [{k: r.get(k) for k in ("sequence", "cause", "detail", "recording")}
                   for r in records if r["type"] == "abort"],
        "phantom": header.get("phantom"), "rig": header.get("rig", {}),
        "created_unix_s": header.get("created_unix_s"),
    }
