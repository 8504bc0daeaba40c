"""The survey on a rig: the :class:`jaxpalp.survey.Surveyor` loop with a run log, resume,
the safety limits and progress, every sweep through the shared
:class:`hw.executor.SweepExecutor` (command check, stiffness, zero, sweep, returned check,
abort record and stop on abort, failure log, Ctrl-C).

One sweep, in order (as a palpation session, :mod:`hw.runner`):

1. the surveyor plans the next line and stiffness (or stops: "decided" / "budget");
2. the executor performs the command (a safety abort ends the survey with its record and
   the result in one append; a rig failure or Ctrl-C is logged and re-raised);
3. the raw recording and the pending entry naming it are written durably, then the
   ``sweep`` record (command, 0 mm height, the planned line, stiffness level and rig
   time, the recording's file and SHA-256);
4. the belief is updated from the recording and a ``survey`` record (information, cells
   undecided, nodules found so far; for a sweep of a found nodule's depth phase,
   :mod:`jaxpalp.survey.depth`, that phase's P(N), depth and max P(d)) appended and
   printed.

A depth phase's longitudinal sweeps find their 0 mm indentation over the nodule (the
line's middle, ``Step.zero_along_mm``), through the executor's zero point as a palpation
with ``--longitudinal-zero nodule`` does.

:func:`resume` rebuilds the surveyor from the log header, replays every logged sweep's
recording through the same update in order (each logged line checked against the one the
planner chooses again: the same belief, so the same decision), processes a recording a
crash left without its sweep record instead of sweeping again, and goes on. Nothing is
repeated or lost.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

from jaxpalp.survey import Step, Surveyor
from jaxpalp.survey.depth import zero_point
from jaxpalp.survey.line import Line

from .executor import Aborted, SweepExecutor
from .rig import Rig, SweepCommand
from .runlog import RunLog, jsonable, verify_recording
from .safety import DEFAULT_SAFETY, SafetyLimits

#: Sweep speed (mm/s) and indentation (mm) of each direction (the paper's).
SWEEP_SPEED_MM_S = 30.0
INDENTATION_MM = {"lateral": 25.0, "longitudinal": 4.0}


class SurveyRun(NamedTuple):
    """A survey's outcome.

    Attributes:
        status: "completed" or "aborted".
        result: :meth:`jaxpalp.survey.Surveyor.result` (nodules, sweeps, rig time,
            stopped).
        abort: the abort record, or None.
        log_path: the run log directory.
    """

    status: str
    result: dict
    abort: dict | None
    log_path: str


def command_of(sequence: int, step: Step) -> SweepCommand:
    """The rig command of a planned survey sweep."""
    ln = step.line
    return SweepCommand(sequence, ln.direction, float(step.stiffness), ln.start_xy,
                        float(ln.length_mm), SWEEP_SPEED_MM_S, INDENTATION_MM[ln.direction])


def _line_dict(step: Step) -> dict:
    return {"line": list(step.line), "k_index": step.k_index, "stiffness": step.stiffness,
            "information": step.information, "seconds": step.seconds, "phase": step.phase,
            "zero_along_mm": step.zero_along_mm, "nodule": step.nodule}


def step_zero_point(step: Step) -> tuple[float, float] | None:
    """Where the step's 0 mm indentation is found (mm), or None: at its start."""
    if step.zero_along_mm <= 0.0:
        return None
    return zero_point(step.line, step.zero_along_mm)


def check_plan_fits(surveyor: Surveyor, safety: SafetyLimits) -> None:
    """Raise ``ValueError`` unless every candidate line of the survey stays inside the
    safety workspace (checked before anything moves)."""
    from jaxpalp.survey.planner import line_of

    c = surveyor.cands
    for d in ("lateral", "longitudinal"):
        js = c.offset_index[d]
        for j, lo, hi in ((j, lo, hi) for j in (js.min(), js.max())
                          for lo, hi in zip(c.seg_lo[d], c.seg_hi[d], strict=True)):
            ln = line_of(surveyor.grid, d, int(j), int(lo), int(hi))
            for x, y in (ln.start_xy, ln.end_xy):
                (xa, xb), (ya, yb) = safety.x_range_mm, safety.y_range_mm
                if not (xa <= x <= xb and ya <= y <= yb):
                    raise ValueError(
                        f"area: a {d} sweep of the survey would reach ({x:.1f}, {y:.1f}) mm, "
                        f"outside the safety workspace x {list(safety.x_range_mm)}, y "
                        f"{list(safety.y_range_mm)} mm; expected an area whose sweeps fit")


class _Loop:
    def __init__(self, rig: Rig, surveyor: Surveyor, log: RunLog, safety: SafetyLimits,
                 emit: Callable[[str], None]):
        self.rig, self.s, self.log, self.safety, self.emit = rig, surveyor, log, safety, emit
        self.executor = SweepExecutor(rig, log, safety, emit)

    def _observe(self, seq: int, step: Step, rec) -> None:
        info = self.s.observe(step, rec)
        dec, found = self.s.decided()
        record = {"type": "survey", "sequence": seq, "phase": step.phase,
                  "information_nats": info, "undecided_cells": int((~dec).sum()),
                  "rig_time_s": self.s.rig_time_s, "found": [n._asdict() for n in found]}
        what = f"{info:7.2f} nats"
        if step.phase != "area":
            ph = self.s.phases[step.nodule]
            e = ph.estimate()
            record["depth_phase"] = {"nodule": step.nodule, "p_nodule": ph.p_nodule,
                                     "max_p_depth": float(ph.p_depth().max()), **e}
            what = (f"nodule {step.nodule + 1} {step.phase}: depth {e['depth_mm']:.2f} mm "
                    f"[{e['depth_interval_90_mm'][0]:.1f}, {e['depth_interval_90_mm'][1]:.1f}]")
        self.log.append(record)
        self.emit(f"sweep {seq + 1:3d} {step.line.direction:12s} at {step.line.offset_mm:7.1f} "
                  f"mm, {step.line.length_mm:5.0f} mm, K {step.stiffness:.2f}: "
                  f"{what}, {int((~dec).sum())} cells undecided, "
                  f"{len(found)} nodule(s), rig time {self.s.rig_time_s:6.0f} s")

    def _record(self, seq: int, cmd: SweepCommand, step: Step, zero, rec, raw=None) -> None:
        if raw is None:
            ref = self.log.save_recording(seq, rec)
            raw = self.log.save_pending({"sequence": seq, "command": cmd.to_dict(),
                                         "zero_mm": zero, "recording": ref})
        self.log.append({"type": "sweep", "sequence": seq, "time_unix_s": time.time(),
                         "command": cmd.to_dict(), "zero_mm": zero, "plan": _line_dict(step),
                         "recording": raw["recording"]})

    def loop(self, seq: int, pending: dict | None = None) -> SurveyRun:
        while True:
            step = self.s.next()
            if step.line is None:
                return self._finish(None)
            cmd = command_of(seq, step)
            if pending is not None and pending["sequence"] == seq:
                if pending["command"] != cmd.to_dict():
                    raise ValueError(f"pending.command: expected {cmd.to_dict()} as the "
                                     f"planner commands it now, logged {pending['command']}")
                self.emit(f"sweep {seq + 1}: its raw recording was logged before the crash; "
                          "processed now, not swept again")
                rec = self.log.load_recording(pending["recording"])
                self.executor.zero.known(cmd, pending["zero_mm"], step_zero_point(step))
                self._record(seq, cmd, step, pending["zero_mm"], rec, raw=pending)
                pending = None
            else:
                done = self.executor.perform(cmd, step_zero_point(step))
                if isinstance(done, Aborted):
                    return self._finish(done.record)
                self._record(seq, cmd, step, done.zero_mm, done.recording)
                rec = done.recording
            self._observe(seq, step, rec)
            seq += 1

    def _finish(self, abort: dict | None, logged: bool = False) -> SurveyRun:
        status = "aborted" if abort is not None else "completed"
        result = self.s.result()
        if abort is not None:
            result["stopped"] = "aborted"
        records = [] if abort is None or logged else [abort]
        self.log.append_all([*records, {"type": "result", "status": status, **result}])
        self.emit(f"survey {status}: {len(result['nodules'])} nodule(s), {result['sweeps']} "
                  f"sweeps, rig time {result['rig_time_s']:.0f} s, stopped: "
                  f"{result['stopped']}")
        return SurveyRun(status, result, abort, str(self.log.path))


def run_survey(rig: Rig, surveyor: Surveyor, log: str | Path, *, header: dict,
               safety: SafetyLimits = DEFAULT_SAFETY,
               progress: Callable[[str], None] = print) -> SurveyRun:
    """Survey an area on a rig with a new run log.

    Args:
        rig: the rig.
        surveyor: a fresh :class:`jaxpalp.survey.Surveyor`.
        log: the new run log's directory.
        header: what rebuilds the surveyor on resume (``{"survey": {...}, "options":
            {...}}``; the CLI's options); stored with the safety limits and the rig.
        safety: the limits every command and recording is checked against.
        progress: receives one line per sweep.

    Raises:
        ValueError: the area's sweeps leave the safety workspace (nothing moved), or the
            log directory holds a run already.
        RigError, KeyboardInterrupt: logged first, then re-raised (resumable).
    """
    check_plan_fits(surveyor, safety)
    full = {"kind": "survey", **header, "safety": safety.to_dict(), "rig": rig.describe()}
    with RunLog.create(log, jsonable(full)) as runlog:
        return _Loop(rig, surveyor, runlog, safety, progress).loop(0)


def replay_sweep(s: Surveyor, record: dict, recording) -> None:
    """Replay one logged sweep into the surveyor ``s``: plan the next step (so a depth
    phase begins where it began), check that it is the logged one, and observe the logged
    recording with the logged rig time. ``resume`` and the live view's map
    (:class:`hw.view.survey.SurveyReplay`) rebuild a survey's belief so.

    Raises:
        ValueError: naming the record, when the planner no longer chooses the logged line.
    """
    step = s.next()
    plan = record["plan"]
    logged = Line(*plan["line"])
    if step.line is None or tuple(step.line) != tuple(logged) \
            or step.k_index != plan["k_index"]:
        raise ValueError(f"records[sweep {record['sequence']}].plan: expected the line the "
                         f"planner chooses on replay, {step.line}, logged {logged}")
    s.observe(step, recording, seconds=plan["seconds"])


def resume(log: str | Path, rig: Rig, make_surveyor: Callable[[dict], Surveyor], *,
           progress: Callable[[str], None] = print) -> SurveyRun:
    """Continue a survey after a crash or an interruption (module docstring).

    Args:
        log: the run log directory.
        rig: the rig to continue on.
        make_surveyor: builds the surveyor from the log header.
        progress: as in :func:`run_survey`.

    Raises:
        ValueError: naming the record, for a log of another kind, a recording that is
            missing or changed, or a logged line the planner no longer chooses.
    """
    from .runner import logged_safety

    with RunLog.open(log) as runlog:
        header = runlog.header
        if header.get("kind") != "survey":
            raise ValueError(f"{log}: session.json.kind: expected a survey run log, got "
                             f"{header.get('kind', 'a palpation session')!r}")
        s = make_surveyor(header)
        limits = logged_safety(header, runlog.records)
        loop = _Loop(rig, s, runlog, limits, progress)
        sweeps = runlog.of_type("sweep")
        for r in sweeps:
            verify_recording(runlog.path, r["recording"])
            replay_sweep(s, r, runlog.load_recording(r["recording"]))
        if runlog.of_type("result"):
            last = runlog.of_type("result")[-1]
            res = {k: last[k] for k in ("nodules", "sweeps", "rig_time_s", "stopped")}
            return SurveyRun(last["status"], res, None, str(runlog.path))
        aborts = [a for a in runlog.of_type("abort") if a["sequence"] == len(sweeps)]
        n = len(sweeps)
        runlog.append({"type": "resume", "time_unix_s": time.time(), "sweeps": n,
                       "rig": rig.describe(), "safety": limits.to_dict()})
        progress(f"resumed {runlog.path}: {n} logged sweeps replayed"
                 + (f" (the last attempt ended: {aborts[-1]['cause']})" if aborts else ""))
        pending = runlog.pending()
        if pending is not None and pending["sequence"] != n:
            pending = None
        if pending is not None:
            verify_recording(runlog.path, pending["recording"])
        return loop.loop(n, pending)
