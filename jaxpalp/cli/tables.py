"""The controller's sensor tables for a subcommand: the one place the CLI loads them.

``demo``, ``palpate`` and ``rig-server`` all call :func:`load_tables`: the shipped fitted
model (``models.default_tables``), the shipped synthetic closed-form tables
(``jaxpalp.io.load_synthetic_tables``), or a fitted model file (``--model MODEL.nc``).
"""

from __future__ import annotations

from typing import NamedTuple

#: ``--tables`` choices.
TABLE_SOURCES = ("fitted", "synthetic")


class Tables(NamedTuple):
    """The controller's grid and likelihood tables, and where they came from.

    Attributes:
        grid: a ``jaxpalp.Grid``.
        tables: {"lateral": MixtureTable, "longitudinal": MixtureTable} on ``grid``.
        label: a sentence for the user ("the shipped SYNTHETIC closed-form tables ...").
        source: the run-log record of the choice: {"source": "models.default_tables"},
            {"source": "synthetic"} or {"source": "model", "path": MODEL.nc}.
    """

    grid: object
    tables: dict
    label: str
    source: dict


def load_tables(which: str = "fitted", model_path: str | None = None,
                zero: str = "start") -> Tables:
    """The sensor tables of ``which`` ("fitted" or "synthetic"), or of ``model_path``.

    ``zero``: with the shipped fitted model, the one calibrated with the longitudinal zero
    found there (``jaxpalp.grid.ZERO_POINTS``).

    Args:
        which: "fitted", the shipped model fitted on the simulator, or "synthetic", the
            shipped closed-form tables; ignored when ``model_path`` is given.
        model_path: a fitted likelihood model (netCDF, ``fitting.save``), converted with
            ``models.to_table`` on its own grid (``Grid.paper()`` if it has none).

    Raises:
        ValueError: ``which`` is not one of :data:`TABLE_SOURCES`.
    """
    from jaxpalp.grid import DIRECTIONS, Grid

    if model_path is not None:
        import models  # composition root: the CLI wires the packages together

        fitted = models.read_netcdf(model_path)
        grid = getattr(fitted, "grid", None) or Grid.paper()
        tables = {d: models.to_table(fitted, grid, d) for d in DIRECTIONS}
        return Tables(grid, tables, f"the fitted model {model_path}",
                      {"source": "model", "path": model_path})
    if which == "fitted":
        import models

        grid = Grid.paper()
        source = {"source": "models.default_tables"}
        if zero != "start":
            source["zero"] = zero
        return Tables(grid, models.default_tables(grid, zero),
                      f"the shipped fitted model {models.SHIPPED[zero][0]} (fitted on a "
                      "SIMULATED campaign)", source)
    if which == "synthetic":
        from jaxpalp.io import load_synthetic_tables

        grid, tables, _ = load_synthetic_tables()
        return Tables(grid, tables, "the shipped SYNTHETIC closed-form tables (not measured "
                      "data)", {"source": "synthetic"})
    raise ValueError(f"--tables: expected 'fitted' or 'synthetic', got {which!r}")


def site_fit(choice: str, shipped_model: bool, zero: str = "start"):
    """The ``--site-effect`` choice as a ``models.SiteFit`` or None: "default" (the shipped
    fit of the zero reference, with the shipped model only: it belongs to that model's
    campaign), "none", or a site-effect file (``models.load_site_fit``)."""
    import models

    if choice == "none" or (choice == "default" and not shipped_model):
        return None
    if choice == "default":
        return models.load_default_site_fit(zero)
    return models.load_site_fit(choice)


def controller_site(choice: str, tables: Tables, zero: str = "start"):
    """The controller's ``site`` (``jaxpalp.site.SiteEffect`` or None) of a ``--site-effect``
    choice for the loaded tables (the shipped fit only with the shipped fitted model)."""
    fit = site_fit(choice, tables.source.get("source") == "models.default_tables",
                   tables.source.get("zero", zero))
    if fit is None:
        return None
    return fit.site_effect(tables.tables["longitudinal"], tables.grid.depths,
                           tables.grid.stiffnesses)


def add_zero_argument(p) -> None:
    """The ``--longitudinal-zero`` option (``jaxpalp.grid.ZERO_POINTS``)."""
    from jaxpalp.grid import ZERO_POINTS

    p.add_argument("--longitudinal-zero", choices=tuple(ZERO_POINTS), default="start",
                   help="where longitudinal sweeps detect their zero indentation: at the "
                        "sweep's start (the paper's, default) or over the nodule estimate "
                        "(the line's middle); picks the shipped model and site effect "
                        "calibrated so")


def add_site_argument(p, what: str) -> None:
    """The ``--site-effect`` option (evaluate, palpate, demo)."""
    p.add_argument("--site-effect", default="default", metavar="default|none|FILE",
                   help="the site effect of repeated longitudinal sweeps (jaxpalp.site): the "
                        "shipped fit (default; with the shipped model only), none, or a "
                        f"site-effect JSON file; {what}")
