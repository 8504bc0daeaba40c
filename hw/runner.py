"""The online runner: measured sweeps in, the jitted controller's next sweep out.

:func:`run_session` is Algorithm 1 on a rig. Per sweep:

1. the controller's action (direction, stiffness index) becomes a :class:`SweepCommand`
   through the :class:`hw.plan.ExplorationPlan` (where the sweep goes);
2. the command is checked against the :class:`hw.rig.SafetyLimits`; the rig sets the
   stiffness, finds the 0 mm indentation where the region changed, and sweeps;
3. the recording is checked (force limit) and processed by the signal pipeline
   (``jaxpalp.signal.process``: Savitzky-Golay, ALS baseline, force peak prominence,
   x_n / y_n at the peak);
4. the raw recording, its features, the decision and the exact float32 observation are
   appended to the run log, flushed and fsynced;
5. only then the belief is updated, by :meth:`jaxpalp.Controller.step` (observe, next
   action and the stopping rule in one jitted call: the same functions the batched
   simulation runs inside ``lax.while_loop``; nothing of Algorithm 1 is written here).

A safety abort (force limit, workspace, stiffness range) ends the session with status
"aborted", logged with its cause; a rig failure (timeout, disconnection, protocol error)
is logged and re-raised. :func:`resume` replays a log's sweeps through the same jitted
``step`` to the bit-identical belief, then continues the session.

Observation model (paper, Algorithm 1 line 21): a lateral sweep reports y_n (probe y at
the force peak) and x_n (tactile prominence map at that instant); a longitudinal sweep
reports x_n only.
"""

from __future__ import annotations

import hashlib
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np

from jaxpalp import report
from jaxpalp.controller import DIRECTION_NAMES, Action, Controller, ControllerState
from jaxpalp.recording import SweepRecording

from .plan import DEFAULT_PLAN, ExplorationPlan
from .rig import (
    DEFAULT_SAFETY,
    Rig,
    RigError,
    RigProtocolError,
    RigTimeout,
    SafetyAbort,
    SafetyLimits,
    SweepCommand,
    check_command,
    check_recording,
)
from .runlog import RunLog, jsonable

#: A feature extractor: recording -> features with ``prominence`` (N), ``x_n``, ``y_n``
#: (mm) and optionally a boolean ``valid``.
Process = Callable[[SweepRecording], Any]
#: Re-detect the 0 mm indentation when a sweep starts farther than this from the last
#: detection (mm): "each time the region of exploration is changed" (paper).
ZERO_REDETECT_MM = 1.0


class SessionResult(NamedTuple):
    """The outcome of a session.

    Attributes:
        status: "completed" (Algorithm 1 stopped) or "aborted" (a safety abort).
        result: the estimate (:func:`jaxpalp.report.result_dict`: p_nodule, detected,
            depth_mm, max_p_depth, x_mm, y_mm, sweeps).
        rows: one dict per sweep (:func:`jaxpalp.report.sweep_rows` plus the command's
            start, the measured x_n / y_n and the compute latency).
        abort: the abort record (cause, detail) or None.
        state: the final controller state.
        log_path: the run log directory.
    """

    status: str
    result: dict
    rows: list[dict]
    abort: dict | None
    state: ControllerState
    log_path: str

    def to_json(self) -> dict:
        """The CLI's ``--json`` object: detected, p_nodule, depth_mm, x_mm, y_mm, sweeps..."""
        return jsonable({**self.result, "status": self.status, "log": self.log_path,
                         "abort": self.abort,
                         "p_depth": self.rows[-1]["p_depth"] if self.rows else None})


def default_process() -> Process:
    """``jaxpalp.signal.process`` (imported on first use)."""
    try:
        from jaxpalp.signal import process
    except ImportError as e:  # pragma: no cover - depends on the tree
        raise RuntimeError("jaxpalp.signal.process is not available in this tree; pass "
                           "process= to run_session") from e
    return process


def observation(features, direction: str) -> tuple[float, float, float]:
    """The (prominence N, x mm, y mm) fed to the controller, as exact float32 values.

    NaN marks what the sweep did not measure (y of a longitudinal sweep) or a sweep the
    pipeline flagged invalid (its prominence; the controller then rejects it).
    """
    def f32(v) -> float:
        v = np.asarray(v, np.float32)
        if v.shape != ():
            raise ValueError(f"features: expected scalar fields, got shape {v.shape}")
        return float(v)

    f = f32(features.prominence)
    valid = getattr(features, "valid", True)
    if not bool(np.all(np.asarray(valid))):
        f = math.nan
    x = f32(features.x_n)
    y = f32(features.y_n) if direction == "lateral" else math.nan
    return f, x, y


def controller_fingerprint(ctrl: Controller) -> dict:
    """What identifies a controller configuration (checked by :func:`resume`)."""
    h = hashlib.sha256()
    for t in (ctrl.lateral, ctrl.longitudinal):
        h.update(t.family.encode())
        for a in (t.weights, t.means, t.scales):
            a = np.asarray(a)
            h.update(str((a.dtype, a.shape)).encode())
            h.update(a.tobytes())
    return {
        "rule": ctrl.rule,
        "thresholds": list(ctrl.thresholds),
        "max_sweeps": ctrl.max_sweeps,
        "p_nodule": ctrl.p_nodule,
        "fixed_index": ctrl.fixed_index,
        "depths_mm": ctrl.grid.depths.tolist(),
        "stiffnesses_nm_per_rad": ctrl.grid.stiffnesses.tolist(),
        "k_detect_nm_per_rad": ctrl.grid.k_detect,
        "eig_points": None if ctrl.eig is None else int(np.shape(ctrl.eig[0])[-1]),
        "tables_sha256": h.hexdigest(),
    }


def _printer(stream) -> Callable[[str], None]:
    def emit(line: str) -> None:
        print(line, file=stream, flush=True)

    return emit


def _progress_fn(progress) -> Callable[[str], None]:
    if progress is True:
        return _printer(sys.stdout)
    if progress in (False, None):
        return lambda line: None
    if callable(progress):
        return progress
    raise ValueError(f"progress: expected a bool or a callable(str), got {progress!r}")


HEADER_LINE = (f"{'sweep':>5} {'direction':<12} {'K Nm/rad':>8} {'F N':>8} {'P(N)':>9} "
               f"{'max P(d)':>8} {'IG nats':>8} {'x_n mm':>7} {'y_n mm':>7} {'ms':>6}")


def format_row(row: dict) -> str:
    """One sweep's line of the live table."""
    def mm(v):
        return f"{v:7.1f}" if v is not None and math.isfinite(v) else f"{'-':>7}"

    return (f"{row['sweep']:>5} {row['direction']:<12} {row['stiffness_nm_per_rad']:>8.2f} "
            f"{row['prominence_n']:>8.3f} {row['p_nodule']:>9.5f} {row['max_p_depth']:>8.3f} "
            f"{row['info_gain_nats']:>8.3f} {mm(row['x_n_mm'])} {mm(row['y_n_mm'])} "
            f"{1e3 * row['compute_s']:>6.1f}" + ("" if row["valid"] else "  (rejected)"))


def _row(ctrl, state, cmd: SweepCommand, obs, compute_s: float) -> dict:
    row = report.sweep_rows(ctrl, state)[-1]
    row.update(start_mm=list(cmd.start_mm), x_n_mm=obs[1], y_n_mm=obs[2],
               compute_s=compute_s)
    return row


def _action_dict(action: Action) -> dict:
    return {"direction": int(action.direction), "stiffness_index": int(action.stiffness_index)}


def _estimate(ctrl: Controller, state: ControllerState) -> tuple[float, float]:
    r = ctrl.result(state)
    return float(r.x), float(r.y)


class _Session:
    """The loop's mutable bookkeeping (one place for run_session and resume)."""

    def __init__(self, rig: Rig, ctrl: Controller, log: RunLog, plan: ExplorationPlan,
                 safety: SafetyLimits, process: Process, emit):
        self.rig, self.ctrl, self.log, self.plan = rig, ctrl, log, plan
        self.safety, self.process, self.emit = safety, process, emit
        self.rows: list[dict] = []
        self.zero_xy: tuple[float, float] | None = None

    def loop(self, state, action, go, sequence: int, n_lateral: int) -> SessionResult:
        ctrl, log = self.ctrl, self.log
        abort = None
        while bool(go):
            direction = DIRECTION_NAMES[int(action.direction)]
            cmd = self.plan.command(sequence, direction, ctrl.stiffness(action), n_lateral,
                                    _estimate(ctrl, state))
            try:
                check_command(cmd, self.safety)
                self.rig.set_stiffness(cmd.stiffness_nm_per_rad)
                zero = self._zero(cmd)
                rec = self.rig.sweep(cmd)
                check_recording(rec, self.safety)
            except SafetyAbort as e:
                ref = None if e.recording is None else log.save_recording(
                    sequence, e.recording, suffix="_aborted")
                abort = log.append({"type": "abort", "sequence": sequence, "cause": e.cause,
                                    "detail": e.detail, "command": cmd.to_dict(),
                                    "recording": ref, "time_unix_s": time.time()})
                self.emit(f"sweep {sequence + 1} ABORTED ({e.cause}): {e.detail}")
                break
            except RigError as e:
                cause = ("rig_timeout" if isinstance(e, RigTimeout) else
                         "rig_protocol" if isinstance(e, RigProtocolError) else "rig_error")
                log.append({"type": "abort", "sequence": sequence, "cause": cause,
                            "detail": str(e), "command": cmd.to_dict(), "recording": None,
                            "time_unix_s": time.time()})
                self.emit(f"sweep {sequence + 1} FAILED ({cause}): {e}")
                raise
            t0 = time.perf_counter()
            features = self.process(rec)
            obs = observation(features, direction)
            t_process = time.perf_counter() - t0
            ref = log.save_recording(sequence, rec)
            log.append({
                "type": "sweep", "sequence": sequence, "time_unix_s": time.time(),
                "command": cmd.to_dict(), "zero_mm": zero, "action": _action_dict(action),
                "recording": ref, "features": jsonable(features),
                "observation": {"prominence_n": obs[0], "x_mm": obs[1], "y_mm": obs[2]},
            })
            t1 = time.perf_counter()
            state, action, go = jax.block_until_ready(ctrl.step(state, action, *obs))
            compute_s = t_process + time.perf_counter() - t1
            row = _row(ctrl, state, cmd, obs, compute_s)
            log.append({"type": "belief", "sequence": sequence,
                        **{k: row[k] for k in ("p_nodule", "max_p_depth", "info_gain_nats",
                                               "valid", "p_depth", "compute_s")},
                        "next_action": _action_dict(action), "continue": bool(go)})
            self.rows.append(row)
            self.emit(format_row(row))
            n_lateral += direction == "lateral"
            sequence += 1
        status = "aborted" if abort is not None else "completed"
        result = report.result_dict(ctrl, state)
        log.append({"type": "result", "status": status, **result})
        title = "aborted" if abort else "estimate"
        self.emit(report.format_sweeps([], result, title).splitlines()[-1])
        return SessionResult(status, result, self.rows, abort, state, str(log.path))

    def _zero(self, cmd: SweepCommand) -> float | None:
        x, y = cmd.start_mm
        if self.zero_xy is None or math.hypot(x - self.zero_xy[0],
                                              y - self.zero_xy[1]) > ZERO_REDETECT_MM:
            self.zero_mm = float(self.rig.find_zero(x, y))
            self.zero_xy = (x, y)
        return self.zero_mm


def run_session(
    rig: Rig,
    controller: Controller,
    log: str | Path,
    *,
    seed: int = 0,
    plan: ExplorationPlan = DEFAULT_PLAN,
    safety: SafetyLimits = DEFAULT_SAFETY,
    process: Process | None = None,
    progress: bool | Callable[[str], None] = True,
    options: dict | None = None,
) -> SessionResult:
    """Run one autonomous palpation on a rig (Algorithm 1) with a new run log.

    Args:
        rig: the rig (:class:`hw.simrig.SimRig`, :class:`hw.replay.ReplayRig`,
            :class:`hw.zmq_client.ZmqRig`, ...).
        controller: the jitted Algorithm 1 (:class:`jaxpalp.Controller`).
        log: directory of the new run log (must not hold one).
        seed: seed of the controller's key (the "random" rule).
        plan: where the sweeps go.
        safety: limits checked before each command and on each recording.
        process: feature extractor (default ``jaxpalp.signal.process``).
        progress: True prints a line per sweep to stdout; a callable receives each line;
            False is silent.
        options: free-form JSON-able data stored in the log header (e.g. CLI options,
            so that a resumed session rebuilds the same rig and controller).

    Returns:
        The :class:`SessionResult`.

    Raises:
        RigError: the rig failed (logged first).
        ValueError: the log directory already holds a session.
    """
    if not isinstance(controller, Controller):
        raise ValueError(f"controller: expected a jaxpalp.Controller, got "
                         f"{type(controller).__name__}")
    header = {"controller": controller_fingerprint(controller), "plan": plan.to_dict(),
              "safety": safety.to_dict(), "rig": rig.describe(), "seed": int(seed),
              "options": options or {}}
    emit = _progress_fn(progress)
    with RunLog.create(log, header) as runlog:
        session = _Session(rig, controller, runlog, plan, safety,
                           process or default_process(), emit)
        state = controller.init(jax.random.key(int(seed)))
        action = controller.next_action(state)
        emit(HEADER_LINE)
        return session.loop(state, action, True, 0, 0)


def replay_state(controller: Controller, records: list[dict], seed: int):
    """The controller state after a log's sweep records, through the same jitted step.

    Each logged decision is checked against the controller's, and each logged belief
    (P(N), max P(d), IG) against the replayed one, exactly.

    Returns:
        (state, next action, continue flag, number of lateral sweeps, per-sweep rows).

    Raises:
        ValueError: a logged action or belief differs from the replay (another
            controller, or a corrupt log).
    """
    state = controller.init(jax.random.key(int(seed)))
    action, go = controller.next_action(state), True
    beliefs = {r["sequence"]: r for r in records if r["type"] == "belief"}
    n_lateral, rows = 0, []
    for i, rec in enumerate(r for r in records if r["type"] == "sweep"):
        if rec["sequence"] != i:
            raise ValueError(f"records: expected sweep sequence {i}, got {rec['sequence']}")
        logged = rec["action"]
        if logged != _action_dict(action) or not bool(go):
            raise ValueError(f"records[sweep {i}].action: expected {_action_dict(action)} "
                             f"(continue={bool(go)}) from the controller, logged {logged}")
        o = rec["observation"]
        obs = tuple(math.nan if o[k] is None else float(o[k])
                    for k in ("prominence_n", "x_mm", "y_mm"))
        state, action, go = controller.step(state, action, *obs)
        row = _row(controller, state, SweepCommand.from_dict(rec["command"]), obs,
                   beliefs[i]["compute_s"] if i in beliefs else math.nan)
        if i in beliefs:
            for k in ("p_nodule", "max_p_depth", "info_gain_nats"):
                if jsonable(row[k]) != beliefs[i][k]:
                    raise ValueError(f"records[belief {i}].{k}: expected {beliefs[i][k]!r} "
                                     f"as logged, replayed {row[k]!r}")
        rows.append(row)
        n_lateral += logged["direction"] == 0
    return state, action, go, n_lateral, rows


def resume(
    log: str | Path,
    rig: Rig,
    controller: Controller,
    *,
    process: Process | None = None,
    progress: bool | Callable[[str], None] = True,
) -> SessionResult:
    """Continue a session after a crash: replay the log to the same belief, then go on.

    The logged observations (exact float32 values) go through the same jitted
    :meth:`Controller.step` in the same order, so the belief is bit-for-bit the one the
    interrupted session held; each logged decision is checked against the controller's.
    A truncated last record is discarded with a warning. A session that already ended
    (a "result" record) is returned as it ended.

    Args:
        log: the run log directory.
        rig: the rig to continue on.
        controller: the same controller configuration (checked by fingerprint).
        process, progress: as in :func:`run_session`.

    Raises:
        ValueError: naming the field, for another controller or a corrupt log.
        FileNotFoundError: no run log there.
    """
    emit = _progress_fn(progress)
    with RunLog.open(log) as runlog:
        header = runlog.header
        want = header["controller"]
        have = jsonable(controller_fingerprint(controller))
        for k in want:
            if want[k] != have.get(k):
                raise ValueError(f"controller.{k}: expected {want[k]!r} as logged, got "
                                 f"{have.get(k)!r}")
        plan = ExplorationPlan.from_dict(header["plan"])
        safety = SafetyLimits.from_dict(header["safety"])
        state, action, go, n_lateral, rows = replay_state(controller, runlog.records,
                                                          header["seed"])
        session = _Session(rig, controller, runlog, plan, safety,
                           process or default_process(), emit)
        session.rows = rows
        sweeps = runlog.of_type("sweep")
        done = runlog.of_type("result")
        if done:
            r = done[-1]
            result = {k: r[k] for k in report.result_dict(controller, state)}
            aborts = runlog.of_type("abort")
            return SessionResult(r["status"], result, session.rows,
                                 aborts[-1] if r["status"] == "aborted" else None, state,
                                 str(runlog.path))
        runlog.append({"type": "resume", "time_unix_s": time.time(), "sweeps": len(sweeps),
                       "rig": rig.describe()})
        emit(f"resumed {runlog.path}: {len(sweeps)} logged sweeps replayed")
        emit(HEADER_LINE)
        for row in session.rows:
            emit(format_row(row))
        return session.loop(state, action, go, len(sweeps), n_lateral)
