"""fitting: SVI (optax) and NUTS fits of the likelihood models, ArviZ diagnostics,
calibration inputs (campaign Dataset, tidy CSV) and netCDF persistence.

API tour::

    from fitting import data, fit_svi, fit_nuts, save, load, diagnostics
    cal = data.load_calibration("campaign.nc")        # or a tidy CSV
    model = fit_svi(cal)                              # or fit_nuts(cal)
    diagnostics.convergence(model); diagnostics.loo(model, cal, "longitudinal")
    save(model, "model.nc"); model = load("model.nc")
"""

from __future__ import annotations

from . import data, diagnostics
from .nuts import fit_nuts
from .persist import load, save
from .svi import fit_svi

__all__ = ["data", "diagnostics", "fit_nuts", "fit_svi", "load", "save"]
