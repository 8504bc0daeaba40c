"""One sweep on a rig, with every safety behaviour: the executor that palpation sessions
(:mod:`hw.runner`) and calibration campaigns (:mod:`hw.calibrate`) both run.

:meth:`SweepExecutor.perform` carries out one :class:`hw.rig.SweepCommand`:

1. the command is checked against the :class:`hw.safety.SafetyLimits`
   (:func:`hw.safety.check_command`: workspace, stiffness range, indentation, speed);
2. the rig sets the stiffness, and the stiffness it reports must be the commanded one
   (a rig that sets another is refused: every sweep would be filed under the wrong level);
3. the 0 mm indentation is found where the sweep starts elsewhere
   (:class:`hw.exploration.ZeroHeight`);
4. the rig sweeps, and the recording must answer its command
   (:func:`hw.safety.check_returned`: direction, stiffness, commanded metadata, position
   and indentation streams, the force limit; a rig that replays another run by design,
   ``answers_commands = False``, gets the force check only).

What can go wrong, and what the executor does (the log is written before anything is
re-raised, so nothing that happened is lost):

* a safety abort (force limit, workspace, stiffness range, watchdog, the rig's own stop):
  the rig is asked to stop and retract (:meth:`SweepExecutor.stop_rig`), the partial
  recording is saved, and :class:`Aborted` carries the abort record; the caller appends it
  (a session in one append with its result, a campaign alone);
* a rig failure (timeout, protocol error, disconnection): an abort record with cause
  ``rig_timeout`` / ``rig_protocol`` / ``rig_error`` is appended and the error re-raised;
* Ctrl-C: an ``interrupted`` abort record is appended and ``KeyboardInterrupt``
  re-raised (a :class:`hw.zmq.ZmqRig` has sent its stop already; an in-process rig is
  interrupted in this process).

The failures are not terminal: a session or campaign can be resumed after them.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import NamedTuple

from jaxpalp.recording import SweepRecording

from .errors import RigError, RigProtocolError, RigTimeout
from .exploration import ZeroHeight
from .rig import Rig, SweepCommand
from .runlog import RunLog, jsonable
from .safety import SafetyAbort, SafetyLimits, check_command, check_recording, check_returned

__all__ = ["Aborted", "Performed", "SweepExecutor", "failure_cause", "same_stiffness"]


class Performed(NamedTuple):
    """A sweep carried out and checked.

    Attributes:
        zero_mm: the 0 mm indentation height the sweep ran from (mm).
        recording: the rig's recording, checked against its command.
    """

    zero_mm: float
    recording: SweepRecording


class Aborted(NamedTuple):
    """A sweep ended by a safety abort (the rig already asked to stop).

    Attributes:
        record: the run log's abort record (not yet appended): type, sequence, cause,
            detail, command, recording (the saved partial recording or None), time.
    """

    record: dict


def same_stiffness(reported, commanded: float) -> bool:
    """Whether a stiffness a rig reports (Nm/rad) is the commanded one (1e-6 relative)."""
    if isinstance(reported, bool):
        return False
    try:
        k = float(reported)
    except (TypeError, ValueError):
        return False
    return abs(k - commanded) <= 1e-6 * max(1.0, abs(commanded))


def failure_cause(error: BaseException | None) -> str:
    """The abort record's cause of a rig failure (None: Ctrl-C)."""
    if error is None:
        return "interrupted"
    if isinstance(error, RigTimeout):
        return "rig_timeout"
    if isinstance(error, RigProtocolError):
        return "rig_protocol"
    return "rig_error"


class SweepExecutor:
    """Performs sweeps on one rig under one set of limits, logging what goes wrong.

    Args:
        rig: the rig.
        log: the open run log (partial recordings and failure records go there).
        safety: the limits every command and recording is checked against.
        emit: receives one line per abort or failure (the progress printer).
    """

    def __init__(self, rig: Rig, log: RunLog, safety: SafetyLimits,
                 emit: Callable[[str], None] = lambda line: None):
        self.rig, self.log, self.safety, self.emit = rig, log, safety, emit
        self.zero = ZeroHeight()

    def perform(self, cmd: SweepCommand,
                zero_point: tuple[float, float] | None = None) -> Performed | Aborted:
        """Carry out one sweep (module docstring, steps 1-4).

        Args:
            cmd: the command.
            zero_point: where its 0 mm indentation is found (x, y) in mm (default: the
                command's start; ``ExplorationPlan.zero_point``).

        Returns:
            :class:`Performed`, or :class:`Aborted` after a safety abort.

        Raises:
            RigError: the rig failed (its abort record appended first).
            KeyboardInterrupt: Ctrl-C (its ``interrupted`` record appended first).
        """
        try:
            check_command(cmd, self.safety)
            k = self.rig.set_stiffness(cmd.stiffness_nm_per_rad)
            if not same_stiffness(k, cmd.stiffness_nm_per_rad):
                raise RigProtocolError(f"set_stiffness: expected the rig to set "
                                       f"{cmd.stiffness_nm_per_rad} Nm/rad, it reports {k!r}")
            zero = self.zero.at(self.rig, cmd, zero_point)
            rec = self.rig.sweep(cmd)
            if getattr(self.rig, "answers_commands", True):
                check_returned(rec, cmd, self.safety)
            else:  # a non-strict replay answers another command by design
                check_recording(rec, self.safety)
        except SafetyAbort as e:
            self.stop_rig()
            return Aborted(self._abort_record(cmd, e))
        except RigError as e:
            self._log_failure(cmd, e)
            raise
        except KeyboardInterrupt:
            self._log_failure(cmd, None)
            raise
        return Performed(zero, rec)

    def stop_rig(self) -> None:
        """Ask the rig to stop and retract (best effort: the run is ending anyway)."""
        stop = getattr(self.rig, "stop", None)
        if callable(stop):
            try:
                stop()
            except Exception:  # noqa: BLE001, S110 - a dead rig cannot be stopped further
                pass

    def _abort_record(self, cmd: SweepCommand, e: SafetyAbort) -> dict:
        seq = cmd.sequence
        ref = None if e.recording is None else self.log.save_recording(
            seq, e.recording, suffix="_aborted")
        self.emit(f"sweep {seq + 1} ABORTED ({e.cause}): {e.detail}")
        return jsonable({"type": "abort", "sequence": seq, "cause": e.cause,
                         "detail": e.detail, "command": cmd.to_dict(), "recording": ref,
                         "time_unix_s": time.time()})

    def _log_failure(self, cmd: SweepCommand, e: RigError | None) -> None:
        cause = failure_cause(e)
        detail = "interrupted (KeyboardInterrupt)" if e is None else str(e)
        self.log.append({"type": "abort", "sequence": cmd.sequence, "cause": cause,
                         "detail": detail, "command": cmd.to_dict(), "recording": None,
                         "time_unix_s": time.time()})
        self.emit(f"sweep {cmd.sequence + 1} FAILED ({cause}): {detail}")
