"""A calibration campaign on any rig: a :class:`jaxpalp.lab.calibration_plan.CalibrationPlan`
run through the run log, resumable, ending in the ``jaxpalp.campaign`` netCDF.

:func:`run_calibration` performs the plan's sweeps in order on a :class:`hw.rig.Rig`
(simulated, replayed or over ZeroMQ). The whole plan is checked against the
:class:`hw.safety.SafetyLimits` before anything moves; then each sweep is carried out by
the executor that palpation sessions run (:class:`hw.executor.SweepExecutor`: the command
checked again, the stiffness the rig reports checked against the commanded one, the 0 mm
indentation re-detected where the start changes, the recording checked against its
command and the force limit), processed by the signal pipeline (``jaxpalp.signal.process``)
as it arrives, written durably (:meth:`hw.runlog.RunLog.save_recording`) and only then
logged as a ``sweep`` record with its cell, features, quality flags and recording reference;
a sweep of the offset protocol (design ``offsets``, :mod:`jaxpalp.lab.offset_protocol`)
also with its window observations (``windows``: the survey's offset calibration).

The log's header holds the plan (its sweeps and SHA-256 fingerprint), the phantom map,
the safety limits and the rig's description. ``resume=True`` reopens the log (a
truncated last record is cut off), refuses a log of another plan or of a palpation
session (naming the field), checks that each logged sweep is the plan's, and performs
only the sweeps without a record: nothing is repeated and nothing lost, and with a rig
whose sweeps depend only on their command (the simulator keys its noise on the
``sequence``) the campaign is the uninterrupted run's, sweep for sweep.

A safety abort asks the rig to stop (retract) and stops the campaign (status "aborted",
the abort and its partial recording logged); the aborted sweep has no ``sweep`` record, so
a resume performs it again. A rig failure or a Ctrl-C is logged (cause ``rig_timeout``,
``rig_protocol``, ``rig_error`` or ``interrupted``) and re-raised; the campaign resumes.

:func:`campaign_from_log` builds the campaign Dataset
(:func:`jaxpalp.sim.campaign_io.build_campaign`) from a log, complete or partial
(unmeasured cells NaN, ``valid`` False, ``sequence`` -1); for an offset campaign,
:func:`offset_observations_from_log` gathers its windows
(:class:`jaxpalp.sim.offset_campaign.OffsetObservations`, what
``models.offset.fit_offset_table`` fits).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from jaxpalp.grid import DIRECTIONS
from jaxpalp.lab.calibration_design import is_offset_design
from jaxpalp.lab.calibration_plan import DEFAULT_OVERHEAD_S, CalibrationPlan, format_duration
from jaxpalp.lab.phantom_map import PhantomMap
from jaxpalp.recording import SweepRecording
from jaxpalp.sim.campaign_io import (
    CONDITIONS,
    DATA_VARS,
    OPTIONAL_CELL_VARS,
    QUALITY_FLAGS,
    build_campaign,
    quality_bits,
)

from .executor import Aborted, SweepExecutor
from .rig import Rig, SweepCommand
from .runlog import RunLog, jsonable
from .safety import DEFAULT_SAFETY, SafetyAbort, SafetyLimits, check_command

#: The run log header's ``kind`` of a calibration campaign.
LOG_KIND = "calibration"
#: The features a sweep record keeps (campaign variable -> SweepFeatures field).
FEATURES = {"prominence": "prominence", "t_peak_s": "t_peak", "x_n_mm": "x_n",
            "y_n_mm": "y_n"}
#: Features a sweep record keeps besides them (an optional campaign variable each).
EXTRA_FEATURES = {"peak_width_mm": "peak_width_mm"}


class CalibrationRun(NamedTuple):
    """The outcome of :func:`run_calibration`.

    Attributes:
        status: "completed", "aborted" (a safety abort stopped it) or "stopped" (it
            reached ``stop_after``).
        done: sweeps logged; total: sweeps in the plan.
        abort: the abort record, or None.
        log_path: the run log directory.
    """

    status: str
    done: int
    total: int
    abort: dict | None
    log_path: str


def sweep_features(recording: SweepRecording, process: Callable | None = None) -> dict:
    """The campaign's features of one recording, its quality mask and NaN fraction.

    Returns:
        {"features": {prominence, t_peak_s, x_n_mm, y_n_mm, peak_width_mm} (float32 values
        as floats, None where NaN), "quality": int mask (``QUALITY_FLAGS``), "nan_fraction": float,
        "error": the pipeline's refusal or None}.
    """
    if process is None:
        from jaxpalp.signal import process
    streams = [recording.force, recording.x, recording.y]
    if recording.tactile is not None:
        streams.append(recording.tactile)
    nan_fraction = max(float(np.mean(np.isnan(np.asarray(a, float)))) for a in streams)
    try:
        f = process(recording)
    except ValueError as e:
        return {"features": dict.fromkeys({**FEATURES, **EXTRA_FEATURES}),
                "quality": quality_bits(failed=True), "nan_fraction": nan_fraction,
                "error": str(e)}
    feats = {k: float(np.float32(getattr(f, v))) for k, v in FEATURES.items()}
    feats.update({k: float(np.float32(getattr(f, v))) for k, v in EXTRA_FEATURES.items()
                  if hasattr(f, v)})
    prom = feats["prominence"]
    bits = quality_bits(no_peak=bool(f.peak_at_edge), clipped=math.isfinite(prom) and prom == 0,
                        tactile_saturated=int(f.n_saturated) > 0,
                        nan_interpolated=bool(f.nan_interpolated),
                        failed=not math.isfinite(prom))
    return {"features": jsonable(feats), "quality": bits, "nan_fraction": nan_fraction,
            "error": None}


def check_plan_safety(plan: CalibrationPlan, safety: SafetyLimits) -> None:
    """Refuse a plan any of whose commands would leave the limits (before anything moves).

    Raises:
        ValueError: naming the sweep and the limit.
    """
    for s in plan.sweeps:
        try:
            check_command(SweepCommand.from_dict(s.command_dict()), safety)
        except SafetyAbort as e:
            raise ValueError(f"protocol: sweep {s.sequence} ({s.direction} over {s.target!r} "
                             f"at {s.stiffness} Nm/rad) would leave the safety limits "
                             f"({e.cause}): {e.detail}") from None


def _header(plan: CalibrationPlan, phantom: PhantomMap, rig: Rig, safety: SafetyLimits,
            options: dict | None, overhead_s: float, longitudinal_zero: str) -> dict:
    return {"kind": LOG_KIND, "plan": plan.to_dict(), "plan_fingerprint": plan.fingerprint(),
            "phantom": phantom.to_dict(), "safety": safety.to_dict(), "rig": rig.describe(),
            "overhead_s": float(overhead_s), "longitudinal_zero": longitudinal_zero,
            "options": options or {}}


def logged_zero(header: dict) -> str:
    """Where a calibration log's longitudinal sweeps found their zero
    (``jaxpalp.grid.ZERO_POINTS``; a log that does not say: "start")."""
    return str(header.get("longitudinal_zero") or "start")


def check_log_header(header: dict, plan: CalibrationPlan | None = None) -> None:
    """Refuse a log that is not a calibration, or one of another plan.

    Raises:
        ValueError: naming ``log.kind`` or ``log.plan_fingerprint``.
    """
    if header.get("kind") != LOG_KIND:
        raise ValueError(f"log.kind: expected a {LOG_KIND!r} run log, got "
                         f"{header.get('kind', 'a palpation session')!r}")
    if plan is not None and header.get("plan_fingerprint") != plan.fingerprint():
        logged = header.get("plan", {})
        raise ValueError(
            f"log.plan_fingerprint: the log holds another plan ({logged.get('design')!r}, "
            f"seed {logged.get('seed')}, {len(logged.get('sweeps', []))} sweeps) than the "
            f"one asked ({plan.design!r}, seed {plan.seed}, {len(plan)} sweeps); expected "
            f"{plan.fingerprint()[:12]}..., got {str(header.get('plan_fingerprint'))[:12]}...")


class _Campaign:
    """The sweep loop of one campaign: each sweep by the session's executor
    (:class:`hw.executor.SweepExecutor`), then its features and record."""

    def __init__(self, rig: Rig, plan: CalibrationPlan, log: RunLog, safety: SafetyLimits,
                 process, overhead_s: float, bar, phantom: PhantomMap | None = None):
        from .exploration import ExplorationPlan

        self.plan, self.log, self.phantom = plan, log, phantom
        # a longitudinal sweep is centred on its target: "nodule" finds its zero there
        self.zero = ExplorationPlan(longitudinal_zero=logged_zero(log.header))
        self.offsets = is_offset_design(plan.design)
        self.process, self.overhead_s, self.bar = process, overhead_s, bar
        self.executor = SweepExecutor(rig, log, safety, _emitter(bar))

    def loop(self, todo: list[int], stop_after: int | None) -> tuple[str, dict | None]:
        remaining = sum(self.plan.sweep_s(i, self.overhead_s) for i in todo)
        for n, i in enumerate(todo):
            if stop_after is not None and n >= stop_after:
                return "stopped", None
            s = self.plan.sweeps[i]
            cmd = SweepCommand.from_dict(s.command_dict())
            done = self.executor.perform(cmd, self.zero.zero_point(cmd))
            if isinstance(done, Aborted):
                return "aborted", self.log.append(done.record)
            self._record(s, cmd, done.zero_mm, done.recording)
            remaining -= self.plan.sweep_s(i, self.overhead_s)
            if self.bar is not None:
                self.bar.set_postfix_str(f"rig time left {format_duration(remaining)}",
                                         refresh=False)
                self.bar.update(1)
        return "completed", None

    def _record(self, s, cmd: SweepCommand, zero: float, rec: SweepRecording) -> None:
        """Features first, then the recording durably, then its record."""
        out = sweep_features(rec, self.process)
        if self.offsets:
            from jaxpalp.lab.offset_protocol import sweep_windows

            out["windows"] = jsonable(sweep_windows(s, self.phantom, rec, self.plan.seed))
        ref = self.log.save_recording(cmd.sequence, rec)
        self.log.append({
            "type": "sweep", "sequence": cmd.sequence, "time_unix_s": time.time(),
            "command": cmd.to_dict(), "zero_mm": zero,
            "cell": {"direction": s.direction, "stiffness": s.stiffness,
                     "condition": s.condition, "trial": s.trial, "site": s.site,
                     "repeat": s.repeat, "target": s.target},
            "recording": ref, **out,
        })


def _emitter(bar) -> Callable[[str], None]:
    """Where an abort or failure line goes: above the progress bar (none without one:
    the caller reports the run's status)."""
    return bar.write if bar is not None else (lambda line: None)


def _progress_bar(progress: bool | None, total: int, initial: int):
    show = sys.stderr.isatty() if progress is None else bool(progress)
    if not show:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, desc="calibrate", unit="sweep")


def run_calibration(
    rig: Rig,
    plan: CalibrationPlan,
    log: str | Path,
    *,
    phantom: PhantomMap,
    safety: SafetyLimits = DEFAULT_SAFETY,
    resume: bool = False,
    process: Callable | None = None,
    progress: bool | None = None,
    overhead_s: float = DEFAULT_OVERHEAD_S,
    options: dict | None = None,
    stop_after: int | None = None,
    longitudinal_zero: str = "start",
) -> CalibrationRun:
    """Run (or resume) a calibration plan on a rig with a run log.

    Args:
        rig: the rig.
        plan: the plan (:func:`jaxpalp.lab.calibration_design.make_plan`).
        log: the run log directory (new, or the one to resume).
        phantom: the phantom map the plan was made on (stored in the header).
        safety: limits checked for the whole plan first, then per command and recording.
        resume: continue the campaign of ``log`` (same plan, checked by fingerprint).
        process: feature extractor (default ``jaxpalp.signal.process``).
        progress: tqdm bar with sweeps done / left and the rig time left (default: when
            stderr is a terminal).
        overhead_s: per-sweep rig time besides the sweep's periods, for the estimate (s).
        options: free-form JSON-able data for the header (e.g. the CLI's).
        stop_after: perform at most this many sweeps in this call (status "stopped").
        longitudinal_zero: where a longitudinal sweep finds its zero indentation
            (``jaxpalp.grid.ZERO_POINTS``): "start", the paper's, or "nodule", the middle
            of the line, over its target (the calibration's line is centred on it), as
            ``palpate`` does with a model calibrated so; stored in the header (a resumed
            campaign keeps the logged one) and in the campaign's attributes.

    Returns:
        A :class:`CalibrationRun`.

    Raises:
        ValueError: naming the field: a plan outside the safety limits (nothing moved), a
            log that exists (without ``resume``), is not a calibration or holds another
            plan, or whose sweeps differ from the plan's.
        FileNotFoundError: ``resume`` without a log there.
        RigError: the rig failed (logged first).
    """
    from jaxpalp.grid import ZERO_POINTS

    if longitudinal_zero not in ZERO_POINTS:
        raise ValueError(f"longitudinal_zero: expected one of {tuple(ZERO_POINTS)}, got "
                         f"{longitudinal_zero!r}")
    check_plan_safety(plan, safety)
    if resume:
        runlog = RunLog.open(log)
        try:
            check_log_header(runlog.header, plan)
            done = _logged_sequences(runlog, plan)
        except Exception:
            runlog.close()
            raise
        runlog.append({"type": "resume", "time_unix_s": time.time(), "sweeps": len(done),
                       "rig": rig.describe()})
    else:
        runlog = RunLog.create(log, _header(plan, phantom, rig, safety, options, overhead_s,
                                            longitudinal_zero))
        done = set()
    with runlog:
        if runlog.of_type("result"):
            return CalibrationRun("completed", len(done), len(plan), None, str(runlog.path))
        todo = [i for i in range(len(plan)) if i not in done]
        bar = _progress_bar(progress, len(plan), len(done))
        try:
            status, abort = _Campaign(rig, plan, runlog, safety, process, overhead_s,
                                      bar, phantom).loop(todo, stop_after)
        finally:
            if bar is not None:
                bar.close()
        n = len(runlog.of_type("sweep"))
        if status == "completed":
            runlog.append({"type": "result", "status": "completed", "sweeps": n})
        return CalibrationRun(status, n, len(plan), abort, str(runlog.path))


def _logged_sequences(runlog: RunLog, plan: CalibrationPlan) -> set[int]:
    """The sequences of the logged sweeps, each checked against the plan's command."""
    done = set()
    for r in runlog.of_type("sweep"):
        i = int(r["sequence"])
        if not 0 <= i < len(plan):
            raise ValueError(f"log: sweep record {i} lies outside the plan's {len(plan)} sweeps")
        want = plan.sweeps[i].command_dict()
        got = SweepCommand.from_dict(r["command"]).to_dict()
        if SweepCommand.from_dict(want).to_dict() != got:
            raise ValueError(f"log: sweep {i}'s logged command {got} differs from the plan's "
                             f"{want}")
        if i in done:
            raise ValueError(f"log: sweep {i} is logged twice")
        done.add(i)
    return done


def campaign_from_log(log: str | Path):
    """The campaign Dataset of a calibration run log (complete or partial).

    Raises:
        ValueError: not a calibration log (``log.kind``), or a corrupt one.
        FileNotFoundError: no run log there.
    """
    from .runlog import read_log

    header, records, _ = read_log(log)
    check_log_header(header)
    return campaign_from_records(header, records, str(log))


def offset_observations_from_log(log: str | Path):
    """The window observations of an offset campaign's log (complete or partial):
    :class:`jaxpalp.sim.offset_campaign.OffsetObservations`, one row per covered window.

    Raises:
        ValueError: not a calibration log, or not one of the offset protocol (named).
        FileNotFoundError: no run log there.
    """
    from jaxpalp.lab.offset_protocol import observations_from_records

    from .runlog import read_log

    header, records, _ = read_log(log)
    check_log_header(header)
    if not is_offset_design(header["plan"]["design"]):
        raise ValueError(f"log.plan.design: expected the offset protocol ('offsets[:T[,E]]'),"
                         f" got {header['plan']['design']!r}")
    return observations_from_records(records)


def _geometry(plan: dict, phantom: dict):
    """shift_mm (direction, trial), site_y_mm (condition, trial), site, repeat
    (direction, trial) of a plan's sweeps. A few-shot or cells plan's lateral sweeps of
    one trial index sit at a shift per condition (``jaxpalp.lab.calibration_design``):
    the (direction, trial) coordinates then hold the last one placed; each sweep's own
    start is in its record."""
    n_t, conds = plan["n_trials"], plan["conditions"]
    targets = {n["label"]: (n["x_mm"], n["y_mm"]) for n in phantom["nodules"] if n["label"]}
    targets.update({s["label"]: (s["x_mm"], s["y_mm"]) for s in phantom["empty_sites"]})
    shift = np.zeros((len(DIRECTIONS), n_t))
    site_y = np.full((len(conds), n_t), np.nan)
    site = np.zeros((len(DIRECTIONS), n_t), np.int64)
    repeat = np.zeros((len(DIRECTIONS), n_t), np.int64)
    for s in sorted(plan["sweeps"], key=lambda s: s["direction"] != "longitudinal"):
        di, t = DIRECTIONS.index(s["direction"]), s["trial"]
        x, y = s["start_mm"]
        site[di, t], repeat[di, t] = s["site"], s["repeat"]
        ci = conds.index(s["condition"])
        if s["direction"] == "lateral":
            shift[di, t] = x - targets[s["target"]][0]
            y_line = y + s["length_mm"] / 2
        else:
            y_line = y
        if np.isnan(site_y[ci, t]):
            site_y[ci, t] = y_line
    return shift, site_y, site, repeat


def campaign_from_records(header: dict, records: list[dict], log_path: str = ""):
    """The campaign Dataset of a calibration log's header and records."""
    plan, phantom = header["plan"], header["phantom"]
    ks, conds, n_t = plan["stiffnesses"], plan["conditions"], plan["n_trials"]
    for c in conds:
        if c not in CONDITIONS:
            raise ValueError(f"log.plan.conditions: expected names from {CONDITIONS}, got {c!r}")
    shape = (len(DIRECTIONS), len(ks), len(conds), n_t)
    data: dict[str, Any] = {v: np.full(shape, np.nan) for v in DATA_VARS}
    data["valid"] = np.zeros(shape, bool)
    extra = {v: np.full(shape, fill, dtype=object if v == "recording" else None)
             for v, fill in OPTIONAL_CELL_VARS.items()}
    extra["quality"] = np.zeros(shape, np.int16)
    extra["sequence"] = np.full(shape, -1, np.int64)
    # each sweep's nodule x from the phantom map (what the position correction is fitted on)
    nodule_x = {n["label"]: float(n["x_mm"]) for n in phantom["nodules"] if n["label"]}
    for r in records:
        if r["type"] != "sweep":
            continue
        c = r["cell"]
        idx = (DIRECTIONS.index(c["direction"]), ks.index(c["stiffness"]),
               conds.index(c["condition"]), int(c["trial"]))
        for v in FEATURES:
            val = r["features"][v]
            data[v][idx] = np.nan if val is None else float(val)
        for v in EXTRA_FEATURES:  # a log without them: NaN
            val = r["features"].get(v)
            extra[v][idx] = np.nan if val is None else float(val)
        bad = r["quality"] & ((1 << QUALITY_FLAGS.index("failed"))
                              | (1 << QUALITY_FLAGS.index("aborted")))
        data["valid"][idx] = bool(np.isfinite(data["prominence"][idx]) and not bad)
        extra["quality"][idx] = r["quality"]
        extra["nan_fraction"][idx] = r["nan_fraction"]
        extra["sequence"][idx] = r["sequence"]
        target = nodule_x.get(r["cell"].get("target"))
        if target is not None and c["condition"] != "none":
            extra["nodule_x_mm"][idx] = target
        extra["recording"][idx] = r["recording"]["file"]
    extra["recording"] = extra["recording"].astype(str)
    extra["nan_fraction"] = extra["nan_fraction"].astype(float)
    shift, site_y, site, repeat = _geometry(plan, phantom)
    rig = header.get("rig", {})
    source = rig.get("source_rig") or {}
    synthetic = int(rig.get("kind") == "sim" or source.get("kind") == "sim")
    n_kept = int((extra["sequence"] >= 0).sum())
    attrs = {"tissue": str(phantom.get("tissue", {}).get("id", "")), "synthetic": synthetic,
             "seed": int(plan["seed"]), "n_raw_kept": n_kept, "design": plan["design"],
             "phantom": str(phantom.get("name", "")), "rig": str(rig.get("kind", "")),
             "plan_fingerprint": header["plan_fingerprint"], "run_log": log_path,
             "n_planned": len(plan["sweeps"]), "longitudinal_zero": logged_zero(header)}
    ds = build_campaign(data, stiffnesses=ks, conditions=conds, shift_mm=shift,
                        site_y_mm=site_y, attrs=attrs, site=site, repeat=repeat, extra=extra)
    return ds.sel(direction=list(plan["directions"])) if len(plan["directions"]) < len(
        DIRECTIONS) else ds
