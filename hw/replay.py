"""ReplayRig: a past session's run log as a rig, to re-run it deterministically.

Each ``sweep`` returns the logged recording of the same ``sequence`` (its SHA-256
verified) and ``find_zero`` the logged 0 mm height, so the same controller reproduces the
logged session exactly. With ``strict=True`` (default) a command that differs from the
logged one (direction, stiffness, start pose...) raises, naming the field: another policy
is checked against the session's decisions. With ``strict=False`` the logged sweep of that
sequence is returned anyway and the divergence is recorded in :attr:`divergences` (the
recording then answers a question the rig was not asked: use it only to compare
policies' decisions on the same data).
"""

from __future__ import annotations

import math
import os

from jaxpalp.recording import SweepRecording

from .errors import RigError
from .rig import RigStatus, SweepCommand
from .runlog import load_recording, read_log


class ReplayRig:
    """Replay the sweeps of a run log (implements :class:`hw.rig.Rig`).

    Args:
        log: a run log directory (:mod:`hw.runlog`).
        strict: raise on a command that differs from the logged one.

    Raises:
        FileNotFoundError, ValueError: no readable run log there.
    """

    kind = "replay"

    @property
    def answers_commands(self) -> bool:
        """Whether each recording answers its command (strict); the runner checks a
        recording against its command (:func:`hw.safety.check_returned`) only then."""
        return self.strict

    def __init__(self, log: str | os.PathLike, *, strict: bool = True):
        self.path = os.fspath(log)
        header, records, _ = read_log(log)
        self.header = header
        self.strict = bool(strict)
        self._sweeps = {r["sequence"]: r for r in records if r["type"] == "sweep"}
        self.divergences: list[dict] = []
        self._stiffness = math.nan
        self._zero = math.nan
        self._done = 0
        self._closed = False

    def describe(self) -> dict:
        return {"kind": self.kind, "log": self.path, "strict": self.strict,
                "sweeps": len(self._sweeps), "source_rig": self.header.get("rig")}

    def status(self) -> RigStatus:
        state = "closed" if self._closed else "idle"
        return RigStatus(state, not self._closed, self._stiffness, (math.nan, math.nan),
                         self._zero, self._done, None, f"{len(self._sweeps)} logged sweeps")

    def find_zero(self, x_mm: float, y_mm: float) -> float:
        # the logged height of the sweep that starts here (the next one to replay)
        for rec in self._sweeps.values():
            sx, sy = rec["command"]["start_mm"]
            if math.hypot(sx - x_mm, sy - y_mm) < 1e-6 and rec.get("zero_mm") is not None:
                self._zero = float(rec["zero_mm"])
                return self._zero
        self._zero = 0.0
        return self._zero

    def set_stiffness(self, stiffness_nm_per_rad: float) -> float:
        self._stiffness = float(stiffness_nm_per_rad)
        return self._stiffness

    def sweep(self, command: SweepCommand) -> SweepRecording:
        if self._closed:
            raise RigError("replay rig: closed")
        rec = self._sweeps.get(command.sequence)
        if rec is None:
            raise RigError(f"replay: the log holds no sweep {command.sequence} (it has "
                           f"{len(self._sweeps)}); the replayed session went further")
        logged = SweepCommand.from_dict(rec["command"])
        diffs = {k: (v, getattr(command, k)) for k, v in logged.to_dict().items()
                 if k != "sequence" and _differs(v, getattr(command, k))}
        if diffs:
            if self.strict:
                k, (want, got) = next(iter(diffs.items()))
                raise ValueError(f"command.{k}: expected {want!r} as logged for sweep "
                                 f"{command.sequence}, got {got!r}")
            self.divergences.append({"sequence": command.sequence, **{k: list(v) for k, v in
                                                                      diffs.items()}})
        self._done += 1
        return load_recording(self.path, rec["recording"])

    def stop(self) -> None:
        """Nothing moves in a replay: nothing to stop."""

    def close(self) -> None:
        self._closed = True


def _differs(a, b) -> bool:
    if isinstance(a, list | tuple):
        return any(_differs(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float | int) and not isinstance(a, bool):
        return abs(float(a) - float(b)) > 1e-9
    return a != b
