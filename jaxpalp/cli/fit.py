"""``jaxpalp fit``: fit likelihood models on a calibration and save them (netCDF).

``jaxpalp fit CALIBRATION --out MODEL.nc [--method svi|nuts]`` where CALIBRATION is a
tidy CSV (``direction,stiffness_nm_per_rad,depth_mm,prominence_n``, empty depth = no
nodule) or a campaign netCDF; the fitting itself is :func:`fitting.fit_svi` /
:func:`fitting.fit_nuts`.

The site effect (:mod:`models.site`): a campaign with repeated longitudinal lines (``jaxpalp
calibrate --protocol sites:S,R``, S, R >= 2) also gets its site effect fitted from those
repeats (:func:`fitting.site.fit_campaign_site_effect`) and stored in the model file, where
``palpate --model`` finds it; ``--site-effect none`` skips it. Without such repeats (a CSV,
or the paper's protocol) the model has none, and the command says how to get one.

``jaxpalp fit --offsets CAMPAIGN.nc --out OFFSETS.nc`` fits the survey's offset model
instead (:func:`models.offset.fit_offset_table`, schema ``jaxpalp.offset_model``, what
``jaxpalp survey --model`` takes) from an offset campaign's windows (``jaxpalp calibrate
--protocol offsets --out CAMPAIGN.nc``, schema ``jaxpalp.offset_campaign``).
"""

from __future__ import annotations

HELP = "fit likelihood models on a calibration (CSV or campaign .nc), or an offset model"


def _fit_offsets(args) -> int:
    """``--offsets``: the offset table of an offset campaign, saved; one line per
    direction."""
    from jaxpalp.grid import DIRECTIONS
    from jaxpalp.sim.offset_campaign import load_offset_observations
    from models.offset import fit_offset_table, save_offset_table

    if args.calibration is not None:
        raise ValueError(f"--offsets: fits the offset campaign alone; got a CALIBRATION "
                         f"{args.calibration!r} as well (drop it)")
    obs = load_offset_observations(args.offsets)
    table = fit_offset_table(obs, meta={"source": f"jaxpalp fit --offsets {args.offsets}"})
    save_offset_table(table, args.out)
    for d in DIRECTIONS:
        u = table.offsets_mm[d]
        print(f"{d}: {int((obs.direction == DIRECTIONS.index(d)).sum())} windows, "
              f"{table.stiffnesses.size} stiffness level(s), depths "
              f"{', '.join(f'{v:g}' for v in table.depths_mm)} mm, {u.size} offsets "
              f"{u.min():g} .. {u.max():g} mm")
    print(f"saved {args.out} (schema jaxpalp.offset_model: jaxpalp survey --model)")
    return 0


def run(args) -> int:
    """``jaxpalp fit``: fit, save, and print one line per direction."""
    if args.offsets is not None:
        return _fit_offsets(args)
    if args.calibration is None:
        raise ValueError("CALIBRATION: expected a calibration CSV or campaign netCDF (or "
                         "--offsets CAMPAIGN.nc)")
    from fitting import data, diagnostics, persist
    from fitting.config import FIT_NUTS, FIT_SVI
    from fitting.nuts import fit_nuts
    from fitting.svi import fit_svi
    from models.mixture import DEFAULT_FAMILY

    cal = data.load_calibration(args.calibration)
    for note in cal.exclusions:
        print(f"jaxpalp fit: {note}")
    common = dict(
        family=args.family or DEFAULT_FAMILY, depth_degree=args.depth_degree,
        stiffness_degree=args.stiffness_degree, seed=args.seed, name=args.name or "",
        description=f"fitted by jaxpalp fit --method {args.method} on {args.calibration}",
    )
    # each method keeps its own default where the flag is not given (SVI 3 components,
    # NUTS 2: a third component is weakly identified and leaves NUTS chains on ridges)
    if args.components is not None:
        common["n_components"] = args.components
    def given(**kw):
        return {k: v for k, v in kw.items() if v is not None}

    if args.method == "svi":
        model = fit_svi(cal, svi=FIT_SVI.replace(**given(max_steps=args.steps)), **common)
    else:
        nuts = FIT_NUTS.replace(**given(num_warmup=args.warmup, num_samples=args.samples,
                                        num_chains=args.chains))
        model = fit_nuts(cal, nuts=nuts, **common)
    zero = campaign_zero(args.calibration)
    if zero != "start":  # palpate --longitudinal-zero auto takes it from the model file
        model.meta["fit_info"] = {**model.meta.get("fit_info", {}), "longitudinal_zero": zero}
    site_note = position_note = None
    ds = _campaign(args.calibration)  # None for a CSV: no lines, no nodule positions
    if ds is None:
        site_note = NO_SITE_EFFECT if getattr(args, "site_effect", "auto") != "none" else None
    else:
        if getattr(args, "site_effect", "auto") != "none":
            model, site_note = _with_site_effect(model, ds, args)
        model, position_note = _with_position(model, ds, args)
    persist.save(model, args.out)
    score = diagnostics.mean_log_predictive_density(model, cal)
    for d, fit in model.fits.items():
        info = model.meta["fit_info"][d]
        line = (f"{d}: {fit.spec.family} x {fit.spec.n_components}, {info['n_obs']} rows, "
                f"in-sample mean log density {score[d]:.4f} nats/obs")
        if args.method == "svi":
            line += f", {info['steps']} steps, converged={info['converged']}"
        else:
            conv = diagnostics.convergence(model)[d]
            line += (f", R-hat max {conv['rhat_max']:.4f}, ESS bulk min "
                     f"{conv['ess_bulk_min']:.0f}, {info['divergences']} divergences")
        print(line)
    for note in (site_note, position_note):
        if note:
            print(note)
    print(f"saved {args.out}")
    return 0


#: What ``fit`` says when the calibration has no repeated lines for the site effect.
NO_SITE_EFFECT = ("no site effect fitted: the calibration has no repeated longitudinal lines "
                  "(jaxpalp calibrate --protocol sites:S,R, S and R >= 2, makes them); "
                  "palpate --model will treat repeated sweeps of one line as independent")


#: Fewer lines per condition than this, and ``fit`` warns that the site effect and the
#: peak-width term are loosely determined.
FEW_SITES = 4
#: What ``fit`` says then (or when the width fit had divergences).
FEW_LINES = ("warning: {n} lines per condition determine the site effect and the peak-width "
             "curve loosely (or the sampler diverged): measured on the simulator, a sites:2,2 "
             "campaign's model read nodules between the calibrated depths 0.3-0.5 mm shallow "
             "with 90 % intervals that missed them; calibrate more lines (sites:5,5)")


def campaign_zero(path, unknown: str | None = "start") -> str | None:
    """Where the longitudinal sweeps of the calibration at ``path`` found their zero
    (``jaxpalp.grid.ZERO_POINTS``; the campaign's ``longitudinal_zero`` attribute, which
    ``jaxpalp calibrate --longitudinal-zero`` writes; "start" for a campaign without it);
    ``unknown`` for a CSV, which does not say.

    Raises:
        ValueError: an attribute outside ``ZERO_POINTS``.
    """
    from pathlib import Path

    from jaxpalp.grid import ZERO_POINTS

    if Path(path).suffix.lower() not in (".nc", ".nc4", ".h5"):
        return unknown
    import xarray as xr

    with xr.open_dataset(path, engine="h5netcdf") as ds:
        zero = str(ds.attrs.get("longitudinal_zero", "start"))
    if zero not in ZERO_POINTS:
        raise ValueError(f"{path}: attrs.longitudinal_zero: expected one of "
                         f"{tuple(ZERO_POINTS)}, got {zero!r}")
    return zero


def _campaign(path):
    """The campaign Dataset of a netCDF calibration, loaded once (None for a CSV)."""
    from pathlib import Path

    import xarray as xr

    if Path(path).suffix.lower() not in (".nc", ".nc4", ".h5"):
        return None
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        return ds.load()


def _by_depth(depths_mm, values, digits: int) -> str:
    """'2 mm 0.72, 4 mm 0.52': a value per condition."""
    return ", ".join(f"{d:g} mm {v:.{digits}f}" for d, v in zip(depths_mm, values, strict=True))


def _with_site_effect(model, ds, args):
    """The model with the site effect and the peak-width term of the campaign's repeats,
    and a line saying what was fitted (or why nothing was)."""
    import dataclasses

    import numpy as np

    from fitting.site import curve_variance, fit_campaign_site_effect
    from fitting.width import fit_campaign_width
    from models.site import with_site_fit
    from models.width import with_width_fit

    fit = fit_campaign_site_effect(ds, seed=args.seed)
    if fit is None:
        return model, NO_SITE_EFFECT
    # the fitted curve's own posterior uncertainty, shared by a session's sweeps
    fit = dataclasses.replace(fit, curve_var=curve_variance(model, fit))
    width = fit_campaign_width(ds, model, fit, seed=args.seed)
    design = fit.meta["design"]
    line = (f"site effect (longitudinal): {design['n_sites']} lines x {design['n_repeats']} "
            f"repeats per condition, between-site sd of log F "
            + ", ".join(f"{'none' if np.isnan(d) else f'{d:g} mm'} {s:.3f}"
                        for d, s in zip(fit.depths_mm, fit.sigma, strict=True))
            + f", the curve's own sd up to {float(np.sqrt(np.max(fit.curve_var))):.3f}"
            + f" ({fit.meta.get('divergences', 0)} divergences)")
    how = f"fitted by jaxpalp fit on {args.calibration}"
    if width is None:
        line += ("\nno peak-width term fitted: the campaign's sweeps have no peak_width_mm "
                 "(palpate --model uses the prominence alone)")
    else:
        line += (f"\npeak width (longitudinal): {width.meta['design']['n_lines']} lines, "
                 f"share of the site factor {_by_depth(width.depths_mm, width.gamma, 3)}, "
                 f"line sd {_by_depth(width.depths_mm, width.line_sd, 4)} "
                 f"(the curve's own sd up to {float(np.sqrt(np.max(width.shift_var))):.4f}), "
                 f"within sd {float(np.max(width.within_sd)):.4f} of log W "
                 f"({width.meta.get('divergences', 0)} divergences)")
        if design["n_sites"] < FEW_SITES or width.meta.get("divergences", 0):
            line += "\n" + FEW_LINES.format(n=design["n_sites"])
    return with_width_fit(with_site_fit(model, fit, how), width, how), line


def _with_position(model, ds, args):
    """The model with the longitudinal peak's x offset of a campaign whose nodule
    positions are known (``nodule_x_mm``, ``fitting.position``), and a line saying so."""
    import numpy as np

    from fitting.position import fit_campaign_position
    from models.position import with_position_fit

    fit = fit_campaign_position(ds)
    if fit is None:
        return model, ("no position offset fitted: the campaign has no nodule_x_mm (its "
                       "sweeps' nodule positions) or too few longitudinal sweeps")
    line = (f"position (longitudinal peak x - nodule x): {np.min(fit.x_offset_mm):+.2f} to "
            f"{np.max(fit.x_offset_mm):+.2f} mm over the conditions and stiffnesses, sd "
            f"{np.median(fit.x_sd_mm):.2f} mm")
    if fit.tactile_u_mm is not None:
        line += (f"; lateral tactile x bias {np.min(fit.tactile_error_mm):+.2f} to "
                 f"{np.max(fit.tactile_error_mm):+.2f} mm over {fit.tactile_u_mm.size} shifts "
                 "(palpate corrects it)")
    return with_position_fit(model, fit, f"fitted by jaxpalp fit on {args.calibration}"), line


def add_arguments(p) -> None:
    """The ``fit`` options."""
    from jaxpalp.families import FAMILIES

    p.description = __doc__.splitlines()[0]
    p.add_argument("calibration", metavar="CALIBRATION", nargs="?", default=None,
                   help="tidy CSV (direction,stiffness_nm_per_rad,depth_mm,prominence_n) "
                        "or campaign netCDF")
    p.add_argument("--offsets", default=None, metavar="CAMPAIGN.nc",
                   help="fit the survey's offset model (schema jaxpalp.offset_model) from "
                        "an offset campaign (calibrate --protocol offsets --out) instead")
    p.add_argument("--out", required=True, metavar="MODEL.nc", help="where to save the model")
    p.add_argument("--method", choices=("svi", "nuts"), default="svi")
    p.add_argument("--family", choices=FAMILIES, default=None,
                   help="component family (default: models.mixture.DEFAULT_FAMILY, the "
                        "truncated normal)")
    p.add_argument("--components", type=int, default=None,
                   help="mixture components (default: 3 for SVI, 2 for NUTS)")
    p.add_argument("--depth-degree", type=int, default=3)
    p.add_argument("--stiffness-degree", type=int, default=3)
    # defaults: fitting.config.FIT_SVI / FIT_NUTS, but 500 NUTS draws per chain
    p.add_argument("--steps", type=int, default=None, help="SVI step budget (default 6000)")
    p.add_argument("--warmup", type=int, default=None,
                   help="NUTS warm-up per chain (default 200)")
    p.add_argument("--samples", type=int, default=500, help="NUTS draws per chain")
    p.add_argument("--chains", type=int, default=None, help="NUTS chains (default 4)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--name", default=None, help="model name recorded in the file")
    p.add_argument("--site-effect", choices=("auto", "none"), default="auto",
                   help="auto (default): fit the site effect of repeated longitudinal sweeps "
                        "where the campaign has repeated lines (calibrate --protocol "
                        "sites:S,R) and store it in the model; none: skip it")
