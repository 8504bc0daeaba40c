"""Safety: the limits every sweep must respect, and the checks that enforce them.

:class:`SafetyLimits` is checked twice by the online runner: before a command is sent
(:func:`check_command`: stiffness range, workspace, indentation, speed) and on every
recording that comes back (:func:`check_returned`: the recording answers its command, and
:func:`check_recording`: the force limit, a NaN force sample counted as over it), in
addition to what the rig enforces itself (a :class:`hw.simrig.SimRig` aborts and retracts
the moment the force limit is exceeded, with :func:`force_exceedance` and the same
:func:`force_limit_detail`; the reference server ``hw.zmq.RigServer`` checks every command
and recording against its own limits combined with its client's). A violation raises
:class:`SafetyAbort` carrying its cause (one of :data:`ABORT_CAUSES`); a recording that
does not answer its command raises :class:`hw.errors.RigProtocolError`. All names are
also importable from :mod:`hw`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from typing import TYPE_CHECKING

import numpy as np

from jaxpalp.grid import PROBE_STIFFNESS_RANGE
from jaxpalp.recording import SweepRecording

from .errors import RigError, RigProtocolError, finite_number

if TYPE_CHECKING:
    from .rig import SweepCommand

#: Causes of a :class:`SafetyAbort`.
ABORT_CAUSES = ("force_limit", "workspace", "stiffness", "indentation", "speed", "watchdog",
                "stop")
#: How far (mm) a recording's position stream may stray from its commanded path (the
#: bounding box of start and end) and its indentation stream beyond the commanded
#: indentation before :func:`check_returned` refuses it.
POSITION_TOLERANCE_MM = 5.0
INDENTATION_TOLERANCE_MM = 1.0
#: Relative tolerance of the commanded metadata a recording repeats (stiffness, start,
#: length, speed, indentation).
METADATA_RTOL = 1e-6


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
            ``jaxpalp palpate --watchdog`` sets both), and by ``hw.zmq.RigServer`` with
            the session's limits, which also stops a sweep whose client has sent
            nothing for this long. An in-process rig returns or raises by itself.

    Two sets of limits combine with :meth:`stricter` (the rig's and its client's, in the
    ZeroMQ handshake); :meth:`check_within` refuses looser ones (a resumed session's).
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
        if not isinstance(d, dict):
            raise ValueError(f"safety: expected a JSON object of limits, got "
                             f"{type(d).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"safety: unknown keys {sorted(unknown)}; expected {sorted(names)}")
        out = {}
        for k, v in d.items():
            if isinstance(v, list):
                if len(v) != 2:
                    raise ValueError(f"SafetyLimits.{k}: expected (min, max), got {v!r}")
                v = tuple(v)
            if isinstance(v, bool) or not isinstance(v, int | float | tuple):
                raise ValueError(f"SafetyLimits.{k}: expected a number or (min, max), got "
                                 f"{v!r}")
            out[k] = v
        return cls(**out)

    def stricter(self, other: SafetyLimits) -> SafetyLimits:
        """The limits that respect both: the smaller maximum, the intersection of ranges.

        Raises:
            ValueError: two ranges that do not overlap (named).
        """
        out = {}
        for f in dataclasses.fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, tuple):
                lo, hi = max(a[0], b[0]), min(a[1], b[1])
                if not lo < hi:
                    raise ValueError(f"SafetyLimits.{f.name}: {list(a)} and {list(b)} do not "
                                     "overlap; expected limits with a common range")
                out[f.name] = (lo, hi)
            else:
                out[f.name] = min(a, b)
        return SafetyLimits(**out)

    def check_within(self, bound: SafetyLimits, what: str = "safety") -> None:
        """Refuse limits looser than ``bound`` in any field.

        Raises:
            ValueError: ``<what>.<field>: expected <= / within <bound's>, got <this>``.
        """
        for f in dataclasses.fields(self):
            a, b = getattr(self, f.name), getattr(bound, f.name)
            if isinstance(a, tuple):
                if a[0] < b[0] or a[1] > b[1]:
                    raise ValueError(f"{what}.{f.name}: expected within {list(b)}, got "
                                     f"{list(a)} (limits may be made stricter, never looser)")
            elif a > b:
                raise ValueError(f"{what}.{f.name}: expected <= {b}, got {a} (limits may be "
                                 "made stricter, never looser)")


#: The default limits.
DEFAULT_SAFETY = SafetyLimits()


def check_client_limits(watchdog_s, safety) -> None:
    """Raise a ValueError naming the argument unless ``watchdog_s`` is a finite number > 0
    (or None) and ``safety`` a :class:`SafetyLimits` (or None): the options every rig
    client takes (``hw.zmq.client``, ``hw.ros2.client``)."""
    if watchdog_s is not None and not (isinstance(watchdog_s, int | float)
                                       and math.isfinite(watchdog_s) and watchdog_s > 0):
        raise ValueError(f"watchdog_s: expected a finite number > 0 s or None, got "
                         f"{watchdog_s!r}")
    if safety is not None and not isinstance(safety, SafetyLimits):
        raise ValueError(f"safety: expected a SafetyLimits or None, got "
                         f"{type(safety).__name__}")


@contextlib.contextmanager
def stopping_the_rig(send_stop):
    """The rule of every rig client during a sweep (``hw.zmq.client``, ``hw.ros2.client``):
    on its watchdog, a reply timeout or Ctrl-C, ``send_stop(reason)`` tells the rig to stop
    before the error goes on (the rig's own abort needs no stop: it has stopped)."""
    from .errors import RigTimeout

    try:
        yield
    except SafetyAbort as e:
        if e.cause == "watchdog":
            send_stop(f"watchdog: {e.detail}")
        raise
    except RigTimeout:
        send_stop("reply timeout during the sweep")
        raise
    except KeyboardInterrupt:
        send_stop("interrupted (Ctrl-C)")
        raise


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
    """Index of the first force sample above the limit, or None. A missing (NaN) sample
    counts as over the limit: while the sensor does not answer nothing bounds the force."""
    f = np.asarray(recording.force, np.float64)
    over = np.flatnonzero(np.nan_to_num(f, nan=np.inf) > limits.max_force_n)
    return int(over[0]) if over.size else None


def force_limit_detail(recording: SweepRecording, limits: SafetyLimits, index: int) -> str:
    """The detail of a "force_limit" abort at force sample ``index``: limit, value, time."""
    v = float(recording.force[index])
    measured = (f"{v:.3f} N" if math.isfinite(v) else
                "no value (a NaN sample: the sensor dropped out, counted as over the limit)")
    return (f"force: expected <= {limits.max_force_n} N, measured {measured} at "
            f"t = {float(recording.force_time[index]):.4f} s")


def check_recording(recording: SweepRecording, limits: SafetyLimits) -> None:
    """Defence in depth on what came back: the force limit.

    Raises:
        SafetyAbort: cause "force_limit" if any force sample exceeds the limit.
    """
    i = force_exceedance(recording, limits)
    if i is not None:
        raise SafetyAbort("force_limit", force_limit_detail(recording, limits, i), recording)


def _close(a: float, b: float) -> bool:
    return abs(float(a) - float(b)) <= METADATA_RTOL * max(1.0, abs(float(b)))


def check_returned(recording, command: SweepCommand, limits: SafetyLimits) -> None:
    """Refuse a recording that does not answer its command (a rig that reports another
    sweep than the one it was asked for), then check its force (:func:`check_recording`).

    Checked: the type, the direction, the stiffness, the commanded metadata it repeats
    (start, length, speed, indentation), the position streams (within
    :data:`POSITION_TOLERANCE_MM` of the commanded path and inside the workspace), the
    indentation stream (at most :data:`INDENTATION_TOLERANCE_MM` beyond the commanded
    indentation and the limit).

    Raises:
        RigProtocolError: naming the field, what the command expected and what came back.
        SafetyAbort: cause "force_limit" (a NaN force sample counts as over the limit).
    """
    if not isinstance(recording, SweepRecording):
        raise RigProtocolError(f"recording: expected a SweepRecording, got "
                               f"{type(recording).__name__}")
    seq = command.sequence
    if recording.direction != command.direction:
        raise RigProtocolError(f"recording.direction of sweep {seq}: expected "
                               f"{command.direction!r} as commanded, got "
                               f"{recording.direction!r}")
    pairs = [("stiffness", recording.stiffness, command.stiffness_nm_per_rad),
             ("commanded_length_mm", recording.commanded_length_mm, command.length_mm),
             ("commanded_speed_mm_per_s", recording.commanded_speed_mm_per_s,
              command.speed_mm_per_s),
             ("commanded_indentation_mm", recording.commanded_indentation_mm,
              command.indentation_mm)]
    start = np.asarray(recording.commanded_start_mm, np.float64).reshape(-1)
    pairs += [(f"commanded_start_mm[{i}]", start[i], command.start_mm[i]) for i in range(2)]
    for name, got, want in pairs:
        if not _close(got, want):
            raise RigProtocolError(f"recording.{name} of sweep {seq}: expected {want} as "
                                   f"commanded, got {float(got)}")
    (x0, y0), (x1, y1) = command.start_mm, command.end_mm
    tol = POSITION_TOLERANCE_MM
    for axis, v, lo, hi, (wa, wb) in (
            ("x", recording.x, min(x0, x1), max(x0, x1), limits.x_range_mm),
            ("y", recording.y, min(y0, y1), max(y0, y1), limits.y_range_mm)):
        v = np.asarray(v, np.float64)
        v = v[np.isfinite(v)]
        a, b = max(lo - tol, wa - tol), min(hi + tol, wb + tol)
        if v.size and (v.min() < a or v.max() > b):
            raise RigProtocolError(f"recording.{axis} of sweep {seq}: expected within "
                                   f"[{a:.3f}, {b:.3f}] mm (the commanded path and the "
                                   f"workspace), got [{v.min():.3f}, {v.max():.3f}] mm")
    if recording.indentation is not None:
        d = np.asarray(recording.indentation, np.float64)
        d = d[np.isfinite(d)]
        cap = min(command.indentation_mm, limits.max_indentation_mm) + INDENTATION_TOLERANCE_MM
        if d.size and d.max() > cap:
            raise RigProtocolError(f"recording.indentation of sweep {seq}: expected <= "
                                   f"{cap:.3f} mm (commanded {command.indentation_mm} mm), "
                                   f"got {d.max():.3f} mm")
    check_recording(recording, limits)
