"""A survey sweep line: a direction, the fixed coordinate of its tip edge, where along
its axis it starts and how long it is (mm, stage frame)."""

from __future__ import annotations

import math
from typing import NamedTuple

from ..grid import check_direction


class Line(NamedTuple):
    """One survey sweep line (mm, stage frame).

    Attributes:
        direction: "lateral" (the tip edge at x = ``offset_mm``, moving along +y) or
            "longitudinal" (the tip edge at y = ``offset_mm``, moving along -x).
        offset_mm: the fixed coordinate of the tip edge (x lateral, y longitudinal).
        start_mm: where the sweep starts along its axis (y lateral, x longitudinal).
        length_mm: the sweep's length (mm).
    """

    direction: str
    offset_mm: float
    start_mm: float
    length_mm: float

    @property
    def sign(self) -> float:
        """+1 (lateral, along +y) or -1 (longitudinal, along -x, tip trailing)."""
        return 1.0 if self.direction == "lateral" else -1.0

    @property
    def start_xy(self) -> tuple[float, float]:
        """The commanded start (x, y) of the tip edge (mm)."""
        if self.direction == "lateral":
            return (float(self.offset_mm), float(self.start_mm))
        return (float(self.start_mm), float(self.offset_mm))

    @property
    def end_xy(self) -> tuple[float, float]:
        """Where the tip edge ends (x, y) (mm)."""
        s = float(self.start_mm) + self.sign * float(self.length_mm)
        if self.direction == "lateral":
            return (float(self.offset_mm), s)
        return (s, float(self.offset_mm))

    def check(self, where: str = "line") -> Line:
        """Return the line if valid, else raise ``ValueError`` naming the field."""
        check_direction(self.direction, f"{where}.direction")
        for name in ("offset_mm", "start_mm", "length_mm"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"{where}.{name}: expected a finite number (mm), got {v!r}")
        if self.length_mm <= 0:
            raise ValueError(f"{where}.length_mm: expected > 0 mm, got {self.length_mm!r}")
        return self
