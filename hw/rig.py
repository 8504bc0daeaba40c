"""The rig boundary: the :class:`Rig` protocol, sweep commands, rig status and safety.

A rig is anything that can carry out the paper's sweeps ("Sweeping directions", Fig. 2):
find the 0 mm indentation at a pose (the paper's autonomous contact detection: indent
without sweeping until the F/T sensor sees contact), set the VLM joint stiffness (Nm/rad),
perform one sweep and return its :class:`jaxpalp.recording.SweepRecording`. Three
implementations ship: :class:`hw.simrig.SimRig` (the simulator), :class:`hw.replay.ReplayRig`
(a past run log) and :class:`hw.zmq_client.ZmqRig` (a rig's acquisition program over
ZeroMQ). The online runner (:func:`hw.runner.run_session`) only talks to this protocol.

Conventions (world frame of the XY stage, mm): a lateral sweep moves the probe's reported
point (the undeflected tip edge) from ``start_mm`` along +y; a longitudinal sweep moves it
along -x (tip trailing, as in the paper's Fig. 2D and :mod:`jaxpalp.sim`). Indentation is
measured from the 0 mm (contact) height, positive down.

Safety (:class:`SafetyLimits`) is checked twice: before a command is sent
(:func:`check_command`: stiffness range, workspace, indentation, speed) and on every
recording that comes back (:func:`check_recording`: the force limit), in addition to what
the rig enforces itself (a SimRig and the reference server abort and retract the moment the
force limit is exceeded). A violation raises :class:`SafetyAbort` carrying its cause.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

from jaxpalp.grid import PROBE_STIFFNESS_RANGE
from jaxpalp.recording import DIRECTIONS, SweepRecording

#: Causes of a :class:`SafetyAbort`.
ABORT_CAUSES = ("force_limit", "workspace", "stiffness", "indentation", "speed", "watchdog")


class RigError(RuntimeError):
    """A rig failed (base class of the rig errors)."""


class RigTimeout(RigError):
    """The rig stopped answering (watchdog / reply timeout)."""


class RigProtocolError(RigError):
    """The rig answered something that is not the protocol (garbage, wrong schema)."""


class SafetyAbort(RigError):
    """A sweep was refused or aborted (and the probe retracted) for a safety cause.

    Attributes:
        cause: one of :data:`ABORT_CAUSES`.
        detail: a readable explanation naming the limit and the measured value.
        recording: the partial recording up to the abort, when one exists.
    """

    def __init__(self, cause: str, detail: str, recording: SweepRecording | None = None):
        if cause not in ABORT_CAUSES:
            raise ValueError(f"cause: expected one of {ABORT_CAUSES}, got {cause!r}")
        super().__init__(f"{cause}: {detail}")
        self.cause = cause
        self.detail = detail
        self.recording = recording


def _finite(name: str, value, *, positive: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a finite number, got {value!r}") from None
    if not math.isfinite(v) or (positive and v <= 0):
        raise ValueError(
            f"{name}: expected a finite number{' > 0' if positive else ''}, got {value!r}"
        )
    return v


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
        if not isinstance(self.sequence, int | np.integer) or int(self.sequence) < 0:
            raise ValueError(f"sequence: expected an int >= 0, got {self.sequence!r}")
        if self.direction not in DIRECTIONS:
            raise ValueError(f"direction: expected one of {DIRECTIONS}, got {self.direction!r}")
        start = tuple(float(v) for v in np.asarray(self.start_mm, np.float64).reshape(-1))
        if len(start) != 2 or not all(math.isfinite(v) for v in start):
            raise ValueError(f"start_mm: expected 2 finite numbers (x, y) in mm, got "
                             f"{self.start_mm!r}")
        object.__setattr__(self, "sequence", int(self.sequence))
        object.__setattr__(self, "start_mm", start)
        object.__setattr__(self, "stiffness_nm_per_rad",
                           _finite("stiffness_nm_per_rad", self.stiffness_nm_per_rad))
        for name in ("length_mm", "speed_mm_per_s", "indentation_mm"):
            object.__setattr__(self, name, _finite(name, getattr(self, name), positive=True))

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


@dataclasses.dataclass(frozen=True)
class SafetyLimits:
    """Limits every sweep must respect (validated on construction).

    The defaults are safe for the paper's Ecoflex 00-10 phantom and the simulated rig: the
    force limit is about twice the largest normal force of a 25 mm lateral indentation
    at the stiffest joint over a 2 mm nodule (7.3 N in :mod:`jaxpalp.sim`), well inside
    the ATI Nano25's +-500 N z range; the workspace is the simulated stage's travel.

    Attributes:
        max_force_n: abort the sweep and retract above this normal force (N).
        x_range_mm, y_range_mm: (min, max) workspace of the reported point (mm); every
            commanded pose of a sweep must lie inside.
        max_indentation_mm: largest commanded indentation (mm).
        max_speed_mm_per_s: largest commanded sweep speed (mm/s).
        stiffness_range_nm_per_rad: the probe's stiffness range (Nm/rad).
        watchdog_s: a sweep must end within the duration the rig announced for it plus
            this (s), whether or not it keeps sending heartbeats; enforced by
            ``hw.zmq_client.ZmqRig`` from its own ``watchdog_s`` (pass it this value;
            ``jaxpalp palpate --watchdog`` sets both), since the rig protocol's ``sweep``
            takes only the command. An in-process rig returns or raises by itself.
    """

    max_force_n: float = 15.0
    x_range_mm: tuple[float, float] = (-150.0, 200.0)
    y_range_mm: tuple[float, float] = (-50.0, 200.0)
    max_indentation_mm: float = 30.0
    max_speed_mm_per_s: float = 100.0
    stiffness_range_nm_per_rad: tuple[float, float] = PROBE_STIFFNESS_RANGE
    watchdog_s: float = 10.0

    def __post_init__(self):
        for name in ("max_force_n", "max_indentation_mm", "max_speed_mm_per_s", "watchdog_s"):
            object.__setattr__(self, name, _finite(f"SafetyLimits.{name}", getattr(self, name),
                                                   positive=True))
        for name in ("x_range_mm", "y_range_mm", "stiffness_range_nm_per_rad"):
            lo, hi = (float(v) for v in getattr(self, name))
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"SafetyLimits.{name}: expected finite (min, max) with "
                                 f"min < max, got {getattr(self, name)!r}")
            object.__setattr__(self, name, (lo, hi))

    def to_dict(self) -> dict:
        """A JSON-able dict (run-log header, rig description)."""
        return {k: list(v) if isinstance(v, tuple) else v
                for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> SafetyLimits:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"safety: unknown keys {sorted(unknown)}; expected {sorted(names)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


#: The default limits.
DEFAULT_SAFETY = SafetyLimits()


def check_command(command: SweepCommand, limits: SafetyLimits) -> None:
    """Refuse a command that would leave the limits (before anything moves).

    Raises:
        SafetyAbort: cause "stiffness", "workspace", "indentation" or "speed", with the
            limit and the commanded value.
    """
    lo, hi = limits.stiffness_range_nm_per_rad
    k = command.stiffness_nm_per_rad
    if not lo - 1e-9 <= k <= hi + 1e-9:
        raise SafetyAbort("stiffness", f"stiffness_nm_per_rad: expected a value in "
                                       f"[{lo}, {hi}] Nm/rad, commanded {k}")
    for label, (x, y) in (("start", command.start_mm), ("end", command.end_mm)):
        for axis, v, (a, b) in (("x", x, limits.x_range_mm), ("y", y, limits.y_range_mm)):
            if not a <= v <= b:
                raise SafetyAbort("workspace", f"{label} {axis}: expected within [{a}, {b}] "
                                               f"mm, commanded {v:.3f} mm")
    if command.indentation_mm > limits.max_indentation_mm:
        raise SafetyAbort("indentation", f"indentation_mm: expected <= "
                                         f"{limits.max_indentation_mm} mm, commanded "
                                         f"{command.indentation_mm}")
    if command.speed_mm_per_s > limits.max_speed_mm_per_s:
        raise SafetyAbort("speed", f"speed_mm_per_s: expected <= {limits.max_speed_mm_per_s} "
                                   f"mm/s, commanded {command.speed_mm_per_s}")


def force_exceedance(recording: SweepRecording, limits: SafetyLimits) -> int | None:
    """Index of the first force sample above the limit, or None."""
    f = np.asarray(recording.force, np.float64)
    over = np.flatnonzero(np.nan_to_num(f, nan=-np.inf) > limits.max_force_n)
    return int(over[0]) if over.size else None


def check_recording(recording: SweepRecording, limits: SafetyLimits) -> None:
    """Defence in depth on what came back: the force limit and the commanded stiffness.

    Raises:
        SafetyAbort: cause "force_limit" if any force sample exceeds the limit.
    """
    i = force_exceedance(recording, limits)
    if i is not None:
        raise SafetyAbort("force_limit", f"force: expected <= {limits.max_force_n} N, "
                                         f"measured {float(recording.force[i]):.3f} N at "
                                         f"t = {float(recording.force_time[i]):.4f} s",
                          recording)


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

    def close(self) -> None:
        """Release the rig (idempotent)."""
        ...
