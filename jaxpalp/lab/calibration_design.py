"""Calibration designs turned into sweeps: every sweep of a campaign placed on a phantom
map, in a seeded random order (a :class:`jaxpalp.lab.calibration_plan.CalibrationPlan`).

Designs (``design`` strings, as ``jaxpalp calibrate --protocol`` takes them):

* ``"paper"``: the paper's calibration ("Sweeping directions"): per stiffness and
  condition, lateral sweeps at 5 shifts of 5 mm along x x 5 repeats, longitudinal sweeps
  25 repeats over the nodule: 15 x 5 x 25 x 2 = 3,750 sweeps with the paper's levels.
* ``"few-shot:N"``: N sweeps for a transfer to a new tissue, split between the
  directions, the stiffness levels stratified over the whole range and the conditions
  cycled (one sweep per visited cell, repeats where N exceeds the cells). A condition's
  lateral sweeps cycle over the paper's shifts (:data:`FEW_SHOT_LATERAL_SHIFTS` of
  ``LATERAL_SHIFT_STEP_MM``, each condition from its own): the lateral prominence depends
  on where the nodule lies under the palm, and palpation meets it anywhere there, so a
  transfer from sweeps at one shift would learn a biased, too narrow lateral likelihood.
  Its longitudinal sweeps of one condition share one line.
* ``"sites:S,R"``: S sweep lines per condition and direction, R repeats on each: what
  lets a model separate the error shared by repeated sweeps of one site from the
  sweep-to-sweep error (trial = site x R + repeat).
* ``"offsets[:T[,E]]"``: the survey's offset protocol (:mod:`jaxpalp.lab.offset_protocol`):
  lines at every E-th of the protocol's offsets from each nodule condition's nodules, T
  trials each (default 8, E = 1), and 2T over the empty sites, per direction and
  stiffness; its sweeps are ``jaxpalp.sim.offset_campaign.OFFSET_SWEEP_MM`` long.
* explicit cells (:func:`plan_from_cells`): a list of (direction, condition, stiffness),
  one sweep each, placed as the few-shot design places its sweeps (lateral ones cycling
  over the shifts, longitudinal ones on one line per condition, a repeated cell the next
  trial); what a chosen design, such as
  the active few-shot plan of ``fitting.transfer.active_plan``, becomes. Its ``design``
  is a label (default ``"cells:N"``).

A condition's targets are the map's nodules of its depth ("d2" .. "d8") or its empty
sites ("none"); its sites cycle over the targets. A site's line is the map's
``sweep_lines`` over that target in that direction, in file order, where the map lists
them; otherwise a lateral site j sits ``LATERAL_SHIFT_STEP_MM`` x j along x from the
nodule (the paper's shifts: the nodule 0-20 mm behind the tip edge; a few-shot or cells
plan's lateral site cycles over the listed lines, and a shift that would leave the
phantom falls back to the largest that fits) and a longitudinal one crosses it at a y
offset spread over ``LONGITUDINAL_SITE_SPREAD_MM``. Sweeps are
centred on their line's point: lateral ones start half a length before it along y,
longitudinal ones half a length before it along their -x direction.

The order is a permutation drawn from ``seed`` (blocked by stiffness if asked: the
levels in random order, each level's sweeps shuffled within its block), so that a slow
drift of the phantom over hours does not line up with stiffness or depth; a sweep's
``sequence`` is its place in that order.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence

import numpy as np

from ..grid import DIRECTIONS, PAPER_STIFFNESSES, PROBE_STIFFNESS_RANGE, check_direction
from ..sim.campaign_io import CONDITION_DEPTHS_MM, CONDITIONS
from .calibration_plan import CalibrationPlan, PlannedSweep
from .phantom_map import PhantomMap

#: The paper's lateral shift between sites (mm) and its (sites, repeats) per direction.
LATERAL_SHIFT_STEP_MM = 5.0
PAPER_SITES = {"lateral": (5, 5), "longitudinal": (1, 25)}
#: Longitudinal sites of one nodule cross it at y offsets spread over this (mm).
LONGITUDINAL_SITE_SPREAD_MM = 6.0
#: Lateral sites per nodule at most: a shift beyond 30 mm leaves the nodule off the palm.
MAX_LATERAL_SITES_PER_TARGET = 7
#: Lateral shifts a few-shot (or explicit cells) plan cycles a condition's sweeps over.
FEW_SHOT_LATERAL_SHIFTS = PAPER_SITES["lateral"][0]
#: The designs whose sweeps are placed one by one (a condition's lateral ones cycling
#: over the shifts).
_SPARSE = ("few-shot", "cells")
#: The paper's sweep: length (mm), speed (mm/s), indentation (mm) per direction.
SWEEP_LENGTH_MM = 120.0
SWEEP_SPEED_MM_S = 30.0
INDENTATION_MM = {"lateral": 25.0, "longitudinal": 4.0}


def parse_design(design: str) -> tuple[str, tuple[int, ...]]:
    """("paper", ()), ("few-shot", (N,)), ("sites", (S, R)) or ("offsets", (T, E)) from a
    design string.

    Raises:
        ValueError: naming ``protocol``, for anything else.
    """
    if design == "paper":
        return "paper", ()
    m = re.fullmatch(r"few-shot:(\d+)", str(design))
    if m and int(m.group(1)) >= 1:
        return "few-shot", (int(m.group(1)),)
    m = re.fullmatch(r"sites:(\d+),(\d+)", str(design))
    if m and int(m.group(1)) >= 1 and int(m.group(2)) >= 1:
        return "sites", (int(m.group(1)), int(m.group(2)))
    m = re.fullmatch(r"offsets(?::(\d+)(?:,(\d+))?)?", str(design))
    if m:
        from .offset_protocol import DEFAULT_TRIALS

        t, e = int(m.group(1) or DEFAULT_TRIALS), int(m.group(2) or 1)
        if t >= 1 and e >= 1:
            return "offsets", (t, e)
    raise ValueError(f"protocol: expected 'paper', 'few-shot:N' (N >= 1), 'sites:S,R' "
                     f"(S, R >= 1) or 'offsets[:T[,E]]' (T, E >= 1), got {design!r}")


def is_offset_design(design: str) -> bool:
    """Whether a design string is the offset protocol (``offsets[:T[,E]]``)."""
    return str(design) == "offsets" or str(design).startswith("offsets:")


def condition_of_depth(depth_mm: float) -> str | None:
    """The campaign condition of a nodule depth (mm), or None if it is not one."""
    for c, d in zip(CONDITIONS, CONDITION_DEPTHS_MM, strict=True):
        if math.isfinite(d) and abs(d - depth_mm) < 1e-9:
            return c
    return None


def condition_targets(m: PhantomMap) -> dict[str, list[str]]:
    """{condition: [target labels]} the map offers (in CONDITIONS order)."""
    out: dict[str, list[str]] = {}
    for n in m.nodules:
        c = condition_of_depth(n.depth_mm)
        if c is not None and n.label:
            out.setdefault(c, []).append(n.label)
    if m.empty_sites:
        out["none"] = [s.label for s in m.empty_sites]
    return {c: out[c] for c in CONDITIONS if c in out}


def _check_axes(m: PhantomMap, stiffnesses, conditions, directions, stiffness_range):
    k = tuple(float(v) for v in np.atleast_1d(np.asarray(stiffnesses, np.float64)))
    lo, hi = stiffness_range
    if not k or len(set(k)) != len(k) or not all(math.isfinite(v) for v in k):
        raise ValueError(f"protocol.stiffness: expected distinct finite levels, got {k}")
    bad = [v for v in k if not lo - 1e-9 <= v <= hi + 1e-9]
    if bad:
        raise ValueError(f"protocol.stiffness: expected levels in the probe's range [{lo}, "
                         f"{hi}] Nm/rad, got {bad}")
    targets = condition_targets(m)
    if conditions is None:
        conditions = tuple(targets)
    conditions = tuple(conditions)
    if not conditions:
        raise ValueError("phantom: expected nodules 2, 4, 6 or 8 mm deep (labelled) or empty "
                         "sites; the map offers no campaign condition")
    for c in conditions:
        if c not in CONDITIONS:
            raise ValueError(f"protocol.conditions: expected names from {CONDITIONS}, got "
                             f"{c!r}")
        if c not in targets:
            what = ("an empty site" if c == "none" else
                    f"a labelled nodule {CONDITION_DEPTHS_MM[CONDITIONS.index(c)]:g} mm deep")
            raise ValueError(f"protocol.conditions: {c!r} needs {what} on the phantom map "
                             f"{m.name!r}; it offers {list(targets)}")
    if len(set(conditions)) != len(conditions):
        raise ValueError(f"protocol.conditions: expected distinct names, got {conditions}")
    directions = tuple(check_direction(d, "protocol.directions") for d in directions)
    if not directions or len(set(directions)) != len(directions):
        raise ValueError(f"protocol.directions: expected distinct directions, got {directions}")
    return sorted(k), conditions, directions, targets


def _line_point(m: PhantomMap, target: str, direction: str, j: int, n_per_target: int,
                cycle: bool = False):
    """The point (x, y) (mm) line ``j`` of ``target`` passes through (``cycle``: over the
    map's listed lines, ``j`` modulo their number)."""
    lines = m.lines_for(target, direction)
    if lines:
        if cycle:
            j = j % len(lines)
        if j >= len(lines):
            raise ValueError(f"phantom.sweep_lines: expected at least {j + 1} {direction} "
                             f"lines over {target!r} for this protocol, the map has "
                             f"{len(lines)}")
        return lines[j].through_mm
    x, y, _ = m.targets()[target]
    if direction == "lateral":
        if n_per_target > MAX_LATERAL_SITES_PER_TARGET:
            raise ValueError(f"protocol.sites: expected at most {MAX_LATERAL_SITES_PER_TARGET}"
                             f" lateral sites per target (shifts of {LATERAL_SHIFT_STEP_MM:g}"
                             f" mm), got {n_per_target} over {target!r}; list sweep_lines "
                             "in the map or add targets")
        return (x + LATERAL_SHIFT_STEP_MM * j, y)
    off = (0.0 if n_per_target == 1 else
           LONGITUDINAL_SITE_SPREAD_MM * (j / (n_per_target - 1) - 0.5))
    return (x, y + off)


def _start(direction: str, point, length_mm: float) -> tuple[float, float]:
    x, y = point
    if direction == "lateral":
        return (float(x), float(y - length_mm / 2))
    return (float(x + length_mm / 2), float(y))


def make_plan(
    phantom: PhantomMap,
    design: str = "paper",
    *,
    stiffnesses: Sequence[float] = PAPER_STIFFNESSES,
    conditions: Sequence[str] | None = None,
    directions: Sequence[str] = DIRECTIONS,
    seed: int = 0,
    block_by_stiffness: bool = False,
    stiffness_range: tuple[float, float] = PROBE_STIFFNESS_RANGE,
    length_mm: float = SWEEP_LENGTH_MM,
    speed_mm_per_s: float = SWEEP_SPEED_MM_S,
    indentation_mm: dict[str, float] | None = None,
    workspace_mm: tuple[tuple[float, float], tuple[float, float]] | None = None,
) -> CalibrationPlan:
    """The plan of a design on a phantom map (deterministic for its arguments).

    Args:
        phantom: the phantom map.
        design: "paper", "few-shot:N", "sites:S,R" or "offsets[:T[,E]]" (module
            docstring).
        stiffnesses: the levels (Nm/rad), within ``stiffness_range``; sorted.
        conditions: campaign conditions (default: every one the map offers).
        directions: which directions to sweep.
        seed: the order's seed.
        block_by_stiffness: keep each level's sweeps together (levels in random order).
        stiffness_range: the probe's range (Nm/rad).
        length_mm, speed_mm_per_s: the sweep (mm, mm/s); the offset protocol's sweeps
            are ``OFFSET_SWEEP_MM`` long whatever ``length_mm``.
        indentation_mm: per direction (default: the paper's 25 / 4 mm).
        workspace_mm: ((x0, x1), (y0, y1)) the rig's workspace (mm): the offset protocol,
            which places its own lines, keeps them within it (the other designs' lines
            are the map's; the safety check refuses one outside).

    Raises:
        ValueError: naming ``protocol.*`` or ``phantom.*``, for a bad design, a level off
            the range, a condition the map does not offer, or lines the map lacks.
    """
    kind, nums = parse_design(design)
    if kind == "offsets":
        from .offset_protocol import check_offset_conditions

        offered = list(condition_targets(phantom))
        check_offset_conditions(phantom, offered if conditions is None else conditions)
    ks, conds, dirs, targets = _check_axes(phantom, stiffnesses, conditions, directions,
                                           stiffness_range)
    if kind == "offsets":
        from .offset_protocol import offset_plan

        return offset_plan(phantom, str(design), *nums, ks, conds, dirs, targets, seed,
                           block_by_stiffness, speed_mm_per_s,
                           dict(INDENTATION_MM, **(indentation_mm or {})), workspace_mm)
    cells = _design_cells(kind, nums, ks, conds, dirs)
    return _place(phantom, str(design), kind, nums, cells, ks, conds, dirs, targets, seed,
                  block_by_stiffness, length_mm, speed_mm_per_s, indentation_mm)


def _place(phantom: PhantomMap, design: str, kind: str, nums, cells, ks, conds, dirs,
           targets, seed, block_by_stiffness, length_mm, speed_mm_per_s,
           indentation_mm) -> CalibrationPlan:
    """The sweeps of unordered cells (direction, stiffness, condition, trial, site, repeat)
    on the map's lines, in the seeded order (module docstring)."""
    for name, v in (("length_mm", length_mm), ("speed_mm_per_s", speed_mm_per_s)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"protocol.{name}: expected a finite number > 0, got {v!r}")
    ind = dict(INDENTATION_MM, **(indentation_mm or {}))
    if not (isinstance(seed, int | np.integer) and not isinstance(seed, bool)):
        raise ValueError(f"protocol.seed: expected an int, got {seed!r}")
    n_trials = 1 + max(t for *_, t, _s, _r in cells)
    geo: dict = {}
    rows = []
    for d, k, c, t, site, rep in cells:
        if (d, c, site) not in geo:
            tg = targets[c]
            per = -(-_n_sites(kind, nums, d) // len(tg))
            target = tg[site % len(tg)]
            j = site // len(tg)
            start, end = _sweep_ends(phantom, target, d, j, per, length_mm, kind in _SPARSE)
            while kind in _SPARSE and j > 0 and not all(
                    phantom.contains(*p) for p in (start, end)):
                j -= 1  # the shift leaves the phantom: the largest that fits
                start, end = _sweep_ends(phantom, target, d, j, per, length_mm, True)
            for label, (x, y) in (("start", start), ("end", end)):
                if not phantom.contains(x, y):
                    raise ValueError(
                        f"phantom: the {d} sweep over {target!r} (site {site}) would "
                        f"{label} at ({x:.1f}, {y:.1f}) mm, outside the phantom; expected "
                        "sweep_lines or a target farther from the edge")
            geo[(d, c, site)] = (target, start)
        target, start = geo[(d, c, site)]
        rows.append((d, k, c, t, site, rep, target, start))
    order = _order(len(rows), [r[1] for r in rows], ks, int(seed), bool(block_by_stiffness))
    sweeps = tuple(
        PlannedSweep(i, d, k, c, t, site, rep, target, start, float(length_mm),
                     float(speed_mm_per_s), float(ind[d]))
        for i, (d, k, c, t, site, rep, target, start) in enumerate(rows[j] for j in order))
    return CalibrationPlan(design, int(seed), bool(block_by_stiffness), tuple(ks), conds,
                           dirs, int(n_trials), phantom.name, sweeps)


def _sweep_ends(phantom, target, d, j, per, length_mm, cycle):
    """(start, end) (mm) of line ``j`` of ``target`` in direction ``d``."""
    start = _start(d, _line_point(phantom, target, d, j, per, cycle), length_mm)
    end = (start[0], start[1] + length_mm) if d == "lateral" else (
        start[0] - length_mm, start[1])
    return start, end


def next_lateral_shift(lines: dict, condition: str,
                       n_shifts: int = FEW_SHOT_LATERAL_SHIFTS) -> int:
    """The shift index (of ``n_shifts``) of condition ``condition``'s next lateral sweep in
    a sparse design: a condition's sweeps take the shifts in turn, each condition from its
    own (its place in ``CONDITIONS``), so that a few sweeps still span every shift.
    ``lines``: the lateral sweeps placed so far per condition (updated). The simulated
    few-shot draws (``fitting.transfer.few_shot``) follow the same rule."""
    n = lines.get(condition, 0)
    lines[condition] = n + 1
    return (n + CONDITIONS.index(condition)) % int(n_shifts)


def _sparse_site(lines: dict, d: str, c: str) -> int:
    """The site of the next sweep of condition ``c`` in a sparse design: a lateral one's
    shift (:func:`next_lateral_shift`), site 0 for a longitudinal one."""
    return next_lateral_shift(lines, c) if d == "lateral" else 0


def plan_from_cells(
    phantom: PhantomMap,
    cells: Sequence[tuple[str, str, float]],
    *,
    design: str | None = None,
    stiffnesses: Sequence[float] | None = None,
    seed: int = 0,
    block_by_stiffness: bool = False,
    stiffness_range: tuple[float, float] = PROBE_STIFFNESS_RANGE,
    length_mm: float = SWEEP_LENGTH_MM,
    speed_mm_per_s: float = SWEEP_SPEED_MM_S,
    indentation_mm: dict[str, float] | None = None,
) -> CalibrationPlan:
    """The plan of explicit cells on a phantom map: one sweep per (direction, condition,
    stiffness), placed as the few-shot design places its sweeps (module docstring), in
    the seeded order of every plan.

    Args:
        phantom: the phantom map.
        cells: (direction, condition, stiffness) of each sweep; a repeated cell is the
            next trial of that cell.
        design: the plan's label (default ``"cells:N"``), e.g. ``"active:N"``.
        stiffnesses: the plan's levels (default: the cells' own); each cell's must be one.
        seed, block_by_stiffness, stiffness_range: as :func:`make_plan`'s.
        length_mm, speed_mm_per_s, indentation_mm: as :func:`make_plan`'s.

    Raises:
        ValueError: naming ``cells[i]``, ``protocol.*`` or ``phantom.*``: no cells, a
            malformed cell, a level that is not among ``stiffnesses`` or off the range, a
            condition the map does not offer.
    """
    cells = list(cells)
    if not cells:
        raise ValueError("cells: expected at least one (direction, condition, stiffness)")
    parsed = []
    for i, cell in enumerate(cells):
        try:
            d, c, k = cell
            k = float(k)
        except (TypeError, ValueError):
            raise ValueError(f"cells[{i}]: expected (direction, condition, stiffness), got "
                             f"{cell!r}") from None
        check_direction(d, f"cells[{i}].direction")
        if c not in CONDITIONS:
            raise ValueError(f"cells[{i}].condition: expected one of {CONDITIONS}, got {c!r}")
        parsed.append((str(d), str(c), k))
    levels = sorted({k for *_, k in parsed}) if stiffnesses is None else stiffnesses
    conds = [c for c in CONDITIONS if any(p[1] == c for p in parsed)]
    dirs = [d for d in DIRECTIONS if any(p[0] == d for p in parsed)]
    ks, conds, dirs, targets = _check_axes(phantom, levels, conds, dirs, stiffness_range)
    visits: dict = {}
    lines: dict = {}
    out = []
    for i, (d, c, k) in enumerate(parsed):
        match = [v for v in ks if abs(v - k) < 1e-9]
        if not match:
            raise ValueError(f"cells[{i}].stiffness: {k:g} is not among the plan's levels "
                             f"{ks}")
        t = visits.get((d, match[0], c), 0)
        visits[(d, match[0], c)] = t + 1
        out.append((d, match[0], c, t, _sparse_site(lines, d, c), t))
    label = f"cells:{len(out)}" if design is None else str(design)
    if not label or label != label.strip():
        raise ValueError(f"design: expected a non-empty label, got {design!r}")
    return _place(phantom, label, "cells", (len(out),), out, ks, conds, dirs, targets,
                  seed, block_by_stiffness, length_mm, speed_mm_per_s, indentation_mm)


def _n_sites(kind: str, nums, direction: str) -> int:
    if kind == "paper":
        return PAPER_SITES[direction][0]
    if kind == "sites":
        return nums[0]
    return FEW_SHOT_LATERAL_SHIFTS if direction == "lateral" else 1


def _design_cells(kind, nums, ks, conds, dirs) -> list[tuple]:
    """(direction, stiffness, condition, trial, site, repeat) of every sweep, unordered."""
    out = []
    if kind in ("paper", "sites"):
        for d in dirs:
            n_s, n_r = PAPER_SITES[d] if kind == "paper" else nums
            for k in ks:
                for c in conds:
                    for s in range(n_s):
                        for r in range(n_r):
                            out.append((d, k, c, s * n_r + r, s, r))
        return out
    (n,) = nums
    nk, nc = len(ks), len(conds)
    visits: dict = {}
    lines: dict = {}
    for di, d in enumerate(dirs):
        n_d = n // len(dirs) + (di < n % len(dirs))
        for j in range(n_d):
            k = ks[min(int((j + 0.5) * nk / n_d), nk - 1)]
            c = conds[j % nc]
            t = visits.get((d, k, c), 0)
            visits[(d, k, c)] = t + 1
            out.append((d, k, c, t, _sparse_site(lines, d, c), t))
    return out


def _order(n: int, levels: list[float], ks: list[float], seed: int, blocked: bool) -> list[int]:
    """The permutation of the sweeps (indices into the unordered list)."""
    rng = np.random.default_rng(seed)
    if not blocked:
        return rng.permutation(n).tolist()
    out: list[int] = []
    for kj in rng.permutation(len(ks)).tolist():
        idx = np.flatnonzero(np.asarray(levels) == ks[kj])
        out.extend(idx[rng.permutation(idx.size)].tolist())
    return out
