"""The longitudinal peak's x offset and the lateral tactile x bias from a campaign whose
nodule positions are known (:mod:`models.position`)."""

from __future__ import annotations

import numpy as np

from models.position import PositionFit


def _x_errors(ds, direction: str):
    """(the direction's sub-Dataset, x_n - x_nodule (condition, stiffness, trial), which of
    them are valid sweeps' finite errors), or None without ``nodule_x_mm``, ``x_n_mm`` or
    sweeps of ``direction``."""
    if ("nodule_x_mm" not in ds or "x_n_mm" not in ds
            or direction not in ds["direction"].values.astype(str)):
        return None
    sub = ds.sel(direction=direction)
    dims = ("condition", "stiffness", "trial")
    err = (sub["x_n_mm"] - sub["nodule_x_mm"]).transpose(*dims).values.astype(float)
    ok = np.isfinite(err)
    if "valid" in sub:
        ok &= sub["valid"].transpose(*dims).values.astype(bool)
    return sub, err, ok


def fit_campaign_position(ds, min_sweeps: int = 3) -> PositionFit | None:
    """The mean and sd of x_n - x_nodule per (nodule condition, stiffness) of a campaign's
    valid longitudinal sweeps, or None where the campaign has no ``nodule_x_mm`` or too few
    sweeps (fewer than ``min_sweeps`` in some cell); with the lateral tactile bias curve
    (:func:`fit_tactile_bias`) where its lateral sweeps allow one.

    Args:
        ds: a campaign Dataset (``jaxpalp.sim.campaign``, ``jaxpalp calibrate``).
        min_sweeps: fewest sweeps a (condition, stiffness) cell needs.
    """
    got = _x_errors(ds, "longitudinal")
    if got is None:
        return None
    lon, err, ok = got
    depths = np.asarray(lon["depth_mm"].values, float)
    nod = np.flatnonzero(np.isfinite(depths))
    nod = nod[np.argsort(depths[nod])]
    if nod.size == 0:
        return None
    n = ok[nod].sum(axis=2)
    if np.any(n < int(min_sweeps)):
        return None
    e = np.where(ok[nod], err[nod], 0.0)
    mean = e.sum(axis=2) / n
    sd = np.sqrt(np.where(ok[nod], (err[nod] - mean[..., None]) ** 2, 0.0).sum(axis=2)
                 / np.maximum(n - 1, 1))
    ks = np.asarray(lon["stiffness"].values, float)
    order = np.argsort(ks)
    tactile = fit_tactile_bias(ds, min_sweeps)
    meta = {"sweeps": int(n.sum()), "campaign": str(ds.attrs.get("design", ""))}
    if tactile is not None:
        meta["tactile_sweeps"] = tactile[3]
    return PositionFit(depths[nod], ks[order], mean[:, order], sd[:, order], meta,
                       *(() if tactile is None else tactile[:3]))


def fit_tactile_bias(ds, min_sweeps: int = 3):
    """The lateral tactile x bias of a campaign: per lateral shift (``shift_mm``: the
    line's x less the nodule's), the mean tactile offset u = x_n - x_nodule - shift (the
    estimate's place under the palm), the mean and sd of x_n - x_nodule; as (u, error, sd,
    sweeps) sorted by u, or None without ``shift_mm``, ``nodule_x_mm`` or lateral sweeps,
    or with fewer than 2 shifts of ``min_sweeps`` valid nodule sweeps each. The campaign's
    x_n are the pipeline's without a correction (``jaxpalp process`` and ``calibrate``
    write them so)."""
    got = _x_errors(ds, "lateral") if "shift_mm" in ds else None
    if got is None:
        return None
    lat, err, ok = got
    shift = np.broadcast_to(np.asarray(lat["shift_mm"].values, float), err.shape)
    rows = []
    for s in np.unique(shift[np.isfinite(shift)]):
        m = ok & (shift == s)
        if m.sum() >= int(min_sweeps):
            e = err[m]
            rows.append((float(np.mean(e - s)), float(np.mean(e)),
                         float(np.std(e, ddof=1)), int(m.sum())))
    if len(rows) < 2:
        return None
    rows.sort()
    u, e, sd, n = (np.asarray(v) for v in zip(*rows, strict=True))
    if not np.all(np.diff(u) > 0):
        return None
    return u, e, sd, int(n.sum())
