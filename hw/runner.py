"""The online runner: measured sweeps in, the jitted controller's next sweep out.

:func:`run_session` is Algorithm 1 on a rig. Per sweep (each phase one method of the
session loop):

1. the controller's action (direction, stiffness index) becomes a :class:`SweepCommand`
   through the :class:`hw.exploration.ExplorationPlan` (where the sweep goes);
2. *perform*, by the one sweep executor that calibration campaigns run too
   (:class:`hw.executor.SweepExecutor`): the command is checked against the
   :class:`hw.safety.SafetyLimits`; the rig sets the stiffness (the stiffness it reports
   must be the commanded one), finds the 0 mm indentation where the region changed, and
   sweeps; the recording is checked against its command and the limits
   (:func:`hw.safety.check_returned`);
3. *measure*: the raw recording is written and named in the log's ``pending.json``,
   both fsynced, *before* it is processed by the signal pipeline (``jaxpalp.signal.process``:
   Savitzky-Golay, ALS baseline, force peak prominence, x_n / y_n at the peak) into the
   exact float32 observation (:func:`hw.session_state.observation`);
4. its features, the decision and the observation are appended to the run log, flushed
   and fsynced;
5. *update*: only then the belief is updated, by :meth:`jaxpalp.Controller.step`
   (observe, next action and the stopping rule in one jitted call: the same functions
   the batched simulation runs inside ``lax.while_loop``; nothing of Algorithm 1 is
   written here), and the belief is logged.

A safety abort (force limit, workspace, stiffness range, watchdog, stop) asks the rig to
stop (retract) and ends the session with status "aborted": the abort record and the
result record are one append, and an abort is terminal (a resume after a crash between
them only writes the result). A rig failure (timeout, disconnection, protocol error) or a
Ctrl-C is logged and re-raised; the session can be resumed.

:func:`resume` takes the log's lock, verifies every recording the log names (name under
``sweeps/`` and SHA-256), replays its sweeps through the same jitted ``step`` to the
bit-identical belief (:func:`hw.session_state.replay_state`), processes a raw recording
the crash left without its sweep record instead of sweeping again, and continues the
session under the logged limits or stricter ones.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax

from jaxpalp import summary
from jaxpalp.controller import Action, Controller, ControllerState
from jaxpalp.grid import DIRECTIONS
from jaxpalp.recording import SweepRecording

from .executor import Aborted, SweepExecutor
from .exploration import DEFAULT_PLAN, ExplorationPlan
from .rig import Rig, SweepCommand
from .runlog import RunLog, jsonable, verify_recording
from .safety import ABORT_CAUSES, DEFAULT_SAFETY, SafetyLimits
from .session_state import (
    OBSERVATION_FIELDS,
    action_dict,
    check_fingerprint,
    controller_fingerprint,
    observation,
    replay_state,
    sweep_row,
)

__all__ = [
    "HEADER_LINE",
    "Process",
    "SessionResult",
    "default_process",
    "format_row",
    "logged_safety",
    "resume",
    "run_session",
]

#: A feature extractor: recording -> features with ``prominence`` (N), ``x_n``, ``y_n``
#: (mm) and optionally a boolean ``valid``.
Process = Callable[[SweepRecording], Any]


class SessionResult(NamedTuple):
    """The outcome of a session.

    Attributes:
        status: "completed" (Algorithm 1 stopped) or "aborted" (a safety abort).
        result: the estimate (:func:`jaxpalp.summary.result_dict`: p_nodule, detected,
            depth_mm, max_p_depth, x_mm, y_mm, sweeps).
        rows: one dict per sweep (:func:`jaxpalp.summary.sweep_rows` plus the command's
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


#: The live table's column titles (the core's sweep table plus the rig's measured columns).
HEADER_LINE = summary.sweep_header(measured=True)


def format_row(row: dict) -> str:
    """One sweep's line of the live table (:func:`jaxpalp.summary.format_sweep_row`)."""
    return summary.format_sweep_row(row, measured=True)


def _estimate(ctrl: Controller, state: ControllerState) -> tuple[float, float]:
    r = ctrl.result(state)
    return float(r.x), float(r.y)


class _Session:
    """The loop's mutable bookkeeping (one place for run_session and resume).

    One sweep of :meth:`loop` runs the phases of the module docstring in order:
    :meth:`_perform` (safety check, stiffness, 0 mm detection, the sweep and the check of
    what came back), :meth:`_measure` (features and the durable sweep record, before
    anything else uses them) and :meth:`_update` (the jitted step and the belief record);
    :meth:`_finish` writes the result.
    """

    def __init__(self, rig: Rig, ctrl: Controller, log: RunLog, plan: ExplorationPlan,
                 safety: SafetyLimits, process: Process, emit):
        self.rig, self.ctrl, self.log, self.plan = rig, ctrl, log, plan
        self.safety, self.process, self.emit = safety, process, emit
        self.rows: list[dict] = []
        self.executor = SweepExecutor(rig, log, safety, emit)
        self.pending: dict | None = None  # a raw recording a crash left without its sweep

    def loop(self, state, action, go, sequence: int, n_lateral: int) -> SessionResult:
        """Sweep until Algorithm 1 stops or a safety abort; returns the session's outcome."""
        abort = None
        while bool(go):
            direction = DIRECTIONS[int(action.direction)]
            cmd = self.plan.command(sequence, direction, self.ctrl.stiffness(action),
                                    n_lateral, _estimate(self.ctrl, state))
            if self.pending is not None and self.pending["sequence"] == sequence:
                zero, rec, raw = self._pending(cmd)
            else:
                zero, rec, abort = self._perform(cmd)
                if abort is not None:
                    break
                raw = None
            obs, t_process = self._measure(cmd, action, zero, rec, raw)
            state, action, go = self._update(state, action, cmd, obs, t_process)
            n_lateral += direction == "lateral"
            sequence += 1
        return self._finish(state, abort)

    def _perform(self, cmd: SweepCommand):
        """Phase 2 (and 3's checks of what came back), by the shared
        :class:`hw.executor.SweepExecutor`: (0 mm height, recording, None), or
        (None, None, the abort record) after a safety abort (the rig asked to stop).

        Raises:
            RigError: the rig failed (logged first).
            KeyboardInterrupt: Ctrl-C (logged first).
        """
        done = self.executor.perform(cmd, self.plan.zero_point(cmd))
        if isinstance(done, Aborted):
            return None, None, done.record
        return done.zero_mm, done.recording, None

    def _pending(self, cmd: SweepCommand):
        """The pending raw recording (after a crash before its sweep record):
        (0 mm height, recording, pending entry), the rig not asked again."""
        raw, self.pending = self.pending, None
        if raw["command"] != cmd.to_dict():
            raise ValueError(f"pending.command: expected {cmd.to_dict()} "
                             f"as the controller commands it now, logged {raw['command']}")
        self.emit(f"sweep {cmd.sequence + 1}: its raw recording was logged before the crash; "
                  "processed now, not swept again")
        self.executor.zero.known(cmd, raw["zero_mm"], self.plan.zero_point(cmd))
        return raw["zero_mm"], self.log.load_recording(raw["recording"]), raw

    def _measure(self, cmd: SweepCommand, action: Action, zero, rec: SweepRecording,
                 raw: dict | None = None):
        """Phases 3-4: the recording and the pending entry naming it written durably
        (unless ``raw``, the entry a crash left), then features and observation, then the
        sweep record. Returns (observation, processing time s)."""
        if raw is None:
            ref = self.log.save_recording(cmd.sequence, rec)
            raw = self.log.save_pending({"sequence": cmd.sequence, "command": cmd.to_dict(),
                                         "zero_mm": zero, "recording": ref})
        ref = raw["recording"]
        t0 = time.perf_counter()
        features = self.process(rec)
        obs = observation(features, cmd.direction)
        t_process = time.perf_counter() - t0
        self.log.append({
            "type": "sweep", "sequence": cmd.sequence, "time_unix_s": time.time(),
            "command": cmd.to_dict(), "zero_mm": zero, "action": action_dict(action),
            "recording": ref, "features": jsonable(features),
            "observation": dict(zip(OBSERVATION_FIELDS, obs, strict=True)),
        })
        return obs, t_process

    def _update(self, state, action: Action, cmd: SweepCommand, obs, t_process: float):
        """Phase 5: the jitted step, then the belief record and the live table's row.
        Returns (state, next action, continue flag)."""
        t1 = time.perf_counter()
        # the old state is not kept: its buffers are donated to the new one
        state, action, go = jax.block_until_ready(
            self.ctrl.step(state, action, *obs, donate=True))
        compute_s = t_process + time.perf_counter() - t1
        row = sweep_row(self.ctrl, state, cmd, obs, compute_s)
        self.log.append({"type": "belief", "sequence": cmd.sequence,
                         **{k: row[k] for k in ("p_nodule", "max_p_depth", "info_gain_nats",
                                                "valid", "p_depth", "compute_s")},
                         "next_action": action_dict(action), "continue": bool(go)})
        self.rows.append(row)
        self.emit(format_row(row))
        return state, action, go

    def _finish(self, state, abort: dict | None, logged: bool = False) -> SessionResult:
        """Log the result record (in one append with the abort record, unless ``logged``)
        and print the estimate line."""
        status = "aborted" if abort is not None else "completed"
        result = summary.result_dict(self.ctrl, state)
        records = [] if abort is None or logged else [abort]
        self.log.append_all([*records, {"type": "result", "status": status, **result}])
        self.emit(summary.format_result(result))
        return SessionResult(status, result, self.rows, abort, state, str(self.log.path))

    def ended(self, state) -> SessionResult:
        """The outcome of a session whose log already holds its result record."""
        r = self.log.of_type("result")[-1]
        result = {k: r[k] for k in summary.result_dict(self.ctrl, state)}
        aborts = self.log.of_type("abort")
        return SessionResult(r["status"], result, self.rows,
                             aborts[-1] if r["status"] == "aborted" else None, state,
                             str(self.log.path))

    def restore_belief(self, action, go) -> None:
        """Append the belief record of the last logged sweep when a crash left it out
        (the replayed belief, bit for bit; its compute time unknown)."""
        sweeps = self.log.of_type("sweep")
        if not sweeps or not self.rows:
            return
        seq = sweeps[-1]["sequence"]
        if any(r["type"] == "belief" and r["sequence"] == seq for r in self.log.records):
            return
        row = self.rows[-1]
        self.log.append({"type": "belief", "sequence": seq,
                         **{k: row[k] for k in ("p_nodule", "max_p_depth", "info_gain_nats",
                                                "valid", "p_depth", "compute_s")},
                         "next_action": action_dict(action), "continue": bool(go)})

    def mark_resumed(self) -> int:
        """Log and print the resumption (and the replayed rows); returns the logged sweeps."""
        n = len(self.log.of_type("sweep"))
        self.log.append({"type": "resume", "time_unix_s": time.time(), "sweeps": n,
                         "rig": self.rig.describe(), "safety": self.safety.to_dict()})
        self.emit(f"resumed {self.log.path}: {n} logged sweeps replayed")
        self.emit(HEADER_LINE)
        for row in self.rows:
            self.emit(format_row(row))
        return n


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
            :class:`hw.zmq.ZmqRig`, ...).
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
        KeyboardInterrupt: Ctrl-C (logged first, as an "interrupted" abort: resumable).
        ValueError: the log directory already holds a session.
        hw.runlog.RunLogBusy: another process is creating a log there.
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


def logged_safety(header: dict, records: list[dict]) -> SafetyLimits:
    """The limits a log's session last ran under: its header's, or those of its latest
    "resume" record (each resume may only have made them stricter)."""
    limits = SafetyLimits.from_dict(header["safety"])
    for r in records:
        if r["type"] == "resume" and r.get("safety") is not None:
            limits = SafetyLimits.from_dict(r["safety"])
    return limits


def _terminal_abort(records: list[dict]) -> dict | None:
    """The safety abort that ended a session whose result a crash did not write."""
    last = next((r for r in reversed(records) if r["type"] != "resume"), None)
    if last is not None and last["type"] == "abort" and last["cause"] in ABORT_CAUSES:
        return last
    return None


def _pending_raw(log: RunLog) -> dict | None:
    """The pending raw recording of the next sweep, whose sweep record a crash did not
    write (None: none, or a stale one of a logged sweep); its name and SHA-256 checked."""
    pending = log.pending()
    n = len(log.of_type("sweep"))
    if pending is None or pending["sequence"] != n:
        return None
    try:
        verify_recording(log.path, pending["recording"])
    except (ValueError, OSError) as e:
        raise ValueError(f"pending.json (sweep {n}): {e}") from None
    return pending


def _verify_recordings(log: RunLog) -> None:
    """Every recording the log names: its name under sweeps/ and its SHA-256."""
    for r in log.records:
        if r["type"] in ("sweep", "abort") and r.get("recording") is not None:
            try:
                verify_recording(log.path, r["recording"])
            except (ValueError, OSError) as e:
                raise ValueError(f"records[{r['type']} {r.get('sequence')}]: {e}") from None


def resume(
    log: str | Path,
    rig: Rig,
    controller: Controller,
    *,
    safety: SafetyLimits | None = None,
    process: Process | None = None,
    progress: bool | Callable[[str], None] = True,
) -> SessionResult:
    """Continue a session after a crash: replay the log to the same belief, then go on.

    The logged observations (exact float32 values) go through the same jitted
    :meth:`Controller.step` in the same order, so the belief is bit-for-bit the one the
    interrupted session held; each logged decision is checked against the controller's.
    A truncated last record is discarded with a warning. A session that already ended
    (a "result" record, or a safety abort whose result a crash did not write) is
    returned as it ended. A raw recording logged without its sweep record is processed,
    not swept again; a sweep record logged without its belief record gets it (replayed).

    Args:
        log: the run log directory.
        rig: the rig to continue on.
        controller: the same controller configuration (checked by fingerprint).
        safety: limits to continue under; each must be as strict as the logged one or
            stricter (default: the logged limits).
        process, progress: as in :func:`run_session`.

    Raises:
        ValueError: naming the field, for another controller, a corrupt log, a recording
            that is missing, renamed out of ``sweeps/`` or changed (SHA-256), or limits
            looser than the logged ones.
        FileNotFoundError: no run log there.
        hw.runlog.RunLogBusy: another process has the log open.
    """
    emit = _progress_fn(progress)
    with RunLog.open(log) as runlog:
        header = runlog.header
        check_fingerprint(header["controller"], controller)
        _verify_recordings(runlog)
        limits = logged_safety(header, runlog.records)
        if safety is not None:
            if not isinstance(safety, SafetyLimits):
                raise ValueError(f"safety: expected a SafetyLimits, got "
                                 f"{type(safety).__name__}")
            safety.check_within(limits, "safety")
            limits = safety
        state, action, go, n_lateral, rows = replay_state(controller, runlog.records,
                                                          header["seed"])
        session = _Session(rig, controller, runlog, ExplorationPlan.from_dict(header["plan"]),
                           limits, process or default_process(), emit)
        session.rows = rows
        if runlog.of_type("result"):
            return session.ended(state)
        abort = _terminal_abort(runlog.records)
        if abort is not None:
            emit(f"resumed {runlog.path}: the session ended with an abort "
                 f"({abort['cause']}); its result is written now")
            return session._finish(state, abort, logged=True)
        session.restore_belief(action, go)
        session.pending = _pending_raw(runlog)
        n_sweeps = session.mark_resumed()
        return session.loop(state, action, go, n_sweeps, n_lateral)
