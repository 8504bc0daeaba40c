"""``jaxpalp transfer SOURCE.nc NEW_CALIBRATION --out NEW.nc``: few-shot transfer of a fitted
likelihood model to a new tissue (:func:`fitting.transfer.transfer`).

NEW_CALIBRATION is a tidy CSV (``direction,stiffness_nm_per_rad,depth_mm,prominence_n``;
empty depth = no nodule) or a campaign ``.nc``; single sweeps per cell are accepted.
"""

from __future__ import annotations

HELP = "transfer a fitted likelihood model to a new tissue from a few sweeps"


def run(args) -> int:
    """``jaxpalp transfer``: transfer, save, and print the tissue parameters per direction."""
    from fitting.transfer import load_new_calibration, load_population, transfer
    from models.fitted import read_netcdf, write_netcdf
    from models.hierarchical import TISSUE_PARAMS

    source = read_netcdf(args.source)
    cal = load_new_calibration(args.new_calibration)
    pops = load_population(args.population) if args.population else None
    model = transfer(
        source, cal, method=args.method, guide=args.guide, seed=args.seed, population=pops,
        max_steps=args.max_steps,
        num_warmup=args.num_warmup, num_samples=args.num_samples,
        num_chains=args.num_chains, progress=None, name=args.name,
    )
    write_netcdf(model, args.out)
    print(f"transferred {args.source} with {len(cal)} labelled sweeps ({args.method}) "
          f"-> {args.out}")
    for d, info in model.meta["fit_info"]["transfer"].items():
        cells = ", ".join(
            f"{n} {m:+.3f}+-{s:.3f}"
            for n, m, s in zip(TISSUE_PARAMS, info["phi_mean"], info["phi_sd"], strict=True)
        )
        print(f"  {d} ({info['n_obs']} sweeps): {cells}")
    return 0


def add_arguments(p) -> None:
    """The ``transfer`` options."""
    p.description = __doc__.splitlines()[0]
    p.add_argument("source", metavar="SOURCE.nc", help="the source tissue's fitted model")
    p.add_argument("new_calibration", metavar="NEW_CALIBRATION",
                   help="labelled sweeps on the new tissue (.csv or campaign .nc)")
    p.add_argument("--out", required=True, metavar="NEW.nc", help="the new model's file")
    p.add_argument("--method", choices=("svi", "nuts"), default="svi")
    p.add_argument("--guide", choices=("mvn", "normal"), default="mvn",
                   help="SVI guide: full-covariance (default) or mean-field normal")
    p.add_argument("--population", default=None, metavar="POP.json",
                   help="population prior of the tissue parameters by direction "
                        "(fitting.transfer.save_population; default: the one stored in "
                        "SOURCE.nc, else the hand-set default)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-steps", type=int, default=4000, help="SVI steps per direction")
    p.add_argument("--num-warmup", type=int, default=500, help="NUTS warm-up draws")
    p.add_argument("--num-samples", type=int, default=500, help="NUTS draws per chain")
    p.add_argument("--num-chains", type=int, default=1, help="NUTS chains")
    p.add_argument("--name", default="", help="name recorded in the model file")
