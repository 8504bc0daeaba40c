"""The longitudinal peak's x offset from a campaign whose nodule positions are known
(:mod:`models.position`)."""

from __future__ import annotations

import numpy as np

from models.position import PositionFit


def fit_campaign_position(ds, min_sweeps: int = 3) -> PositionFit | None:
    """The mean and sd of x_n - x_nodule per (nodule condition, stiffness) of a campaign's
    valid longitudinal sweeps, or None where the campaign has no ``nodule_x_mm`` or too few
    sweeps (fewer than ``min_sweeps`` in some cell).

    Args:
        ds: a campaign Dataset (``jaxpalp.sim.campaign``, ``jaxpalp calibrate``).
        min_sweeps: fewest sweeps a (condition, stiffness) cell needs.
    """
    if ("nodule_x_mm" not in ds or "x_n_mm" not in ds
            or "longitudinal" not in ds["direction"].values.astype(str)):
        return None
    lon = ds.sel(direction="longitudinal")
    dims = ("condition", "stiffness", "trial")
    err = (lon["x_n_mm"] - lon["nodule_x_mm"]).transpose(*dims).values.astype(float)
    ok = np.isfinite(err)
    if "valid" in lon:
        ok &= lon["valid"].transpose(*dims).values.astype(bool)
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
    return PositionFit(depths[nod], ks[order], mean[:, order], sd[:, order],
                       {"sweeps": int(n.sum()), "campaign": str(ds.attrs.get("design", ""))})
