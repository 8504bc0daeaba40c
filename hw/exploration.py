"""Where each sweep goes: the session's exploration pattern (Algorithm 1, lines 1, 4-8).

Algorithm 1 decides *what* to sweep (direction and stiffness); this module decides
*where*, from the paper's protocol ("Sweeping directions", Fig. 2):

* Line 1: the probe is placed over the region to explore. Here the region is a line
  x = ``region_x_mm`` on the phantom, swept from y = ``region_y_mm``.
* Lateral sweeps (line 5) run along +y, ``lateral_length_mm`` (120) at 30 mm/s and 25 mm
  indentation, with the tactile module's centre on x = region_x + shift: the k-th lateral
  sweep of a session is shifted by 0, +s, -s, +2s, -2s, ... (s = ``lateral_shift_mm``, 5 mm
  as in the paper; ``n_shifts`` positions, 5 by default, i.e. the paper's 20 mm span),
  then the pattern repeats. The tip edge (the probe's reported point) sits
  ``tactile_offset_mm`` ahead (+x) of the tactile module's centre.
* Longitudinal sweeps (line 7) run along -x (tip trailing), 120 mm at 30 mm/s and 4 mm
  indentation, centred on the current estimate (x_n, y_n): from (x_n + L/2, y_n). A
  coordinate not yet localised falls back to the region (x = region_x, y = the middle of
  the lateral sweep).
"""

from __future__ import annotations

import dataclasses
import math

from jaxpalp.grid import ZERO_POINTS, ZERO_REDETECT_MM, check_direction
from jaxpalp.recording import SWEEP_DEFAULTS

from .rig import SweepCommand

#: Tactile module centre behind the tip edge (mm, along -x) of the VLM probe: 14 mm up
#: the palm at 32 degrees (jaxpalp.sim.probe.TAXEL_CENTRE_S_MM * cos 32 deg).
TACTILE_OFFSET_MM = 14.0 * math.cos(math.radians(32.0))


@dataclasses.dataclass(frozen=True)
class ExplorationPlan:
    """The session's sweep geometry (see the module docstring). Lengths in mm, mm/s.

    Attributes:
        region_x_mm: x of the region's centre line (mm).
        region_y_mm: y where lateral sweeps start (mm).
        lateral_shift_mm: x shift between successive lateral sweeps (mm).
        n_shifts: number of distinct lateral positions before the pattern repeats.
        tactile_offset_mm: tactile module centre behind the tip edge (mm).
        lateral_length_mm, lateral_speed_mm_per_s, lateral_indentation_mm: lateral sweep.
        longitudinal_length_mm, longitudinal_speed_mm_per_s, longitudinal_indentation_mm:
            longitudinal sweep.
        longitudinal_zero: where a longitudinal sweep's 0 mm indentation is found: "start"
            (at the sweep's start, the paper's) or "nodule" (at the line's middle, over the
            nodule estimate: halves the error its repeats share; docs/evaluation.md). The
            likelihoods must be calibrated the same way (``models.SHIPPED``).
    """

    region_x_mm: float = 20.0
    region_y_mm: float = 0.0
    lateral_shift_mm: float = 5.0
    n_shifts: int = 5
    tactile_offset_mm: float = TACTILE_OFFSET_MM
    lateral_length_mm: float = SWEEP_DEFAULTS["lateral"]["commanded_length_mm"]
    lateral_speed_mm_per_s: float = SWEEP_DEFAULTS["lateral"]["commanded_speed_mm_per_s"]
    lateral_indentation_mm: float = SWEEP_DEFAULTS["lateral"]["commanded_indentation_mm"]
    longitudinal_length_mm: float = SWEEP_DEFAULTS["longitudinal"]["commanded_length_mm"]
    longitudinal_speed_mm_per_s: float = SWEEP_DEFAULTS["longitudinal"][
        "commanded_speed_mm_per_s"]
    longitudinal_indentation_mm: float = SWEEP_DEFAULTS["longitudinal"][
        "commanded_indentation_mm"]
    longitudinal_zero: str = "start"

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "longitudinal_zero":
                if v not in ZERO_POINTS:
                    raise ValueError(f"ExplorationPlan.longitudinal_zero: expected one of "
                                     f"{tuple(ZERO_POINTS)}, got {v!r}")
                continue
            if f.name == "n_shifts":
                if not isinstance(v, int) or v < 1:
                    raise ValueError(f"ExplorationPlan.n_shifts: expected an int >= 1, got {v!r}")
                continue
            if not (isinstance(v, int | float) and math.isfinite(v)):
                raise ValueError(f"ExplorationPlan.{f.name}: expected a finite number, got {v!r}")
            if f.name.endswith(("length_mm", "speed_mm_per_s", "indentation_mm")) and v <= 0:
                raise ValueError(f"ExplorationPlan.{f.name}: expected > 0, got {v!r}")

    def lateral_shift(self, k: int) -> float:
        """Shift (mm) of the k-th lateral sweep: 0, +s, -s, +2s, -2s, ..."""
        j = k % self.n_shifts
        return self.lateral_shift_mm * ((j + 1) // 2) * (1 if j % 2 else -1)

    def command(self, sequence: int, direction: str, stiffness_nm_per_rad: float,
                n_lateral_done: int, estimate_xy_mm: tuple[float, float]) -> SweepCommand:
        """The command of sweep ``sequence``.

        Args:
            sequence: index of the sweep in the session.
            direction: "lateral" or "longitudinal" (Algorithm 1's choice).
            stiffness_nm_per_rad: the stiffness Algorithm 1 chose (Nm/rad).
            n_lateral_done: lateral sweeps already performed in the session.
            estimate_xy_mm: the current nodule position estimate (NaN where unknown).
        """
        if check_direction(direction, "direction") == "lateral":
            x = self.region_x_mm + self.lateral_shift(n_lateral_done) + self.tactile_offset_mm
            return SweepCommand(sequence, "lateral", stiffness_nm_per_rad, (x, self.region_y_mm),
                                self.lateral_length_mm, self.lateral_speed_mm_per_s,
                                self.lateral_indentation_mm)
        ex, ey = (float(v) for v in estimate_xy_mm)
        xn = ex if math.isfinite(ex) else self.region_x_mm
        yn = ey if math.isfinite(ey) else self.region_y_mm + 0.5 * self.lateral_length_mm
        return SweepCommand(sequence, "longitudinal", stiffness_nm_per_rad,
                            (xn + 0.5 * self.longitudinal_length_mm, yn),
                            self.longitudinal_length_mm, self.longitudinal_speed_mm_per_s,
                            self.longitudinal_indentation_mm)

    def zero_point(self, command: SweepCommand) -> tuple[float, float]:
        """Where ``command``'s 0 mm indentation is found (mm): its start, or with
        ``longitudinal_zero="nodule"`` a longitudinal line's middle."""
        if command.direction != "longitudinal":
            return tuple(command.start_mm)
        a = ZERO_POINTS[self.longitudinal_zero]
        (x0, y0), (x1, y1) = command.start_mm, command.end_mm
        return (x0 + a * (x1 - x0), y0 + a * (y1 - y0))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> ExplorationPlan:
        names = {f.name for f in dataclasses.fields(cls)}
        if not isinstance(d, dict) or set(d) - names:
            raise ValueError(f"plan: expected keys among {sorted(names)}, got {d!r}")
        return cls(**d)


#: The default plan (region centre line x = 20 mm, lateral sweeps from y = 0).
DEFAULT_PLAN = ExplorationPlan()


__all__ = ["DEFAULT_PLAN", "TACTILE_OFFSET_MM", "ZERO_REDETECT_MM", "ExplorationPlan",
           "ZeroHeight"]


class ZeroHeight:
    """The 0 mm indentation height of a session or campaign: found at a sweep's start and
    re-detected when a sweep starts more than :data:`ZERO_REDETECT_MM` from the last
    detection (the one rule of ``hw.runner`` and ``hw.calibrate``)."""

    def __init__(self):
        self.xy: tuple[float, float] | None = None
        self.mm: float | None = None

    def at(self, rig, command: SweepCommand, point=None) -> float:
        """The height (mm) for ``command``, asking ``rig.find_zero`` where needed, at
        ``point`` (x, y) in mm (default: the command's start; ``ExplorationPlan.zero_point``)."""
        x, y = command.start_mm if point is None else point
        if self.xy is None or math.hypot(x - self.xy[0], y - self.xy[1]) > ZERO_REDETECT_MM:
            self.mm = float(rig.find_zero(x, y))
            self.xy = (x, y)
        return self.mm

    def known(self, command: SweepCommand, height_mm: float, point=None) -> None:
        """Take a logged detection for ``command`` (at ``point``, default its start) as the
        last one (resume)."""
        self.xy = tuple(command.start_mm if point is None else point)
        self.mm = float(height_mm)
