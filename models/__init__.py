"""models: NumPyro likelihood models of the force peak prominence, the KDE reference, and
their conversion to the core's sensor table (``jaxpalp.MixtureTable``).

API tour::

    from models import fit_kde, to_table, predictive_table, load_default, default_tables
    model = load_default()                       # shipped synthetic VLM / Ecoflex fit
    tables = default_tables(grid)                # {"lateral": MixtureTable, ...}
    table = to_table(model, grid, "longitudinal")

Fitting lives in the ``fitting`` package (``fitting.fit_svi`` / ``fit_nuts``), which
imports this one, never the reverse.
"""

from __future__ import annotations

from importlib import resources

from jaxpalp.grid import DIRECTIONS, ZERO_POINTS, Grid
from jaxpalp.sensor import MixtureTable

from .calibration import Calibration, validate
from .fitted import SCHEMA, SCHEMA_VERSION, DirectionFit, FittedModel, read_netcdf
from .kde import KDEModel, bandwidth, fit_kde
from .mixture import MixtureSpec, likelihood_model, mixture_distribution, spec_for_data
from .site import SiteFit, load_site_fit, save_site_fit, site_fit_of, with_site_fit
from .table import predictive_table, to_table

#: The shipped model: fitted on a SIMULATED (synthetic) VLM / Ecoflex 00-10 campaign.
DEFAULT_MODEL = "synthetic_vlm_ecoflex_v1.nc"
#: The shipped site effect of its longitudinal sweeps (a simulated sites x repeats
#: campaign, ``fitting.site``).
DEFAULT_SITE_EFFECT = "site_effect_v1.json"
#: The shipped (model, site effect) files of each longitudinal zero point
#: (``jaxpalp.grid.ZERO_POINTS``; the same lateral fit), by :func:`load_default` /
#: :func:`load_default_site_fit`.
SHIPPED = {
    "start": (DEFAULT_MODEL, DEFAULT_SITE_EFFECT),
    "nodule": ("synthetic_vlm_ecoflex_zero_nodule_v1.nc", "site_effect_zero_nodule_v1.json"),
}
#: The shipped peak-width term of each zero point (``models.width``; the site effect's
#: simulated sites x repeats campaign), by :func:`load_default_width_fit`.
SHIPPED_WIDTH = {"start": "peak_width_v1.json", "nodule": "peak_width_zero_nodule_v1.json"}

__all__ = [
    "DEFAULT_MODEL",
    "DEFAULT_SITE_EFFECT",
    "SHIPPED",
    "DIRECTIONS",
    "SCHEMA",
    "SCHEMA_VERSION",
    "Calibration",
    "DirectionFit",
    "FittedModel",
    "KDEModel",
    "MixtureSpec",
    "SiteFit",
    "bandwidth",
    "default_site_effect",
    "default_tables",
    "fit_kde",
    "likelihood_model",
    "load_default",
    "load_default_site_fit",
    "load_default_width_fit",
    "load_site_fit",
    "mixture_distribution",
    "predictive_table",
    "read_netcdf",
    "save_site_fit",
    "site_fit_of",
    "spec_for_data",
    "to_table",
    "validate",
    "with_site_fit",
]


def _shipped(zero: str, which: int) -> str:
    if zero not in ZERO_POINTS:
        raise ValueError(f"zero: expected one of {tuple(ZERO_POINTS)}, got {zero!r}")
    return SHIPPED[zero][which]


def load_default(zero: str = "start") -> FittedModel:
    """The shipped fitted model (synthetic: fitted on simulated sweeps, not measured) of
    the longitudinal zero reference ``zero`` (``jaxpalp.grid.ZERO_POINTS``)."""
    ref = resources.files("models") / "data" / _shipped(zero, 0)
    with resources.as_file(ref) as p:
        return read_netcdf(p)


def default_tables(grid: Grid | None = None, zero: str = "start") -> dict[str, MixtureTable]:
    """The shipped model's sensor tables by direction on ``grid`` (default: its own grid,
    ``Grid.paper()``), ready for ``jaxpalp.Controller``; ``zero``: the longitudinal zero
    reference (``jaxpalp.grid.ZERO_POINTS``)."""
    model = load_default(zero)
    grid = model.grid if grid is None else grid
    return {d: to_table(model, grid, d) for d in DIRECTIONS}


def load_default_site_fit(zero: str = "start") -> SiteFit:
    """The shipped site effect of the longitudinal sweeps (synthetic, like the model) of the
    zero reference ``zero``."""
    ref = resources.files("models") / "data" / _shipped(zero, 1)
    with resources.as_file(ref) as p:
        return load_site_fit(p)


def load_default_width_fit(zero: str = "start"):
    """The shipped peak-width term (``models.width.WidthFit``, synthetic) of the zero
    reference ``zero``."""
    from .width import load_width_fit

    _shipped(zero, 1)  # the zero reference checked
    ref = resources.files("models") / "data" / SHIPPED_WIDTH[zero]
    with resources.as_file(ref) as p:
        return load_width_fit(p)


def default_site_effect(grid: Grid | None = None, table: MixtureTable | None = None,
                        zero: str = "start"):
    """The shipped site effect on ``grid`` (default ``Grid.paper()``) as the controller's
    ``site`` (``jaxpalp.site.SiteEffect``), for the longitudinal ``table`` (default: the
    shipped model's of the same zero reference)."""
    grid = load_default(zero).grid if grid is None else grid
    table = default_tables(grid, zero)["longitudinal"] if table is None else table
    return load_default_site_fit(zero).site_effect(table, grid.depths, grid.stiffnesses)

# the covariate-conditioned likelihood (models.covariate)
from .covariate import COVARIATES, CovariateSpec, covariate_model  # noqa: E402

__all__ += ["COVARIATES", "CovariateSpec", "covariate_model"]
