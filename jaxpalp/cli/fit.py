"""``jaxpalp fit``: fit likelihood models on a calibration and save them (netCDF).

``jaxpalp fit CALIBRATION --out MODEL.nc [--method svi|nuts]`` where CALIBRATION is a
tidy CSV (``direction,stiffness_nm_per_rad,depth_mm,prominence_n``, empty depth = no
nodule) or a campaign netCDF; the fitting itself is :func:`fitting.fit_svi` /
:func:`fitting.fit_nuts`.
"""

from __future__ import annotations

HELP = "fit likelihood models on a calibration (CSV or campaign .nc)"


def run(args) -> int:
    """``jaxpalp fit``: fit, save, and print one line per direction."""
    from fitting import data, diagnostics, persist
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
    if args.method == "svi":
        model = fit_svi(cal, max_steps=args.steps, **common)
    else:
        model = fit_nuts(cal, num_warmup=args.warmup, num_samples=args.samples,
                         num_chains=args.chains, **common)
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
    print(f"saved {args.out}")
    return 0


def add_arguments(p) -> None:
    """The ``fit`` options."""
    from jaxpalp.families import FAMILIES

    p.description = __doc__.splitlines()[0]
    p.add_argument("calibration", metavar="CALIBRATION",
                   help="tidy CSV (direction,stiffness_nm_per_rad,depth_mm,prominence_n) "
                        "or campaign netCDF")
    p.add_argument("--out", required=True, metavar="MODEL.nc", help="where to save the model")
    p.add_argument("--method", choices=("svi", "nuts"), default="svi")
    p.add_argument("--family", choices=FAMILIES, default=None,
                   help="component family (default: models.mixture.DEFAULT_FAMILY, the "
                        "truncated normal)")
    p.add_argument("--components", type=int, default=None,
                   help="mixture components (default: 3 for SVI, 2 for NUTS)")
    p.add_argument("--depth-degree", type=int, default=3)
    p.add_argument("--stiffness-degree", type=int, default=3)
    p.add_argument("--steps", type=int, default=6000, help="SVI step budget")
    p.add_argument("--warmup", type=int, default=200, help="NUTS warm-up per chain")
    p.add_argument("--samples", type=int, default=500, help="NUTS draws per chain")
    p.add_argument("--chains", type=int, default=4, help="NUTS chains")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--name", default=None, help="model name recorded in the file")
