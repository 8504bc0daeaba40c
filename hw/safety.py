"""Safety: the limits every sweep must respect, and the checks that enforce them.

:class:`SafetyLimits` is checked twice by the online runner: before a command is sent
(:func:`check_command`: stiffness range, workspace, indentation, speed) and on every
recording that comes back (:func:`check_recording`: the force limit), in addition to what
the rig enforces itself (a :class:`hw.simrig.SimRig` and the reference server abort and
retract the moment the force limit is exceeded, with :func:`force_exceedance` and the same
:func:`force_limit_detail`). A violation raises :class:`SafetyAbort` carrying its cause
(one of :data:`ABORT_CAUSES`). All names are also importable from :mod:`hw.rig` and
:mod:`hw`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

import numpy as np

from jaxpalp.grid import PROBE_STIFFNESS_RANGE
from jaxpalp.recording import SweepRecording

from .errors import RigError, finite_number

if TYPE_CHECKING:
    from .rig import SweepCommand

#: Causes of a :class:`SafetyAbort`.
ABORT_CAUSES = ("force_limit", "workspace", "stiffness", "indentation", "speed", "watchdog")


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
            ``hw.zmq.ZmqRig`` from its own ``watchdog_s`` (pass it this value;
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
            object.__setattr__(self, name, finite_number(f"SafetyLimits.{name}",
                                                         getattr(self, name), positive=True))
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
        """Inverse of :meth:`to_dict` (validated; unknown keys raise)."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"safety: unknown keys {sorted(unknown)}; expected {sorted(names)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


#: The default limits.
DEFAULT_SAFETY = SafetyLimits()


def in_stiffness_range(stiffness_nm_per_rad: float, limits: SafetyLimits) -> bool:
    """Whether a joint stiffness (Nm/rad) lies in the limits' range (1e-9 tolerance)."""
    lo, hi = limits.stiffness_range_nm_per_rad
    k = float(stiffness_nm_per_rad)
    return math.isfinite(k) and lo - 1e-9 <= k <= hi + 1e-9


def stiffness_range_text(limits: SafetyLimits) -> str:
    """The expected stiffness range, as error messages state it."""
    lo, hi = limits.stiffness_range_nm_per_rad
    return f"stiffness_nm_per_rad: expected a value in [{lo}, {hi}] Nm/rad"


def check_command(command: SweepCommand, limits: SafetyLimits) -> None:
    """Refuse a command that would leave the limits (before anything moves).

    Raises:
        SafetyAbort: cause "stiffness", "workspace", "indentation" or "speed", with the
            limit and the commanded value.
    """
    k = command.stiffness_nm_per_rad
    if not in_stiffness_range(k, limits):
        raise SafetyAbort("stiffness", f"{stiffness_range_text(limits)}, commanded {k}")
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


def force_limit_detail(recording: SweepRecording, limits: SafetyLimits, index: int) -> str:
    """The detail of a "force_limit" abort at force sample ``index``: limit, value, time."""
    return (f"force: expected <= {limits.max_force_n} N, measured "
            f"{float(recording.force[index]):.3f} N at "
            f"t = {float(recording.force_time[index]):.4f} s")


def check_recording(recording: SweepRecording, limits: SafetyLimits) -> None:
    """Defence in depth on what came back: the force limit.

    Raises:
        SafetyAbort: cause "force_limit" if any force sample exceeds the limit.
    """
    i = force_exceedance(recording, limits)
    if i is not None:
        raise SafetyAbort("force_limit", force_limit_detail(recording, limits, i), recording)
