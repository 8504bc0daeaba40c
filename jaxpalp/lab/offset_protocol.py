"""The offset protocol on a phantom map: the survey's offset calibration
(:mod:`jaxpalp.sim.offset_campaign`) as a :class:`jaxpalp.lab.calibration_plan
.CalibrationPlan` a rig runs (``jaxpalp calibrate --protocol offsets``), and the window
observations each of its sweeps gives.

Design ``offsets[:T[,E]]``: for every direction, stiffness and nodule condition ("d2" ..
"d8", the map's labelled nodules of that depth), at every E-th offset of the protocol's
(``jaxpalp.sim.offset_campaign.OFFSETS_MM``; E = 1 by default), T sweeps (T = 8 by
default), each a line of ``OFFSET_SWEEP_MM`` at the offset u from a nodule of that depth
(u = the line's fixed coordinate minus the nodule centre's: x for a lateral sweep, y for
a longitudinal one, whose trials alternate sides), the nodule ``along`` mm after the
start, drawn uniformly from ``NODULE_ALONG_MM`` (clipped so that the line stays on the
phantom and in the rig's workspace) so the table holds the baseline's behaviour anywhere
along a line; the trials cycle over the condition's nodules. Plus 2T sweeps per direction
and stiffness over the map's empty sites (condition "none"), the site likewise along the
line. As in the simulator, the campaign's cell is (direction, stiffness, condition,
trial), with trial = the offset's index x T + the trial (site: the offset's index;
repeat: the trial). The map's ``sweep_lines`` are not used: the protocol places its own
lines.

The sweep's window observations (:func:`sweep_windows`, at record time): its line
profile (:func:`jaxpalp.signal.peaks.line_profile`) and the highest profile value within
+-``half_window_mm`` of each query point (:func:`jaxpalp.signal.peaks.window_observation`):
for a nodule sweep, at the nodule (jittered by +-``cell_mm`` / 2) and ``NEAR_RANGE_MM``
along from it; for an empty-site sweep, at ``NONE_QUERIES_MM`` from the start, less any
window a map nodule could reach (within the protocol's offsets of the line plus its
radius, and half a window plus its radius along it). The jitter and the near distance are
drawn from the plan's seed and the sweep's sequence, so a resumed campaign draws the same.
"""

from __future__ import annotations

import math

import numpy as np

from ..grid import DIRECTIONS
from ..sim.offset_campaign import (
    NEAR_RANGE_MM,
    NODULE_ALONG_MM,
    NONE_QUERIES_MM,
    OFFSET_SWEEP_MM,
    OFFSETS_MM,
)
from .calibration_design import _order
from .calibration_plan import CalibrationPlan, PlannedSweep
from .phantom_map import PhantomMap

#: Trials per (direction, stiffness, depth, offset) of ``offsets`` (the shipped model's).
DEFAULT_TRIALS = 8
#: The survey's window half-width and cell size (mm) the windows are taken for.
HALF_WINDOW_MM = 6.0
CELL_MM = 2.0


def offsets_of(direction: str, every: int = 1) -> tuple[float, ...]:
    """The protocol's offsets (mm) of a direction, every ``every``-th."""
    return tuple(OFFSETS_MM[direction][::every])


def check_offset_conditions(phantom: PhantomMap, conditions) -> None:
    """Refuse conditions without nodule or background windows (before placing anything).

    Raises:
        ValueError: naming ``phantom`` or ``protocol.conditions``.
    """
    conds = list(conditions)
    if not any(c != "none" for c in conds):
        raise ValueError(
            f"phantom: the offset protocol sweeps lines at offsets from nodules; expected a "
            f"labelled nodule 2, 4, 6 or 8 mm deep on the phantom map {phantom.name!r} (and "
            f"among --conditions), got conditions {conds}")
    if "none" not in conds:
        raise ValueError(
            f"protocol.conditions: the offset protocol needs the background: expected an "
            f"empty site on the phantom map {phantom.name!r} and 'none' among the conditions, "
            f"got {conds}")


def _bounds(phantom: PhantomMap, workspace_mm=None) -> tuple[float, float, float, float]:
    """(x0, x1, y0, y1) where a line may run: the phantom, within the workspace if given."""
    (x0, y0), (sx, sy) = phantom.origin_mm, phantom.size_mm
    b = [x0, x0 + sx, y0, y0 + sy]
    if workspace_mm is not None:
        (wx0, wx1), (wy0, wy1) = workspace_mm
        b = [max(b[0], wx0), min(b[1], wx1), max(b[2], wy0), min(b[3], wy1)]
    return tuple(float(v) for v in b)


def _along_range(bounds, direction: str, x: float, y: float,
                 length_mm: float) -> tuple[float, float]:
    """The ``along`` (mm from the start to the point (x, y)) that keep the line within
    ``bounds``, within ``NODULE_ALONG_MM``."""
    x0, x1, y0, y1 = bounds
    if direction == "lateral":  # start (x, y - along), along +y
        lo, hi = y - y1 + length_mm, y - y0
    else:  # start (x + along, y), along -x
        lo, hi = x0 - x + length_mm, x1 - x
    return max(lo, NODULE_ALONG_MM[0]), min(hi, NODULE_ALONG_MM[1])


def offset_plan(phantom: PhantomMap, design: str, trials: int, every: int, ks, conds, dirs,
                targets: dict, seed: int, block_by_stiffness: bool, speed_mm_per_s: float,
                indentation_mm: dict, workspace_mm=None) -> CalibrationPlan:
    """The plan of ``offsets:T,E`` on a phantom map (module docstring); the axes already
    checked by :func:`jaxpalp.lab.calibration_design.make_plan`. ``workspace_mm`` ((x0,
    x1), (y0, y1), the rig's safety workspace) keeps the lines within it too.

    Raises:
        ValueError: naming ``phantom`` or ``protocol``, for a map without nodules or empty
            sites, or a line that cannot stay on the phantom.
    """
    check_offset_conditions(phantom, conds)
    if not (math.isfinite(speed_mm_per_s) and speed_mm_per_s > 0):
        raise ValueError(f"protocol.speed_mm_per_s: expected a finite number > 0, got "
                         f"{speed_mm_per_s!r}")
    where = phantom.targets()
    bounds = _bounds(phantom, workspace_mm)
    x0, x1, y0, y1 = bounds
    rng = np.random.default_rng([int(seed), 1])
    rows = []
    n_trials = 2 * trials
    for d in dirs:
        offs = offsets_of(d, every)
        n_trials = max(n_trials, len(offs) * trials)
        for k in ks:
            for c in conds:
                tg = targets[c]
                cells = ([(i, t) for i in range(len(offs)) for t in range(trials)]
                         if c != "none" else [(0, t) for t in range(2 * trials)])
                for i, t in cells:
                    target = tg[t % len(tg)]
                    x, y, _ = where[target]
                    u = offs[i] if c != "none" else 0.0
                    if d == "lateral":
                        px, py = x + u, y
                    else:
                        px, py = x, y + (u if t % 2 == 0 else -u)
                    lo, hi = _along_range(bounds, d, px, py, OFFSET_SWEEP_MM)
                    if lo > hi or not (x0 <= px <= x1 and y0 <= py <= y1):
                        raise ValueError(
                            f"phantom: a {d} line at {u:g} mm from {target!r} ({x:g}, {y:g}) "
                            f"mm cannot stay on the phantom (within the workspace x "
                            f"[{x0:g}, {x1:g}], y [{y0:g}, {y1:g}] mm) with the target "
                            f"{NODULE_ALONG_MM[0]:g}-{NODULE_ALONG_MM[1]:g} mm along its "
                            f"{OFFSET_SWEEP_MM:g} mm; expected targets farther from the edge")
                    along = float(rng.uniform(lo, hi))
                    start = ((float(px), float(py - along)) if d == "lateral"
                             else (float(px + along), float(py)))
                    trial = i * trials + t if c != "none" else t
                    rows.append((d, k, c, trial, i, t, target, start))
    order = _order(len(rows), [r[1] for r in rows], list(ks), int(seed),
                   bool(block_by_stiffness))
    sweeps = tuple(
        PlannedSweep(j, d, k, c, t, site, rep, target, start, float(OFFSET_SWEEP_MM),
                     float(speed_mm_per_s), float(indentation_mm[d]))
        for j, (d, k, c, t, site, rep, target, start) in enumerate(rows[o] for o in order))
    return CalibrationPlan(design, int(seed), bool(block_by_stiffness), tuple(ks),
                           tuple(conds), tuple(dirs), int(n_trials), phantom.name, sweeps)


def line_geometry(sweep: PlannedSweep, phantom: PhantomMap) -> dict:
    """{"offset_mm", "depth_mm", "s_target_mm", "fixed_mm"}: the sweep line's offset from
    its target (|u| for longitudinal lines, NaN for an empty site), the target's depth
    (NaN: none), the target's position along the sweep axis and the line's fixed
    coordinate (mm)."""
    x, y, depth = phantom.targets()[sweep.target]
    sx, sy = sweep.start_mm
    if sweep.direction == "lateral":
        u, s_t, fixed = sx - x, y, sx
    else:
        u, s_t, fixed = abs(sy - y), x, sy
    empty = sweep.condition == "none"
    # rounded: (x + u) - x is u only to a rounding error, and the fit groups equal offsets
    return {"offset_mm": math.nan if empty else round(float(u), 6),
            "depth_mm": math.nan if empty else float(depth),
            "s_target_mm": float(s_t), "fixed_mm": float(fixed)}


def query_points(sweep: PlannedSweep, phantom: PhantomMap, seed: int,
                 cell_mm: float = CELL_MM, half_window_mm: float = HALF_WINDOW_MM):
    """(kinds, s_mm): the window queries of a sweep along its axis (module docstring):
    kind 0 at the nodule, 1 near it, 2 the background."""
    g = line_geometry(sweep, phantom)
    rng = np.random.default_rng([int(seed), 2, int(sweep.sequence)])
    if sweep.condition != "none":
        jit = rng.uniform(-cell_mm / 2, cell_mm / 2)
        near = rng.uniform(*NEAR_RANGE_MM) * rng.choice([-1.0, 1.0])
        return [0, 1], [g["s_target_mm"] + jit, g["s_target_mm"] + near]
    lat = sweep.direction == "lateral"
    s0, sign = (sweep.start_mm[1], 1.0) if lat else (sweep.start_mm[0], -1.0)
    kinds, qs = [], []
    lo = min(OFFSETS_MM[sweep.direction])
    hi = max(OFFSETS_MM[sweep.direction])
    for q in NONE_QUERIES_MM:
        s = s0 + sign * q
        clear = True
        for n in phantom.nodules:
            r = n.diameter_mm / 2
            u = g["fixed_mm"] - (n.x_mm if lat else n.y_mm)
            u = u if lat else abs(u)
            along = s - (n.y_mm if lat else n.x_mm)
            if lo - r <= u <= hi + r and abs(along) <= half_window_mm + r:
                clear = False
        if clear:
            kinds.append(2)
            qs.append(s)
    return kinds, qs


def sweep_windows(sweep: PlannedSweep, phantom: PhantomMap, recording, seed: int,
                  half_window_mm: float = HALF_WINDOW_MM, cell_mm: float = CELL_MM) -> dict:
    """The window observations of one recorded sweep of the offset protocol.

    Returns:
        {"offset_mm", "depth_mm" (NaN: none, as None), "kind", "query_mm", "f_n",
        "delta_mm", "covered" (lists, one per query), "error" (the pipeline's refusal or
        None)}: JSON-able.
    """
    import jax.numpy as jnp

    from ..signal.peaks import line_profile, window_observation

    g = line_geometry(sweep, phantom)
    kinds, qs = query_points(sweep, phantom, seed, cell_mm, half_window_mm)
    nan = lambda v: None if not math.isfinite(v) else float(v)  # noqa: E731
    out = {"offset_mm": nan(g["offset_mm"]), "depth_mm": nan(g["depth_mm"]), "kind": kinds,
           "query_mm": [float(q) for q in qs], "f_n": [], "delta_mm": [], "covered": [],
           "error": None}
    try:
        prof = line_profile(recording)
    except ValueError as e:
        out.update(kind=[], query_mm=[], error=str(e))
        return out
    obs = window_observation(prof, jnp.asarray(qs, prof.s_mm.dtype), half_window_mm)
    out["f_n"] = [nan(float(v)) for v in np.asarray(obs.f_n)]
    out["delta_mm"] = [nan(float(v)) for v in np.asarray(obs.delta_mm)]
    out["covered"] = [bool(v) for v in np.asarray(obs.covered)]
    return out


def observations_from_records(records: list[dict]):
    """The :class:`jaxpalp.sim.offset_campaign.OffsetObservations` of an offset
    campaign's ``sweep`` records (the covered windows, in sequence order).

    Raises:
        ValueError: no record holds windows (not an offset campaign).
    """
    from ..sim.offset_campaign import OffsetObservations

    rows = []
    sweeps = sorted((r for r in records if r["type"] == "sweep" and "windows" in r),
                    key=lambda r: r["sequence"])
    if not sweeps:
        raise ValueError("log: expected sweep records with windows (a campaign of "
                         "`jaxpalp calibrate --protocol offsets`)")
    for r in sweeps:
        w, c = r["windows"], r["cell"]
        di = DIRECTIONS.index(c["direction"])
        for kind, f, dl, cov in zip(w["kind"], w["f_n"], w["delta_mm"], w["covered"],
                                    strict=True):
            if not cov or f is None or dl is None:
                continue
            node = kind != 2
            rows.append((di, float(c["stiffness"]),
                         float(w["depth_mm"]) if node else math.nan,
                         float(w["offset_mm"]) if node else math.nan, kind, f, dl))
    a = np.asarray(rows, np.float64).reshape(-1, 7)
    return OffsetObservations(direction=a[:, 0].astype(int), stiffness=a[:, 1],
                              depth_mm=a[:, 2], offset_mm=a[:, 3], kind=a[:, 4].astype(int),
                              f_n=a[:, 5], delta_mm=a[:, 6], half_window_mm=HALF_WINDOW_MM,
                              cell_mm=CELL_MM)
