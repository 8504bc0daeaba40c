"""Few-shot labelled sweeps drawn from a simulated campaign, as an experimenter would take
them, and the trial split that holds sweeps out for evaluation."""

from __future__ import annotations

import jax
import numpy as np
import xarray as xr

from jaxpalp.lab.calibration_design import next_lateral_shift
from models.calibration import Calibration, validate

__all__ = ["FEW_SHOT_DESIGNS", "few_shot", "few_shot_cells", "split_trials"]



def _prominences(ds):
    """A campaign's (direction, stiffness, condition, trial) prominences and which of them
    are valid (finite, and the campaign's own ``valid`` flag where it has one)."""
    p = ds["prominence"].transpose("direction", "stiffness", "condition", "trial").values
    valid = np.isfinite(p)
    if "valid" in ds:
        valid &= ds["valid"].transpose("direction", "stiffness", "condition",
                                       "trial").values.astype(bool)
    return p, valid

def _trial(rng, ok: np.ndarray, ds: xr.Dataset, direction: str, a: int, c: int,
           lines: dict) -> int:
    """A valid trial (among ``ok``) of condition ``c`` of direction ``a``, as the rig's
    sparse plans place it (``jaxpalp.lab.calibration_design``): a condition's lateral
    sweeps take the campaign's lateral shifts in turn, each condition from its own
    (``lines``: per condition, how many were drawn; updated), a shift without a valid
    trial any valid one; otherwise uniform."""
    if direction == "lateral" and "shift_mm" in ds:
        shifts = np.asarray(ds["shift_mm"].values[a], float)
        levels = np.unique(shifts)
        cond = str(ds["condition"].values[c])
        at = ok[shifts[ok] == levels[next_lateral_shift(lines, cond, levels.size)]]
        if at.size:
            return int(rng.choice(at))
    return int(rng.choice(ok))


def split_trials(ds: xr.Dataset) -> tuple[xr.Dataset, xr.Dataset]:
    """Split a campaign by trial parity: even trials to fit on, odd trials held out.

    Parity, not a block split: lateral trial t sweeps at shift 5 mm x (t // 5), so both
    halves cover the same shifts.
    """
    t = np.asarray(ds["trial"].values)
    if t.size < 2:
        raise ValueError(f"campaign.trial: expected at least 2 trials to split, got {t.size}")
    return ds.isel(trial=np.flatnonzero(t % 2 == 0)), ds.isel(trial=np.flatnonzero(t % 2 == 1))


#: How :func:`few_shot` picks each sweep's stiffness level.
FEW_SHOT_DESIGNS = ("stratified", "random")


def few_shot(ds: xr.Dataset, n: int, key: jax.Array, *, design: str = "stratified",
             lateral_share: float = 0.5) -> Calibration:
    """``n`` labelled sweeps drawn from a campaign, as an experimenter would take them.

    Directions: ``ceil(n * lateral_share)`` lateral sweeps spread evenly through the
    sequence, the rest longitudinal (0.5: they alternate, lateral first, so n = 5 gives 3
    lateral and 2 longitudinal; at least one of each when the campaign has both). Within
    a direction the conditions (d2, d4, d6, d8, none) are taken in a random order,
    cycling, so every condition appears before any repeats; a condition's lateral sweeps
    take the campaign's lateral shifts in turn (as the rig's few-shot plan does: the
    lateral prominence depends on the shift). Stiffness: ``"stratified"``
    (default) spreads a direction's m sweeps evenly over the campaign's levels (m evenly
    spaced levels, lowest and highest included, in a random order), so that a few sweeps
    still span the stiffness response; ``"random"`` draws each level uniformly. The trial
    is uniform among the valid ones.
    """
    if int(n) < 1:
        raise ValueError(f"n: expected >= 1 labelled sweeps, got {n}")
    if design not in FEW_SHOT_DESIGNS:
        raise ValueError(f"design: expected one of {FEW_SHOT_DESIGNS}, got {design!r}")
    if not 0.0 < float(lateral_share) < 1.0:
        raise ValueError(f"lateral_share: expected a fraction in (0, 1), got {lateral_share}")
    n = int(n)
    rng = np.random.default_rng(np.asarray(jax.random.key_data(key)).ravel())
    p, valid = _prominences(ds)
    dirs = list(ds["direction"].values.astype(str))
    ks = ds["stiffness"].values.astype(float)
    depth = ds["depth_mm"].values.astype(float)
    n_c = depth.size
    if len(dirs) == 1:
        seq = np.zeros(n, int)
    else:
        lat = dirs.index("lateral") if "lateral" in dirs else 0
        lon = 1 - lat
        n_lat = int(np.clip(np.ceil(n * float(lateral_share) - 1e-9), 1, max(n - 1, 1)))
        seq = np.full(n, lon)
        seq[np.round(np.linspace(0, n - 1, n_lat)).astype(int)] = lat
    per_dir = [int(np.sum(seq == a)) for a in range(len(dirs))]
    orders = {a: [] for a in range(len(dirs))}
    levels = {a: list(rng.permutation(np.round(np.linspace(0, ks.size - 1, m)).astype(int)))
              for a, m in enumerate(per_dir)}
    rows = []
    lines: dict = {}
    for j in range(n):
        a = int(seq[j])
        if not orders[a]:
            orders[a] = list(rng.permutation(n_c))
        c = orders[a].pop()
        k_planned = int(levels[a].pop()) if design == "stratified" else None
        for attempt in range(100):
            # the planned level first; a cell without a valid trial falls back to random
            k = k_planned if (k_planned is not None and attempt == 0) else int(
                rng.integers(ks.size))
            ok = np.flatnonzero(valid[a, k, c])
            if ok.size:
                t = _trial(rng, ok, ds, dirs[a], a, c, lines)
                break
        else:
            raise ValueError(f"campaign.valid: no valid trial in {dirs[a]} condition {c}")
        rows.append((dirs[a], ks[k], depth[c], p[a, k, c, t], _site(ds, a, t),
                     _width(ds, (a, k, c, t))))
    d, k, dd, f, site, w = (np.asarray(v) for v in zip(*rows, strict=True))
    return validate(d, k, dd, f, source=f"few-shot ({n} sweeps)", min_trials=1,
                    synthetic=bool(int(ds.attrs.get("synthetic", 0))),
                    tissue=str(ds.attrs.get("tissue", "")), site=_sites(ds, site),
                    width_mm=w if "peak_width_mm" in ds else None)


def _site(ds: xr.Dataset, a: int, t: int) -> int:
    """The sweep line of trial ``t`` of direction ``a`` (-1 if the campaign has none)."""
    return int(ds["site"].values[a, t]) if "site" in ds.coords else -1


def _sites(ds: xr.Dataset, site: np.ndarray):
    return site.astype(np.int64) if "site" in ds.coords else None


def _width(ds: xr.Dataset, index) -> float:
    """The peak width (mm) of one (direction, stiffness, condition, trial) sweep, NaN where
    the campaign has none."""
    if "peak_width_mm" not in ds:
        return float("nan")
    w = float(ds["peak_width_mm"].transpose("direction", "stiffness", "condition",
                                            "trial").values[index])
    return w if w > 0 else float("nan")



def few_shot_cells(ds: xr.Dataset, cells, key: jax.Array) -> Calibration:
    """The labelled sweeps of a campaign at given cells, as a lab runs a planned design
    (``fitting.transfer.active_plan``): one sweep per cell (direction, condition,
    stiffness), its trial drawn uniformly among the cell's valid ones (a condition's
    lateral sweeps at the campaign's shifts in turn), a repeated cell taking trials not
    drawn yet while they last.

    Raises:
        ValueError: an empty list, a direction, condition or level the campaign lacks, a
            cell without a valid trial (named).
    """
    cells = list(cells)
    if not cells:
        raise ValueError("cells: expected at least one (direction, condition, stiffness)")
    rng = np.random.default_rng(np.asarray(jax.random.key_data(key)).ravel())
    p, valid = _prominences(ds)
    dirs = list(ds["direction"].values.astype(str))
    conds = list(ds["condition"].values.astype(str))
    ks = ds["stiffness"].values.astype(float)
    depth = ds["depth_mm"].values.astype(float)
    used: dict = {}
    lines: dict = {}
    rows = []
    for i, (d, c, k) in enumerate(cells):
        if d not in dirs or c not in conds:
            raise ValueError(f"cells[{i}]: ({d!r}, {c!r}) is not a cell of the campaign "
                             f"(directions {dirs}, conditions {conds})")
        kk = np.flatnonzero(np.abs(ks - float(k)) < 1e-6)
        if kk.size != 1:
            raise ValueError(f"cells[{i}]: stiffness {k} is not a level of the campaign "
                             f"{ks.tolist()}")
        a, ki, ci = dirs.index(d), int(kk[0]), conds.index(c)
        ok = np.flatnonzero(valid[a, ki, ci])
        if ok.size == 0:
            raise ValueError(f"cells[{i}]: no valid trial in {d} {c} at {k} Nm/rad")
        fresh = np.setdiff1d(ok, used.get((a, ki, ci), []))
        t = _trial(rng, fresh if fresh.size else ok, ds, d, a, ci, lines)
        used.setdefault((a, ki, ci), []).append(t)
        rows.append((d, ks[ki], depth[ci], p[a, ki, ci, t], _site(ds, a, t),
                     _width(ds, (a, ki, ci, t))))
    d, k, dd, f, site, w = (np.asarray(v) for v in zip(*rows, strict=True))
    return validate(d, k, dd, f, source=f"planned few-shot ({len(rows)} sweeps)",
                    min_trials=1, synthetic=bool(int(ds.attrs.get("synthetic", 0))),
                    tissue=str(ds.attrs.get("tissue", "")), site=_sites(ds, site),
                    width_mm=w if "peak_width_mm" in ds else None)
