"""``jaxpalp make-default``: regenerate the shipped model (``models/data/`` default file).

``jaxpalp make-default CAMPAIGN.nc [--method svi|nuts]`` (or ``python -m
jaxpalp.cli.make_default``) fits the default mixture (``fitting.fit_svi``'s defaults:
truncated-normal components) on a campaign file and saves it as the package's default
model: by SVI (mean-field guide, 400 draws; the shipped file) or by NUTS (4 chains x 500
draws after 500 warm-up, every 5th draw kept; the file stays well under 2 MB). The
shipped file was fitted on the simulated VLM / Ecoflex 00-10 campaign
(``jaxpalp.sim.campaign`` with ``PRNGKey(0)``): it is SYNTHETIC, not measured.

``jaxpalp make-default --site-effect`` regenerates the shipped site effect of the
longitudinal sweeps instead (``models/data/site_effect_v1.json``): a simulated sites x
repeats campaign (``fitting.site.sites_campaign``, 8 sites x 5 repeats x 15 stiffnesses x
5 conditions, key 7) fitted with NUTS (``fitting.site.fit_site_effect``).

``jaxpalp make-default --peak-width`` regenerates the shipped peak-width term
(``models/data/peak_width_v1.json``, ``peak_width_zero_nodule_v1.json`` with
``--longitudinal-zero nodule``): a larger campaign of the same kind (same key, 24 sites:
the line residual's sd tau is one number over the lines, and 8 sites' 32 lines put it a
fifth above what fresh simulated lines show), fitted with NUTS (``fitting.width.fit_width``)
with each line's dF measured from the shipped curve (``fitting.width.log_f_reference``).

``jaxpalp make-default --position`` writes the longitudinal peak's x offset and the lateral
tactile bias curve (``models.position``) into the shipped model of ``--longitudinal-zero``:
its simulated campaign (``PRNGKey(0)``, the protocol of that zero; the campaign knows
every nodule's x), by ``fitting.position.fit_campaign_position``.

The shipped model files carry their site effect and peak-width term in their ``fit_info``
(``models.site``, ``models.width``), as a lab's own model does: ``jaxpalp make-default
--embed-site-effect`` writes the shipped files into them (and every regeneration into the
package does it too).
"""

from __future__ import annotations

HELP = "regenerate the shipped default model from a campaign netCDF"

#: Keep every THIN-th NUTS draw of each chain.
THIN = 5


def thin(model, every: int = THIN):
    """The ``models.FittedModel`` with every ``every``-th draw of each chain."""
    from models import FittedModel
    from models.fitted import DirectionFit

    fits = {
        d: DirectionFit(f.spec, {k: v[:, ::every] for k, v in f.draws.items()}, f.n_obs)
        for d, f in model.fits.items()
    }
    return FittedModel(fits, model.method, model.grid, model.meta)


#: Sites of the shipped site effect's and peak-width term's campaigns (module docstring).
SITE_SITES, WIDTH_SITES = 8, 24


def _sites_source(args, zero_mm: float) -> str:
    return (f"fitting.site.sites_campaign(jax.random.key({args.seed}), n_sites={args.sites}, "
            f"n_repeats={args.repeats}, zero_along_mm={zero_mm:g}): the simulator's Ecoflex "
            "00-10 phantom, 15 stiffnesses x 5 conditions, longitudinal, through "
            "jaxpalp.signal (SYNTHETIC)")


def run_peak_width(args) -> int:
    """Simulate the site effect's sites x repeats campaign, fit the peak-width term, save
    it (and embed it in the shipped models)."""
    from importlib import resources

    import jax
    import numpy as np

    from fitting.site import sites_campaign
    from fitting.width import fit_width, log_f_reference
    from jaxpalp.grid import PAPER_STIFFNESSES
    from models import SHIPPED_WIDTH, load_default
    from models.site import site_fit_of
    from models.width import save_width_fit

    zero_mm = _zero_along_mm(args.longitudinal_zero)
    args.sites = WIDTH_SITES if args.sites is None else args.sites
    prom, depths, widths = sites_campaign(jax.random.key(args.seed), n_sites=args.sites,
                                          n_repeats=args.repeats, progress=True,
                                          zero_along_mm=zero_mm, with_width=True)
    # each line's dF from the shipped curve (fitted on another campaign) and site effect
    model = load_default(args.longitudinal_zero)
    ref = log_f_reference(model, site_fit_of(model, "shipped model"), depths,
                          PAPER_STIFFNESSES)
    fit = fit_width(widths, prom, depths, PAPER_STIFFNESSES, log_f_ref=ref)
    fit.meta["source"] = _sites_source(args, zero_mm)
    fit.meta["line_df_from"] = "the shipped model's curve at site node 0"
    print(f"peak width: gamma {[round(float(v), 3) for v in fit.gamma]}, line sd "
          f"{[round(float(v), 4) for v in fit.line_sd]}, the curve's own "
          f"sd {[round(float(v), 4) for v in np.sqrt(fit.shift_var)]}, within sd "
          f"{[round(float(v), 4) for v in fit.within_sd]}")
    out = args.out or str(resources.files("models") / "data"
                          / SHIPPED_WIDTH[args.longitudinal_zero])
    save_width_fit(fit, out)
    print(f"saved {out}")
    return run_embed(args) if args.out is None else 0


def run_position(args) -> int:
    """Simulate the shipped model's campaign, fit the x offset and the tactile bias curve,
    write them into the shipped model file of the zero reference (and the covariate model
    with "start")."""
    from importlib import resources

    import jax

    from fitting.position import fit_campaign_position
    from fitting.transfer.covariate import DEFAULT_COVARIATE_MODEL
    from jaxpalp.sim import campaign
    from models import SHIPPED, read_netcdf
    from models.fitted import write_netcdf
    from models.position import with_position_fit

    zero_mm = _zero_along_mm(args.longitudinal_zero)
    ds = campaign(jax.random.key(0), progress=True,
                  protocol_overrides={"lateral": {},
                                      "longitudinal": {"zero_along_mm": zero_mm}}).dataset
    fit = fit_campaign_position(ds)
    fit.meta["source"] = (f"jaxpalp.sim.campaign(PRNGKey(0)), zero_along_mm={zero_mm:g} "
                          "(SYNTHETIC)")
    print("x offset by (condition, stiffness) range", float(fit.x_offset_mm.min()),
          float(fit.x_offset_mm.max()))
    print("tactile bias curve (u mm, error mm):", fit.tactile_correction())
    data = resources.files("models") / "data"
    files = [SHIPPED[args.longitudinal_zero][0]]
    if args.longitudinal_zero == "start":
        files.append(DEFAULT_COVARIATE_MODEL)
    for name in files:
        path = str(data / name)
        write_netcdf(with_position_fit(read_netcdf(path), fit, "the shipped model's "
                                       "simulated campaign"), path)
        print(f"wrote the position offset into {path}")
    return 0


def run_site_effect(args) -> int:
    """Simulate the sites x repeats campaign, fit the site effect, save it."""
    from importlib import resources

    import jax

    from fitting.site import anova_site_sd, fit_site_effect, sites_campaign
    from jaxpalp.grid import PAPER_STIFFNESSES
    from models import SHIPPED, save_site_fit

    zero_mm = _zero_along_mm(args.longitudinal_zero)
    args.sites = SITE_SITES if args.sites is None else args.sites
    prom, depths = sites_campaign(jax.random.key(args.seed), n_sites=args.sites,
                                  n_repeats=args.repeats, progress=True, zero_along_mm=zero_mm)
    fit = fit_site_effect(prom, depths, PAPER_STIFFNESSES)
    between, _ = anova_site_sd(prom)
    fit.meta["source"] = _sites_source(args, zero_mm)
    fit.meta["anova_between_sd"] = [float(v) for v in between]
    print("sigma by condition", [round(float(v), 4) for v in fit.sigma],
          "(ANOVA reference", [round(float(v), 4) for v in between], ")")
    out = args.out or str(resources.files("models") / "data" / SHIPPED[args.longitudinal_zero][1])
    save_site_fit(fit, out)
    print(f"saved {out}")
    if args.out is None:
        return run_embed(args)
    return 0


#: Which shipped model files carry which shipped site effect (by zero reference): the
#: covariate model's shape was fitted with the zero at the sweep's start, on the same
#: simulator, so the start protocol's site effect is the one its transfers carry.
EMBED = {"start": ("DEFAULT_MODEL", "covariate"), "nodule": ("nodule",)}


def run_embed(args) -> int:
    """Write the shipped site effects and peak-width terms (where shipped) into the shipped
    model files (``fit_info``), so that ``palpate --model`` and ``transfer`` find them there;
    the draws are unchanged."""
    from importlib import resources

    from fitting.transfer.covariate import DEFAULT_COVARIATE_MODEL
    from models import SHIPPED, SHIPPED_WIDTH, load_site_fit, read_netcdf
    from models.fitted import write_netcdf
    from models.site import with_site_fit
    from models.width import load_width_fit, with_width_fit

    data = resources.files("models") / "data"
    files = {"DEFAULT_MODEL": SHIPPED["start"][0], "nodule": SHIPPED["nodule"][0],
             "covariate": DEFAULT_COVARIATE_MODEL}
    for zero, targets in EMBED.items():
        fit = load_site_fit(str(data / SHIPPED[zero][1]))
        width_path = data / SHIPPED_WIDTH[zero]
        width = load_width_fit(str(width_path)) if width_path.is_file() else None
        for t in targets:
            path = str(data / files[t])
            model = with_site_fit(read_netcdf(path), fit,
                                  f"the shipped site effect {SHIPPED[zero][1]} (a simulated "
                                  "sites x repeats campaign of the same simulator)")
            if width is not None:
                model = with_width_fit(model, width, f"the shipped peak-width term "
                                       f"{SHIPPED_WIDTH[zero]} (the site effect's campaign)")
            write_netcdf(model, path)
            print(f"embedded {SHIPPED[zero][1]}"
                  + (f" and {SHIPPED_WIDTH[zero]}" if width is not None else "")
                  + f" in {path}")
    return 0


def _zero_along_mm(zero: str) -> float:
    """mm along the paper's longitudinal sweep where its zero is found."""
    from jaxpalp.grid import ZERO_POINTS
    from jaxpalp.sim import longitudinal_protocol

    return ZERO_POINTS[zero] * longitudinal_protocol().length_mm


def run_zero_nodule(args) -> int:
    """The shipped model of the zero-over-the-nodule protocol: the longitudinal direction
    refitted (SVI) on the simulated campaign with that protocol (key 0, 1,875 sweeps), the
    lateral fit the default model's (its sweeps are the same)."""
    from importlib import resources

    import jax

    from fitting.data import from_campaign
    from fitting.persist import save
    from fitting.svi import fit_svi
    from jaxpalp.sim import campaign
    from models import SHIPPED, FittedModel, load_default

    zero_mm = _zero_along_mm(args.longitudinal_zero)
    ds = campaign(jax.random.key(0), directions=("longitudinal",), progress=True,
                  protocol_overrides={"longitudinal": {"zero_along_mm": zero_mm}}).dataset
    lon = fit_svi(from_campaign(ds), family=args.family, directions=("longitudinal",))
    base = load_default()
    desc = ("SYNTHETIC: the default model's lateral fit; longitudinal refitted by SVI on the "
            "simulated VLM / Ecoflex 00-10 campaign (jaxpalp.sim.campaign, PRNGKey(0), 1,875 "
            f"longitudinal sweeps) with the zero indentation found {zero_mm:g} mm along the "
            "sweep, over the nodule; not measured data")
    meta = {**base.meta, "name": "synthetic-vlm-ecoflex-zero-nodule-v1", "description": desc,
            "fit_info": {**base.meta.get("fit_info", {}), **lon.meta.get("fit_info", {})}}
    model = FittedModel({**base.fits, "longitudinal": lon.fits["longitudinal"]}, "svi",
                        base.grid, meta)
    out = args.out or str(resources.files("models") / "data" / SHIPPED[args.longitudinal_zero][0])
    save(model, out)
    print(f"saved {out}")
    return run_embed(args) if args.out is None else 0


def run(args) -> int:
    """Fit the default mixture on ``args.campaign`` and save it (default: into ``models``)."""
    from importlib import resources

    if args.site_effect:
        return run_site_effect(args)
    if args.peak_width:
        return run_peak_width(args)
    if args.position:
        return run_position(args)
    if args.embed_site_effect:
        return run_embed(args)
    if args.longitudinal_zero != "start":
        return run_zero_nodule(args)
    if not args.campaign:
        raise ValueError("campaign: expected a campaign netCDF (or --site-effect)")

    from fitting import data, diagnostics
    from fitting.nuts import fit_nuts
    from fitting.persist import save
    from fitting.svi import fit_svi
    from models import DEFAULT_MODEL

    cal = data.load_calibration(args.campaign)
    kw = dict(
        family=args.family,
        name="synthetic-vlm-ecoflex-v1",
        description=f"SYNTHETIC: fitted by {args.method.upper()} on the simulated VLM / "
                    "Ecoflex 00-10 calibration campaign (jaxpalp.sim.campaign, PRNGKey(0), "
                    "3,750 sweeps); not measured data",
    )
    model = fit_svi(cal, **kw) if args.method == "svi" else thin(fit_nuts(cal, **kw))
    print(diagnostics.convergence(model))
    out = args.out or str(resources.files("models") / "data" / DEFAULT_MODEL)
    save(model, out)
    print(f"saved {out}")
    return run_embed(args) if args.out is None else 0


def add_arguments(p) -> None:
    """The ``make-default`` options."""
    from jaxpalp.families import FAMILIES

    p.description = __doc__.splitlines()[0]
    p.add_argument("campaign", nargs="?", help="campaign netCDF (jaxpalp.sim.campaign)")
    p.add_argument("--site-effect", action="store_true",
                   help="regenerate the shipped site effect instead (simulated sites x "
                        "repeats campaign, NUTS)")
    p.add_argument("--peak-width", action="store_true",
                   help="regenerate the shipped peak-width term instead (the site effect's "
                        "simulated sites x repeats campaign, NUTS)")
    p.add_argument("--position", action="store_true",
                   help="write the longitudinal peak's x offset of the shipped model's "
                        "simulated campaign into the shipped model of --longitudinal-zero")
    p.add_argument("--embed-site-effect", action="store_true",
                   help="write the shipped site effects into the shipped model files (their "
                        "fit_info; --site-effect does it after fitting)")
    p.add_argument("--sites", type=int, default=None,
                   help="--site-effect, --peak-width: sites (8 and 24)")
    p.add_argument("--repeats", type=int, default=5,
                   help="--site-effect, --peak-width: repeats (5)")
    p.add_argument("--seed", type=int, default=7,
                   help="--site-effect, --peak-width: PRNG seed (7)")
    from jaxpalp.grid import ZERO_POINTS

    p.add_argument("--longitudinal-zero", choices=tuple(ZERO_POINTS), default="start",
                   help="nodule: the model (simulated campaign, no CAMPAIGN argument) or "
                        "with --site-effect the site effect of the protocol whose "
                        "longitudinal sweeps find their zero over the nodule")
    p.add_argument("--out", default=None, help="default: the package's models/data file")
    p.add_argument("--method", choices=("svi", "nuts"), default="svi")
    p.add_argument("--family", choices=FAMILIES, default="truncnormal",
                   help="component family (default truncnormal: prominences are >= 0 N and "
                        "the pipeline's no-peak sweeps are exactly 0 N)")


if __name__ == "__main__":
    import sys

    from . import main

    sys.exit(main(["make-default", *sys.argv[1:]]))
