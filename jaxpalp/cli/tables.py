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


#: What a session says when its model file has no site effect of its own.
NO_SITE_EFFECT = (
    "{path} has no site effect: repeated longitudinal sweeps of one line are taken as "
    "independent, so the depth belief is over-confident. Fit one from repeated lines "
    "(jaxpalp calibrate --protocol sites:S,R, then jaxpalp fit), carry one with jaxpalp "
    "transfer from a model that has one, or pass --site-effect FILE.")


def site_fit(choice: str, shipped_model: bool, zero: str = "start",
             model_path: str | None = None):
    """The ``--site-effect`` choice as a ``models.SiteFit`` or None.

    "default": the site effect that belongs to the tables: the shipped fit of the zero
    reference with the shipped model; a model file's own (``models.site_fit_of``: fitted by
    ``jaxpalp fit`` on a ``sites:S,R`` campaign, or carried by ``jaxpalp transfer``), or
    none with a warning on stderr where it has none; none with other tables. "none"; or a
    site-effect file (``models.load_site_fit``).
    """
    import sys

    import models

    if choice == "none":
        return None
    if choice != "default":
        return models.load_site_fit(choice)
    if model_path is not None:
        own = models.site_fit_of(models.read_netcdf(model_path), model_path)
        if own is None:
            print("jaxpalp: " + NO_SITE_EFFECT.format(path=model_path), file=sys.stderr)
        return own
    return models.load_default_site_fit(zero) if shipped_model else None


def controller_site(choice: str, tables: Tables, zero: str = "start"):
    """The controller's ``site`` (``jaxpalp.site.SiteEffect`` or None) of a ``--site-effect``
    choice for the loaded tables (:func:`site_fit`)."""
    fit = site_fit(choice, tables.source.get("source") == "models.default_tables",
                   tables.source.get("zero", zero), tables.source.get("path"))
    return None if fit is None else _site_effect(fit, tables)


def _site_effect(fit, tables: Tables):
    g = tables.grid
    return fit.site_effect(tables.tables["longitudinal"], g.depths, g.stiffnesses)


def controller_terms(choice: str, tables: Tables, zero: str = "start", own=None) -> dict:
    """The controller's keyword arguments that belong to the loaded tables:

    - ``site``: the site effect of the ``--site-effect`` choice (:func:`site_fit`);
    - ``width``: with the tables' own site effect ("default"), the peak-width term that
      belongs to them (``jaxpalp.width.WidthEffect``: the shipped one with the shipped
      model, a ``--model`` file's own from ``jaxpalp fit`` on a ``sites:S,R`` campaign
      with peak widths); else None;
    - ``x_offset``: the longitudinal peak's offset of the model's position fit
      (``models.position``; the shipped one with the shipped model), None without one.

    The model file (or the shipped model) is read once for both of its blocks, or not at
    all where ``own`` is its :func:`own_model` already read.
    """
    from models.position import position_fit_of
    from models.width import width_fit_of

    shipped = tables.source.get("source") == "models.default_tables"
    zero = tables.source.get("zero", zero)
    fit = site_fit(choice, shipped, zero, tables.source.get("path"))
    model, where = own_model(tables, zero) if own is None else own
    g = tables.grid
    site = width = x_offset = None
    if model is not None:
        pf = position_fit_of(model, where)
        x_offset = None if pf is None else pf.offset_on(g.depths, g.stiffnesses)
    if fit is not None:
        site = _site_effect(fit, tables)
        wf = width_fit_of(model, where) if model is not None and choice == "default" else None
        if wf is not None:
            width = wf.width_effect(fit, g.depths, g.stiffnesses)
    return {"site": site, "width": width, "x_offset": x_offset}


def signal_params_for(tables: Tables, zero: str = "start", own=None):
    """The signal pipeline's parameters that belong to the loaded tables: the default
    ``SignalParams`` with the model's lateral tactile bias curve
    (``models.position.PositionFit.tactile_correction``; the shipped one with the shipped
    model), or None where the model has none (the default pipeline). ``own``: the
    model's :func:`own_model` already read (else it is read here)."""
    from jaxpalp.signal import SignalParams
    from models.position import position_fit_of

    model, where = own_model(tables, tables.source.get("zero", zero)) if own is None else own
    pf = None if model is None else position_fit_of(model, where)
    c = () if pf is None else pf.tactile_correction()
    return SignalParams(tactile_x_correction=c) if c else None


def own_model(tables: Tables, zero: str = "start"):
    """(the fitted model the tables come from, its name): a model file's, the shipped one
    of the zero reference (the tables' own where they record it), or (None, "") for other
    tables."""
    import models

    zero = tables.source.get("zero", zero)
    path = tables.source.get("path")
    if path is not None:
        return models.read_netcdf(path), path
    if tables.source.get("source") == "models.default_tables":
        return models.load_default(zero), models.SHIPPED[zero][0]
    return None, ""


#: ``--longitudinal-zero auto``: the measured best protocol where the model was calibrated
#: so (the shipped model: the zero found over the nodule), else the protocol the lab's model
#: was calibrated with (``jaxpalp calibrate --longitudinal-zero``, recorded by ``fit``).
AUTO_ZERO = "auto"


def resolve_zero(choice: str | None, shipped_model: bool, model_path: str | None = None) -> str:
    """The zero reference (``jaxpalp.grid.ZERO_POINTS``) of a ``--longitudinal-zero``
    choice: "auto" (:data:`AUTO_ZERO`) is "nodule" with the shipped fitted model, the one
    the model file at ``model_path`` was calibrated with (:func:`model_zero`) with a lab's
    model, and "start" otherwise; any other choice is itself."""
    if choice in (None, AUTO_ZERO):
        if shipped_model:
            return "nodule"
        return model_zero(model_path) if model_path is not None else "start"
    return choice


def model_zero(path: str, model=None) -> str:
    """The longitudinal zero a fitted model file was calibrated with: its
    ``fit_info["longitudinal_zero"]`` (``jaxpalp fit`` records a campaign's
    ``calibrate --longitudinal-zero``), "start" where it says none; ``model``: the file's
    model, read already (else it is read)."""
    import models
    from jaxpalp.grid import ZERO_POINTS

    model = models.read_netcdf(path) if model is None else model
    zero = (model.meta.get("fit_info") or {}).get("longitudinal_zero", "start")
    if zero not in ZERO_POINTS:
        raise ValueError(f"{path}: fit_info.longitudinal_zero: expected one of "
                         f"{tuple(ZERO_POINTS)}, got {zero!r}")
    return zero


def add_zero_argument(p, auto: bool = False) -> None:
    """The ``--longitudinal-zero`` option (``jaxpalp.grid.ZERO_POINTS``; with ``auto``
    also "auto", the default: :func:`resolve_zero`)."""
    from jaxpalp.grid import ZERO_POINTS

    if auto:
        p.add_argument("--longitudinal-zero", choices=(AUTO_ZERO, *ZERO_POINTS),
                       default=AUTO_ZERO,
                       help="where longitudinal sweeps detect their zero indentation: auto "
                            "(default): over the nodule estimate (the line's middle; the "
                            "most accurate protocol measured) with the shipped model, which "
                            "is calibrated so, and at the sweep's start with --model (as "
                            "jaxpalp calibrate finds it); start: the paper's; nodule; picks "
                            "the shipped model and site effect calibrated so")
        return
    p.add_argument("--longitudinal-zero", choices=tuple(ZERO_POINTS), default="start",
                   help="where longitudinal sweeps detect their zero indentation: at the "
                        "sweep's start (the paper's, default) or over the nodule estimate "
                        "(the line's middle); picks the shipped model and site effect "
                        "calibrated so")


def add_site_argument(p, what: str) -> None:
    """The ``--site-effect`` option (evaluate, palpate, demo)."""
    p.add_argument("--site-effect", default="default", metavar="default|none|FILE",
                   help="the site effect of repeated longitudinal sweeps (jaxpalp.site): the "
                        "one that belongs to the model (default: the shipped model's, or "
                        "the --model file's own), none, or a site-effect JSON file; "
                        f"{what}")


def shipped_controller(**options):
    """The controller of the shipped fitted model calibrated with the longitudinal zero
    found over the nodule (``--longitudinal-zero auto``), with its site effect, peak-width
    term and x offset and the "eig" rule; ``options``: more of the controller's keyword
    arguments (``jaxpalp palpate`` with no option adds
    ``jaxpalp.controller.DETECTION_DEFAULTS``)."""
    from jaxpalp.controller import Controller

    zero = resolve_zero(AUTO_ZERO, True)
    t = load_tables("fitted", zero=zero)
    return Controller(t.grid, t.tables["lateral"], t.tables["longitudinal"], rule="eig",
                      **controller_terms("default", t, zero), **options)


def survey_depth_controller():
    """The controller of a survey's depth phase (:mod:`jaxpalp.survey.depth`): the one
    ``jaxpalp palpate`` runs with no option, :func:`shipped_controller` with
    ``jaxpalp.controller.DETECTION_DEFAULTS`` (the phase sweeps longitudinally only, so of
    those options its ambiguity waiver is the one that acts)."""
    from jaxpalp.controller import DETECTION_DEFAULTS

    return shipped_controller(**DETECTION_DEFAULTS)
