"""A library of simulated phantoms spanning the covariates a lab would use, for the
covariate-conditioned likelihood (:mod:`models.covariate`, :mod:`.covariate`).

:func:`library_design` draws the phantoms' parameters by a Latin hypercube (scipy's
``qmc.LatinHypercube``; each covariate's range cut into n strata, each stratum used once),
the known covariates (shear modulus, layer thickness, nodule diameter, sweep speed, the
indentation of each direction) and the unknown ones the latent tissue effect stands for
(friction with the film, the surface's roughness). Each design point is a set of
``jaxpalp.sim.campaign`` overrides; :func:`simulate_library` runs the campaigns and caches
them as netCDF under a folder the caller gives (never inside the package).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

__all__ = ["LIBRARY_SPAN", "SPEEDS_MM_S", "library_covariates", "library_design",
           "simulate_library"]

_MU = 12.605  # jaxpalp.sim.phantom.ECOFLEX_SHEAR_MODULUS_KPA (kept numeric: no jax import)

#: The library's ranges: known covariates (``models.covariate.COVARIATES``; the indentation
#: per direction) and unknown phantom parameters (friction, surface roughness).
LIBRARY_SPAN = {
    "shear_modulus_kpa": (0.6 * _MU, 1.4 * _MU),
    "thickness_mm": (25.0, 32.0),
    "nodule_diameter_mm": (9.0, 16.0),
    "speed_mm_s": (15.0, 32.0),
    "indentation_lateral_mm": (21.0, 29.0),
    "indentation_longitudinal_mm": (3.2, 4.8),
    "friction": (0.07, 0.13),
    "surface_rms_mm": (0.08, 0.16),
}
#: Sweep speeds (mm/s) the simulator's protocol accepts in the library's range (a 120 mm
#: sweep must last a whole number of 20-sample rows at 10 kHz: 60000 / speed an integer).
SPEEDS_MM_S = (15.0, 16.0, 20.0, 24.0, 25.0, 30.0, 32.0)


def library_design(n: int, seed: int = 0, span: dict | None = None) -> list[dict]:
    """``n`` phantoms' campaign overrides by a Latin hypercube over :data:`LIBRARY_SPAN`.

    Args:
        n: phantoms (>= 2).
        seed: the hypercube's seed.
        span: ranges replacing :data:`LIBRARY_SPAN`'s (same keys).

    Returns:
        One dict per phantom: ``phantom`` (``ecoflex_phantom`` keyword arguments),
        ``protocol`` (per direction), ``surface`` (``random_surface`` keyword arguments).
        The speed is snapped to the nearest of :data:`SPEEDS_MM_S`.
    """
    from scipy.stats import qmc

    if int(n) < 2:
        raise ValueError(f"n: expected at least 2 library phantoms, got {n}")
    span = dict(LIBRARY_SPAN) | dict(span or {})
    bad = [k for k in span if k not in LIBRARY_SPAN]
    if bad:
        raise ValueError(f"span: expected keys from {list(LIBRARY_SPAN)}, got {bad}")
    keys = list(LIBRARY_SPAN)
    u = qmc.LatinHypercube(d=len(keys), seed=int(seed)).random(int(n))
    lo = np.array([span[k][0] for k in keys])
    hi = np.array([span[k][1] for k in keys])
    v = lo + u * (hi - lo)
    speeds = np.asarray(SPEEDS_MM_S)
    out = []
    for row in v:
        p = dict(zip(keys, (float(a) for a in row), strict=True))
        speed = float(speeds[np.argmin(np.abs(speeds - p["speed_mm_s"]))])
        out.append({
            "phantom": {"shear_modulus_kpa": round(p["shear_modulus_kpa"], 4),
                        "thickness_mm": round(p["thickness_mm"], 3),
                        "nodule_diameter_mm": round(p["nodule_diameter_mm"], 3),
                        "friction": round(p["friction"], 4)},
            "protocol": {"lateral": {"speed_mm_s": speed,
                                     "indentation_mm": round(p["indentation_lateral_mm"], 3)},
                         "longitudinal": {"speed_mm_s": speed,
                                          "indentation_mm": round(
                                              p["indentation_longitudinal_mm"], 3)}},
            "surface": {"rms_mm": round(p["surface_rms_mm"], 4)},
        })
    return out


def library_covariates(overrides: dict) -> dict[str, dict[str, float]]:
    """The known covariates of one simulated phantom by direction, from its campaign
    overrides (:func:`library_design`'s dicts, or ``{"phantom": .., "protocol": ..}`` with
    missing values at the simulator's defaults)."""
    from jaxpalp.sim.phantom import (
        ECOFLEX_SHEAR_MODULUS_KPA,
        NODULE_DIAMETER_MM,
        PHANTOM_THICKNESS_MM,
    )
    from jaxpalp.sim.protocol import default_protocol

    ph = dict(overrides.get("phantom") or {})
    proto = dict(overrides.get("protocol") or {})
    out = {}
    for d in ("lateral", "longitudinal"):
        over = proto.get(d, proto) if any(k in proto for k in ("lateral", "longitudinal")) \
            else proto
        p = default_protocol(d, **over)
        out[d] = {
            "thickness_mm": float(ph.get("thickness_mm", PHANTOM_THICKNESS_MM)),
            "nodule_diameter_mm": float(ph.get("nodule_diameter_mm", NODULE_DIAMETER_MM)),
            "speed_mm_s": float(p.speed_mm_s),
            "indentation_mm": float(p.indentation_mm),
            "shear_modulus_kpa": float(ph.get("shear_modulus_kpa", ECOFLEX_SHEAR_MODULUS_KPA)),
        }
    return out


def simulate_library(design: list[dict], cache: str | os.PathLike, *, n_trials: int = 2,
                     stiffnesses=None, seed: int = 5000, features_fn=None, tag: str = "",
                     log=None) -> list:
    """Simulate (or read back from ``cache``) one campaign per design point.

    Args:
        design: from :func:`library_design`.
        cache: folder for the campaigns' netCDF files (created).
        n_trials: trials per cell.
        stiffnesses: levels (Nm/rad); default every other of the paper's 15, with 0.68.
        seed: phantom i uses ``PRNGKey(seed + i)``.
        features_fn: the campaign's features (default: the signal pipeline).
        tag: appended to the file names (e.g. a simulator fingerprint, so that a cache is
            only reused by the code that made it).
        log: called with a line per simulated campaign.

    Returns:
        The campaigns (``xarray.Dataset``), in design order.
    """
    import jax

    from jaxpalp.grid import PAPER_STIFFNESSES
    from jaxpalp.sim.campaign import campaign
    from jaxpalp.sim.campaign_io import load_campaign, save_campaign

    ks = PAPER_STIFFNESSES[::2] if stiffnesses is None else tuple(stiffnesses)
    if 0.68 not in ks:
        ks = tuple(sorted({*ks, 0.68}))
    # float32(0.65) lies below the probe's range: nudge the ends inwards (as eval_transfer)
    ks = tuple(float(np.clip(k, 0.65 + 1e-6, 0.94 - 1e-6)) for k in ks)
    cache = Path(cache)
    cache.mkdir(parents=True, exist_ok=True)
    out = []
    for i, over in enumerate(design):
        path = cache / f"library_{seed + i}_t{n_trials}_k{len(ks)}{tag}.nc"
        if path.is_file():
            out.append(load_campaign(path))
            continue
        res = campaign(jax.random.PRNGKey(seed + i), stiffnesses=ks, n_trials=int(n_trials),
                       phantom_overrides=over["phantom"], protocol_overrides=over["protocol"],
                       surface_overrides=over.get("surface"), features_fn=features_fn,
                       tissue=f"sim-library-{i}", progress=False,
                       batch_size=len(ks) * 5 * int(n_trials))
        save_campaign(res.dataset, path)
        if log is not None:
            log(f"library phantom {i}: {over}")
        out.append(res.dataset)
    return out
