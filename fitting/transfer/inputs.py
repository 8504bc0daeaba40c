"""What a transfer starts from: a few-shot calibration file, and the checks that a source
model can be transferred with it (directions, sweep counts, stiffness and depth ranges)."""

from __future__ import annotations

import os

import jax.numpy as jnp
import numpy as np

from jaxpalp import families
from models.calibration import Calibration
from models.fitted import DirectionFit, FittedModel

from ..data import load_calibration

__all__ = ["MIN_SWEEPS", "MIN_SWEEPS_PER_DIRECTION", "check_compatible",
           "load_new_calibration"]

#: Fewest labelled sweeps a transfer accepts, in all and per fitted direction.
MIN_SWEEPS = 5
MIN_SWEEPS_PER_DIRECTION = 2


def load_new_calibration(path: str | os.PathLike) -> Calibration:
    """A few-shot calibration from a tidy CSV or a campaign ``.nc`` file.

    ``fitting.data.load_calibration`` with ``min_trials=1``: a transfer takes single
    labelled sweeps (it estimates no per-cell density). Same columns / schema and checks.

    Raises:
        FileNotFoundError: no such file.
        ValueError: naming the column, line or schema field that is wrong.
    """
    return load_calibration(path, min_trials=1)


def check_compatible(source: FittedModel, cal: Calibration, *, min_sweeps: int = MIN_SWEEPS):
    """Refuse a calibration the source model cannot be transferred with.

    Raises:
        TypeError: if the inputs are not a ``FittedModel`` and a ``Calibration``.
        ValueError: naming the field: a direction the source has no fit for, too few
            sweeps in all or in a direction, a stiffness outside the source's calibrated
            levels, a depth outside its depth range, F = 0 N under a log-normal family.
    """
    if not isinstance(source, FittedModel):
        raise TypeError(f"source: expected a models.FittedModel, got {type(source).__name__}")
    if not isinstance(cal, Calibration):
        raise TypeError(
            f"new_calibration: expected a models.Calibration, got {type(cal).__name__}"
        )
    if len(cal) < int(min_sweeps):
        raise ValueError(
            f"new_calibration: expected at least {min_sweeps} labelled sweeps, got {len(cal)}"
        )
    for d in np.unique(cal.direction):
        if d not in source.fits:
            raise ValueError(
                f"new_calibration.direction: the source model has fits for "
                f"{tuple(source.fits)}, got sweeps in {d!r}"
            )
    for d, fit in source.fits.items():
        sub = cal.where_direction(d)
        if len(sub) < MIN_SWEEPS_PER_DIRECTION:
            raise ValueError(
                f"new_calibration.direction: expected at least {MIN_SWEEPS_PER_DIRECTION} "
                f"labelled {d} sweeps (the source fits {d}), got {len(sub)}"
            )
        klo, khi = _calibrated_stiffness_range(fit)
        k = sub.stiffness_nm_per_rad
        bad = (k < klo - 1e-6) | (k > khi + 1e-6)
        if np.any(bad):
            raise ValueError(
                f"new_calibration.stiffness_nm_per_rad: expected {d} stiffnesses within the "
                f"source's calibrated range [{klo:g}, {khi:g}] Nm/rad, got {k[bad][0]:g}"
            )
        dlo, dhi = fit.spec.depth_range_mm
        dd = sub.depth_mm[sub.nodule]
        bad = (dd < dlo - 1e-6) | (dd > dhi + 1e-6)
        if np.any(bad):
            raise ValueError(
                f"new_calibration.depth_mm: expected {d} depths within the source's depth "
                f"range [{dlo:g}, {dhi:g}] mm (no extrapolation), got {dd[bad][0]:g}"
            )
        fam = families.get(fit.spec.family)
        outside = ~np.asarray(fam.in_support(jnp.asarray(sub.prominence_n)))
        if np.any(outside):
            raise ValueError(
                f"new_calibration.prominence_n: the source's {d} family ({fam.name}) needs "
                f"F in its support ({fam.support}); {int(np.sum(outside))} rows are outside "
                f"it, e.g. {float(sub.prominence_n[outside][0]):g} N"
            )


def _calibrated_stiffness_range(fit: DirectionFit) -> tuple[float, float]:
    """The span of stiffness levels the source saw (its ``n_obs``), else its spec's range."""
    if fit.n_obs is not None and "stiffness" in fit.n_obs.coords:
        ks = np.asarray(fit.n_obs["stiffness"].values, float)
        counts = np.asarray(fit.n_obs.values).sum(axis=0)
        ks = ks[counts > 0] if np.any(counts > 0) else ks
        return float(ks.min()), float(ks.max())
    return tuple(float(v) for v in fit.spec.stiffness_range_nm_per_rad)

