"""The calibration plan as data: every sweep of a campaign, placed, ordered, countable and
timed before anything moves; its JSON file and schema.

A :class:`CalibrationPlan` holds its design's axes and its :class:`PlannedSweep` s in run
order (a sweep's ``sequence`` is its place in that order); :mod:`jaxpalp.lab.calibration_design`
makes one from a design and a phantom map. :meth:`CalibrationPlan.estimate_s` is the rig
time: each sweep's periods (approach, indentation, sweep, hold: ``jaxpalp.sim.protocol``)
plus a per-sweep overhead (moving to the start, zero detection, stiffness change).

The plan is independent of the rig (``hw.calibrate`` turns its sweeps into
``hw.rig.SweepCommand`` s); its JSON (schema ``jaxpalp.calibration_plan`` v1) is what
``--dry-run`` saves and what ``jaxpalp calibrate --plan`` runs (:func:`load_plan`), and its
SHA-256 fingerprint is what a run log is checked against on ``--resume``.
"""

from __future__ import annotations

import hashlib
import json
from typing import NamedTuple

from ..grid import ZERO_POINTS
from ..io import check_schema
from ..jsonio import read_json

PLAN_SCHEMA = "jaxpalp.calibration_plan"
PLAN_SCHEMA_VERSION = 1
#: Assumed rig time per sweep besides its own periods (s): moving to the start,
#: retracting, the 0 mm detection and the stiffness change. Measure your rig's.
DEFAULT_OVERHEAD_S = 8.0


class PlannedSweep(NamedTuple):
    """One sweep of a plan.

    Attributes:
        sequence: its place in the plan's order (0-based); the rig command's sequence.
        direction: "lateral" or "longitudinal".
        stiffness: joint stiffness (Nm/rad).
        condition: "d2", "d4", "d6", "d8" or "none".
        trial: index along the campaign's trial axis (site x repeats + repeat).
        site, repeat: the sweep line (per condition and direction) and the repeat on it.
        target: the map label of the nodule or empty site swept.
        start_mm: commanded start (x, y) (mm).
        length_mm, speed_mm_per_s, indentation_mm: the sweep.
    """

    sequence: int
    direction: str
    stiffness: float
    condition: str
    trial: int
    site: int
    repeat: int
    target: str
    start_mm: tuple[float, float]
    length_mm: float
    speed_mm_per_s: float
    indentation_mm: float

    def command_dict(self) -> dict:
        """The fields of ``hw.rig.SweepCommand`` (``SweepCommand.from_dict`` takes it)."""
        return {"sequence": self.sequence, "direction": self.direction,
                "stiffness_nm_per_rad": self.stiffness, "start_mm": list(self.start_mm),
                "length_mm": self.length_mm, "speed_mm_per_s": self.speed_mm_per_s,
                "indentation_mm": self.indentation_mm}

    def cell(self) -> tuple[str, float, str, int]:
        """(direction, stiffness, condition, trial): its cell of the campaign."""
        return (self.direction, self.stiffness, self.condition, self.trial)


class CalibrationPlan(NamedTuple):
    """A calibration protocol placed on a phantom (build it with :func:`make_plan`).

    Attributes:
        design: "paper", "few-shot:N" or "sites:S,R".
        seed, block_by_stiffness: the order's randomisation.
        stiffnesses, conditions, directions: the campaign's axes.
        n_trials: length of the campaign's trial axis.
        phantom: the map's name.
        sweeps: the sweeps, in order (``sweeps[i].sequence == i``).
        longitudinal_zero: where the plan's longitudinal sweeps find their zero
            (``jaxpalp.grid.ZERO_POINTS``), where it is the plan's to say: a plan made for
            a model (``jaxpalp transfer --plan``: the model's zero) or saved by ``calibrate
            --dry-run --save-plan`` (the zero it would run); None: the runner's choice.
            Not part of :meth:`fingerprint` (a run log records the zero it ran).
    """

    design: str
    seed: int
    block_by_stiffness: bool
    stiffnesses: tuple[float, ...]
    conditions: tuple[str, ...]
    directions: tuple[str, ...]
    n_trials: int
    phantom: str
    sweeps: tuple[PlannedSweep, ...]
    longitudinal_zero: str | None = None

    def __len__(self) -> int:
        return len(self.sweeps)

    def with_zero(self, longitudinal_zero: str | None) -> CalibrationPlan:
        """The same plan with ``longitudinal_zero`` (``_replace`` counts the fields with
        ``len``, which is the sweeps' here)."""
        if longitudinal_zero is not None and longitudinal_zero not in ZERO_POINTS:
            raise ValueError(f"longitudinal_zero: expected one of {tuple(ZERO_POINTS)} or "
                             f"None, got {longitudinal_zero!r}")
        return CalibrationPlan(*(getattr(self, f) for f in self._fields[:-1]),
                               longitudinal_zero)

    def to_dict(self) -> dict:
        """The plan's JSON document (schema header first)."""
        return {"schema": PLAN_SCHEMA, "schema_version": PLAN_SCHEMA_VERSION,
                "design": self.design, "seed": self.seed,
                "block_by_stiffness": self.block_by_stiffness,
                "stiffnesses": list(self.stiffnesses), "conditions": list(self.conditions),
                "directions": list(self.directions), "n_trials": self.n_trials,
                "phantom": self.phantom,
                **({} if self.longitudinal_zero is None
                   else {"longitudinal_zero": self.longitudinal_zero}),
                "sweeps": [{**s._asdict(), "start_mm": list(s.start_mm)} for s in self.sweeps]}

    def fingerprint(self) -> str:
        """SHA-256 of the plan's canonical JSON without its zero: equal exactly for the
        same sweeps."""
        doc = self.to_dict()
        doc.pop("longitudinal_zero", None)
        text = json.dumps(doc, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    def save(self, path) -> None:
        """Write the plan as JSON."""
        with open(path, "w") as fh:
            json.dump(self.to_dict(), fh, indent=None, separators=(",", ":"))
            fh.write("\n")

    def counts(self) -> dict[str, int]:
        """Sweeps per direction."""
        return {d: sum(s.direction == d for s in self.sweeps) for d in self.directions}

    def sweep_s(self, i: int, overhead_s: float = DEFAULT_OVERHEAD_S) -> float:
        """Estimated rig time (s) of sweep ``i``."""
        return sweep_duration_s(self.sweeps[i]) + overhead_s

    def estimate_s(self, overhead_s: float = DEFAULT_OVERHEAD_S, start: int = 0) -> float:
        """Estimated rig time (s) of the sweeps from ``start`` on."""
        return sum(sweep_duration_s(s) + overhead_s for s in self.sweeps[start:])

    def describe(self, overhead_s: float = DEFAULT_OVERHEAD_S) -> str:
        """A few lines for a person: design, axes, counts and the rig-time estimate."""
        c = self.counts()
        t = self.estimate_s(overhead_s)
        ks = ", ".join(f"{k:g}" for k in self.stiffnesses)
        lines = [
            f"plan {self.design} on phantom {self.phantom!r}: {len(self)} sweeps ("
            + ", ".join(f"{n} {d}" for d, n in c.items()) + ")",
            f"  stiffnesses (Nm/rad): {ks}",
            f"  conditions: {', '.join(self.conditions)}; trials per cell: up to "
            f"{self.n_trials}",
            f"  order: seed {self.seed}"
            + (", blocked by stiffness" if self.block_by_stiffness else ", fully random"),
            f"  estimated rig time: {format_duration(t)} ({overhead_s:g} s overhead per "
            "sweep assumed)",
        ]
        if self.longitudinal_zero is not None:
            lines.insert(-1, "  longitudinal zero: "
                         + ("at the sweep's start" if self.longitudinal_zero == "start"
                            else "over the target (the line's middle)"))
        return "\n".join(lines)


def format_duration(seconds: float) -> str:
    """``1 h 02 min`` / ``3 min 20 s``."""
    s = int(round(seconds))
    h, m = divmod(s // 60, 60)
    if h:
        return f"{h} h {m:02d} min"
    return f"{m} min {s % 60:02d} s"


def sweep_duration_s(sweep: PlannedSweep) -> float:
    """The periods of one sweep (s): approach P1, indentation P2 and hold P4 of the
    direction's protocol (``jaxpalp.sim.protocol``) and the sweep P3 at its length and
    speed."""
    from ..sim.protocol import default_protocol

    p = default_protocol(sweep.direction)
    return p.approach_s + p.indent_s + p.hold_s + sweep.length_mm / sweep.speed_mm_per_s
_SWEEP_FIELDS = {"sequence": int, "direction": str, "stiffness": float, "condition": str,
                 "trial": int, "site": int, "repeat": int, "target": str,
                 "start_mm": tuple, "length_mm": float, "speed_mm_per_s": float,
                 "indentation_mm": float}


def plan_from_dict(doc: dict, where: str = "plan") -> CalibrationPlan:
    """The plan of a JSON document written by :meth:`CalibrationPlan.to_dict` (the same
    fingerprint).

    Raises:
        ValueError: another schema or version, a missing or malformed field, sweeps out
            of order or off the plan's axes (named).
    """
    check_schema(doc, PLAN_SCHEMA, PLAN_SCHEMA_VERSION, where, sep=".")
    try:
        head = (str(doc["design"]), int(doc["seed"]), bool(doc["block_by_stiffness"]),
                tuple(float(v) for v in doc["stiffnesses"]),
                tuple(str(v) for v in doc["conditions"]),
                tuple(str(v) for v in doc["directions"]), int(doc["n_trials"]),
                str(doc["phantom"]))
        raw = list(doc["sweeps"])
        zero = doc.get("longitudinal_zero")
    except KeyError as e:
        raise ValueError(f"{where}: missing field {e}") from None
    except (TypeError, ValueError) as e:
        raise ValueError(f"{where}: malformed header field ({e})") from None
    _, _, _, ks, conds, dirs, n_trials, _ = head
    sweeps = []
    for i, sw in enumerate(raw):
        w = f"{where}.sweeps[{i}]"
        if not isinstance(sw, dict) or set(sw) != set(_SWEEP_FIELDS):
            got = sorted(sw) if isinstance(sw, dict) else type(sw).__name__
            raise ValueError(f"{w}: expected the fields {sorted(_SWEEP_FIELDS)}, got {got}")
        try:
            vals = {k: (tuple(float(v) for v in sw[k]) if t is tuple else t(sw[k]))
                    for k, t in _SWEEP_FIELDS.items()}
        except (TypeError, ValueError):
            raise ValueError(f"{w}: a malformed field") from None
        s = PlannedSweep(**vals)
        if s.sequence != i:
            raise ValueError(f"{w}.sequence: expected {i} (sweeps in order), got "
                             f"{s.sequence}")
        if s.direction not in dirs or s.condition not in conds or s.stiffness not in ks \
                or not 0 <= s.trial < n_trials or len(s.start_mm) != 2:
            raise ValueError(f"{w}: ({s.direction}, {s.condition}, {s.stiffness:g}, trial "
                             f"{s.trial}) is off the plan's axes {dirs} x {conds} x {ks} x "
                             f"{n_trials} trials")
        sweeps.append(s)
    if not sweeps:
        raise ValueError(f"{where}.sweeps: expected at least one sweep")
    try:
        return CalibrationPlan(*head, tuple(sweeps)).with_zero(zero)
    except ValueError as e:  # the zero's check, named at its place in the document
        raise ValueError(f"{where}.{e}") from None


def load_plan(path) -> CalibrationPlan:
    """Read a plan saved by :meth:`CalibrationPlan.save` (``calibrate --save-plan``,
    ``transfer --plan-out``)."""
    return plan_from_dict(read_json(path), str(path))
