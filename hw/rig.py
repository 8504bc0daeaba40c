"""The rig boundary: the :class:`Rig` protocol, sweep commands and rig status.

A rig is anything that can carry out the paper's sweeps ("Sweeping directions", Fig. 2):
find the 0 mm indentation at a pose (the paper's autonomous contact detection: indent
without sweeping until the F/T sensor sees contact), set the VLM joint stiffness (Nm/rad),
perform one sweep and return its :class:`jaxpalp.recording.SweepRecording`. Three
implementations ship: :class:`hw.simrig.SimRig` (the simulator), :class:`hw.replay.ReplayRig`
(a past run log) and :class:`hw.zmq.ZmqRig` (a rig's acquisition program over ZeroMQ).
The online runner (:func:`hw.runner.run_session`) only talks to this protocol.

Conventions (world frame of the XY stage, mm): a lateral sweep moves the probe's reported
point (the undeflected tip edge) from ``start_mm`` along +y; a longitudinal sweep moves it
along -x (tip trailing, as in the paper's Fig. 2D and :mod:`jaxpalp.sim`). Indentation is
measured from the 0 mm (contact) height, positive down.

The error types live in :mod:`hw.errors` and the safety limits and checks in
:mod:`hw.safety`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

from jaxpalp.grid import check_direction
from jaxpalp.recording import SweepRecording

from .errors import finite_number

__all__ = ["Rig", "RigStatus", "SweepCommand"]


#: The largest sweep sequence number (a run log names its files with it).
MAX_SEQUENCE = 10**9 - 1


@dataclasses.dataclass(frozen=True)
class SweepCommand:
    """One commanded sweep (validated on construction).

    Attributes:
        sequence: index of the sweep in its session (0-based); rigs key their
            acknowledgements (and a SimRig its random stream) on it.
        direction: "lateral" (along +y) or "longitudinal" (along -x).
        stiffness_nm_per_rad: VLM joint stiffness (Nm/rad).
        start_mm: start (x, y) of the probe's reported point (mm).
        length_mm: sweep length (mm), 120 in the paper.
        speed_mm_per_s: sweep speed (mm/s), 30 in the paper.
        indentation_mm: indentation below the 0 mm contact height (mm): 25 lateral,
            4 longitudinal in the paper.
    """

    sequence: int
    direction: str
    stiffness_nm_per_rad: float
    start_mm: tuple[float, float]
    length_mm: float
    speed_mm_per_s: float
    indentation_mm: float

    def __post_init__(self):
        if (isinstance(self.sequence, bool | np.bool_)
                or not isinstance(self.sequence, int | np.integer)
                or not 0 <= int(self.sequence) <= MAX_SEQUENCE):
            raise ValueError(f"sequence: expected an int in [0, {MAX_SEQUENCE}], got "
                             f"{self.sequence!r}")
        if not isinstance(self.direction, str):
            raise ValueError(f"direction: expected a string, got {self.direction!r}")
        check_direction(self.direction, "direction")
        try:
            raw = np.asarray(self.start_mm, object)
            start = tuple(float(v) for v in raw.reshape(-1)
                          if not isinstance(v, bool | np.bool_ | str | bytes))
        except (TypeError, ValueError):
            start = ()
        if len(start) != 2 or raw.shape != (2,) or not all(math.isfinite(v) for v in start):
            raise ValueError(f"start_mm: expected 2 finite numbers (x, y) in mm, got "
                             f"{self.start_mm!r}")
        object.__setattr__(self, "sequence", int(self.sequence))
        object.__setattr__(self, "start_mm", start)
        object.__setattr__(self, "stiffness_nm_per_rad",
                           finite_number("stiffness_nm_per_rad", self.stiffness_nm_per_rad))
        for name in ("length_mm", "speed_mm_per_s", "indentation_mm"):
            object.__setattr__(self, name, finite_number(name, getattr(self, name),
                                                         positive=True))

    @property
    def end_mm(self) -> tuple[float, float]:
        """Commanded end (x, y) of the reported point (mm)."""
        x, y = self.start_mm
        if self.direction == "lateral":
            return (x, y + self.length_mm)
        return (x - self.length_mm, y)

    @property
    def duration_s(self) -> float:
        """Duration of the sweeping period alone (s)."""
        return self.length_mm / self.speed_mm_per_s

    def to_dict(self) -> dict:
        """A JSON-able dict (the wire and run-log form)."""
        d = dataclasses.asdict(self)
        d["start_mm"] = list(self.start_mm)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> SweepCommand:
        """Inverse of :meth:`to_dict` (validated; unknown or missing keys raise)."""
        if not isinstance(d, dict):
            raise ValueError(f"command: expected a JSON object, got {type(d).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        missing, unknown = names - set(d), set(d) - names
        if missing or unknown:
            raise ValueError(f"command: expected keys {sorted(names)}, missing "
                             f"{sorted(missing)}, unknown {sorted(unknown)}")
        return cls(**d)


class RigStatus(NamedTuple):
    """A rig's state and health.

    Attributes:
        state: "idle", "sweeping", "aborted" (last sweep aborted, probe retracted),
            "fault" or "closed".
        healthy: whether the rig accepts commands.
        stiffness_nm_per_rad: the joint stiffness set (Nm/rad), NaN before any.
        position_mm: last (x, y) of the reported point (mm).
        zero_mm: height (mm) of the last detected 0 mm indentation, NaN before any.
        sweeps: sweeps performed.
        last_abort: the cause of the last abort, or None.
        detail: free text (e.g. the reason of a fault).
    """

    state: str
    healthy: bool
    stiffness_nm_per_rad: float
    position_mm: tuple[float, float]
    zero_mm: float
    sweeps: int
    last_abort: str | None
    detail: str = ""

    def to_dict(self) -> dict:
        d = self._asdict()
        d["position_mm"] = list(self.position_mm)
        return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict) -> RigStatus:
        names = set(cls._fields)
        if not isinstance(d, dict) or not {"state", "healthy"} <= set(d) or set(d) - names:
            raise ValueError(f"status: expected keys {sorted(names)}, got {d!r}")
        nan = float("nan")
        return cls(
            state=str(d["state"]), healthy=bool(d["healthy"]),
            stiffness_nm_per_rad=nan if d.get("stiffness_nm_per_rad") is None
            else float(d["stiffness_nm_per_rad"]),
            position_mm=tuple(float(v) for v in d.get("position_mm", (nan, nan))),
            zero_mm=nan if d.get("zero_mm") is None else float(d["zero_mm"]),
            sweeps=int(d.get("sweeps", 0)), last_abort=d.get("last_abort"),
            detail=str(d.get("detail", "")),
        )


@runtime_checkable
class Rig(Protocol):
    """What the online runner needs from a rig (simulated, replayed or real)."""

    def describe(self) -> dict:
        """A JSON-able description (kind, version, configuration) for the run log."""
        ...

    def find_zero(self, x_mm: float, y_mm: float) -> float:
        """Detect the 0 mm indentation at (x, y) (mm): returns its height (mm)."""
        ...

    def set_stiffness(self, stiffness_nm_per_rad: float) -> float:
        """Set the VLM joint stiffness (Nm/rad, within the probe's range); returns it."""
        ...

    def sweep(self, command: SweepCommand) -> SweepRecording:
        """Perform one sweep (at the stiffness set) and return its recording.

        Raises:
            SafetyAbort: the sweep was aborted and the probe retracted.
            RigTimeout, RigProtocolError, RigError: the rig failed.
        """
        ...

    def status(self) -> RigStatus:
        """State and health."""
        ...

    def stop(self) -> None:
        """Abort the running sweep and retract the probe to a safe height (the runner and
        the ZeroMQ link call it on a watchdog, a timeout, a force abort and Ctrl-C; a rig
        with nothing running only retracts). Safe to call at any time, more than once."""
        ...

    def close(self) -> None:
        """Release the rig (idempotent)."""
        ...
