"""Metrics of batched palpation episodes: accuracy, effort and the calibration of the belief.

:func:`summarise` turns the per-episode outcomes (:class:`Outcome`, of the batched
episodes of :mod:`jaxpalp.studies.episodes`) into metrics
per case (true depth, or no nodule), per 1 mm bin of the true depth and overall: detection
rate, false-positive rate, P(N) after the first lateral sweep, depth RMSE and worst absolute
error over the detected episodes (Eq. 5 against the truth), sweeps, final max P(d), (x, y)
localisation RMSE; and whether the belief means what it says: the coverage of the central
50 % / 90 % credible intervals of the final P(d) (:func:`coverage`) and the reliability
table of the final P(N) (:func:`reliability`). Plain numpy on the host.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..grid import credible_interval


class Outcome(NamedTuple):
    """Per-episode outcome of a batch (numpy arrays, leading axis = episode).

    Attributes:
        cell: the hidden truth: depth index, or n_depth for no nodule.
        p_nodule: final P(N).
        p_nodule_first: P(N) after the first (lateral) sweep.
        depth_mm: final depth estimate (Eq. 5).
        max_p_depth: final max P(d).
        x_mm, y_mm: final position estimate (NaN if never localised).
        sweeps: sweeps taken.
        n_rejected: rejected observations.
        p_depth: final P(d) on the grid, (n_episodes, n_depth).
        true_depth_mm: the hidden true depth (mm), NaN without a nodule: the cell's grid
            depth, or a continuous depth drawn per episode
            (:func:`jaxpalp.studies.episodes.trace_level` with ``depth_range_mm``).
    """

    cell: np.ndarray
    p_nodule: np.ndarray
    p_nodule_first: np.ndarray
    depth_mm: np.ndarray
    max_p_depth: np.ndarray
    x_mm: np.ndarray
    y_mm: np.ndarray
    sweeps: np.ndarray
    n_rejected: np.ndarray
    p_depth: np.ndarray | None = None
    true_depth_mm: np.ndarray | None = None



DEPTH_BINS_MM = (2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0)
"""Edges (mm) of the per-bin depth metrics: [2, 3), [3, 4), ..., [7, 8]."""

P_NODULE_BINS = tuple(np.linspace(0.0, 1.0, 11).tolist())
"""Edges of the P(N) reliability table: [0, 0.1), ..., [0.9, 1]."""


def coverage(p_depth, depths_mm, true_depth_mm, mass: float) -> float:
    """Fraction of episodes whose true depth (mm) lies in the central ``mass`` credible
    interval of their P(d) (NaN for no episode)."""
    if len(true_depth_mm) == 0:
        return float("nan")
    lo, hi = credible_interval(p_depth, depths_mm, mass)
    t = np.asarray(true_depth_mm, np.float64)
    return float(np.mean((t >= lo) & (t <= hi)))


def reliability(p_nodule, has_nodule, edges=P_NODULE_BINS) -> list[dict]:
    """The reliability table of P(N): per bin of P(N) (the last bin closed), the
    episodes, their mean P(N) and the observed rate of nodule presence (None if empty)."""
    p = np.asarray(p_nodule, np.float64)
    has = np.asarray(has_nodule, bool)
    e = np.asarray(edges, np.float64)
    b = np.clip(np.searchsorted(e, p, side="right") - 1, 0, len(e) - 2)
    rows = []
    for j in range(len(e) - 1):
        m = b == j
        n = int(m.sum())
        rows.append({"p_lo": float(e[j]), "p_hi": float(e[j + 1]), "episodes": n,
                     "p_nodule_mean": float(p[m].mean()) if n else None,
                     "nodule_rate": float(has[m].mean()) if n else None})
    return rows


def summarise(
    out: Outcome,
    depths_mm: np.ndarray,
    threshold: float,
    true_xy_mm: tuple[np.ndarray, np.ndarray] | None = None,
    true_depth_mm: np.ndarray | None = None,
) -> dict:
    """Metrics per case, per 1 mm depth bin and overall, with the belief's calibration.

    Args:
        out: episode outcomes.
        depths_mm: the grid's depths (mm); cell n_depth means no nodule.
        threshold: P_N^th (detection is P(N) >= threshold).
        true_xy_mm: per-episode true (x, y) in mm, for the localisation RMSE.
        true_depth_mm: per-episode true depth (mm; ignored without a nodule). Default:
            ``out.true_depth_mm``, else the grid depth of each episode's cell.

    Returns:
        {"cases": [...], "bins": [...], "overall": {...}, "reliability": [...]}: cases
        by cell (grid depths only; by bin when the true depths are continuous), bins of
        :data:`DEPTH_BINS_MM`, and the P(N) reliability table (:func:`reliability`). A
        nodule block reports detection, P(N) after the first sweep, depth RMSE / worst
        error (detected episodes), the coverage of the central 50 % and 90 % credible
        intervals of the final P(d) (detected episodes, :func:`coverage`) and (x, y)
        RMSE.
    """
    depths_mm = np.asarray(depths_mm, np.float64)
    n_depth = len(depths_mm)
    has = out.cell < n_depth
    detected = out.p_nodule >= threshold
    grid_depth = np.where(has, depths_mm[np.minimum(out.cell, n_depth - 1)], np.nan)
    given = true_depth_mm if true_depth_mm is not None else out.true_depth_mm
    true_depth = grid_depth if given is None else np.where(has, np.asarray(given), np.nan)
    continuous = not np.allclose(true_depth[has], grid_depth[has])
    err = out.depth_mm - true_depth

    def nodule_metrics(mask):
        ok = mask & detected
        e = err[ok] if ok.any() else np.full(1, np.nan)
        m = dict(
            detection_rate=float(detected[mask].mean()),
            p_nodule_first_min=float(out.p_nodule_first[mask].min()),
            depth_rmse_mm=float(np.sqrt(np.mean(e**2))),
            depth_max_abs_error_mm=float(np.max(np.abs(e))),
            final_max_p_depth_median=float(np.median(out.max_p_depth[mask])),
        )
        if out.p_depth is not None:
            for mass in (0.5, 0.9):
                m[f"coverage_{int(mass * 100)}"] = coverage(
                    out.p_depth[ok], depths_mm, true_depth[ok], mass)
        if true_xy_mm is not None:
            tx, ty = (np.asarray(a)[mask] for a in true_xy_mm)
            dx, dy = out.x_mm[mask] - tx, out.y_mm[mask] - ty
            fin = np.isfinite(dx) & np.isfinite(dy)
            m["xy_rmse_mm"] = float(np.sqrt(np.mean(dx[fin] ** 2 + dy[fin] ** 2))) \
                if fin.any() else float("nan")
            for name, d in (("x", dx), ("y", dy)):
                m[f"{name}_rmse_mm"] = float(np.sqrt(np.mean(d[fin] ** 2))) \
                    if fin.any() else float("nan")
            m["localised_rate"] = float(fin.mean())
        return m

    def block(mask, label, nodule):
        m = {"case": label, "episodes": int(mask.sum())}
        if mask.sum() == 0:
            return m
        sw = out.sweeps[mask]
        m.update(
            sweeps_median=float(np.median(sw)), sweeps_min=int(sw.min()), sweeps_max=int(sw.max()),
        )
        if nodule:  # depth errors of the detected episodes (a miss has no depth estimate)
            m.update(nodule_metrics(mask))
        else:
            m.update(
                false_positive_rate=float(detected[mask].mean()),
                p_nodule_first_max=float(out.p_nodule_first[mask].max()),
            )
        return m

    e = DEPTH_BINS_MM
    bins = []
    for j in range(len(e) - 1):
        top = true_depth <= e[j + 1] if j == len(e) - 2 else true_depth < e[j + 1]
        bins.append(block(has & (true_depth >= e[j]) & top,
                          f"[{e[j]:g}, {e[j + 1]:g}{']' if j == len(e) - 2 else ')'} mm", True))
    if continuous:
        cases = [b for b in bins if b["episodes"]]
    else:
        cases = [block(out.cell == c, f"{depths_mm[c]:g} mm", True)
                 for c in np.unique(out.cell[has])]
    if (~has).any():
        cases.append(block(~has, "no nodule", False))
    overall = block(has, "all nodules", True)
    overall.update({k: v for k, v in block(~has, "none", False).items()
                    if k in ("false_positive_rate", "p_nodule_first_max")})
    overall["sweeps_median_all"] = float(np.median(out.sweeps))
    return {"cases": cases, "bins": bins, "overall": overall,
            "reliability": reliability(out.p_nodule, has)}
