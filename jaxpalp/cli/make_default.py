"""``jaxpalp make-default``: regenerate the shipped model (``models/data/`` default file).

``jaxpalp make-default CAMPAIGN.nc [--method svi|nuts]`` (or ``python -m
jaxpalp.cli.make_default``) fits the default mixture (``fitting.fit_svi``'s defaults:
truncated-normal components) on a campaign file and saves it as the package's default
model: by SVI (mean-field guide, 400 draws; the shipped file) or by NUTS (4 chains x 500
draws after 500 warm-up, every 5th draw kept; the file stays well under 2 MB). The
shipped file was fitted on the simulated VLM / Ecoflex 00-10 campaign
(``jaxpalp.sim.campaign`` with ``PRNGKey(0)``): it is SYNTHETIC, not measured.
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


def run(args) -> int:
    """Fit the default mixture on ``args.campaign`` and save it (default: into ``models``)."""
    from importlib import resources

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
    return 0


def add_arguments(p) -> None:
    """The ``make-default`` options."""
    from jaxpalp.families import FAMILIES

    p.description = __doc__.splitlines()[0]
    p.add_argument("campaign", help="campaign netCDF (jaxpalp.sim.campaign)")
    p.add_argument("--out", default=None, help="default: the package's models/data file")
    p.add_argument("--method", choices=("svi", "nuts"), default="svi")
    p.add_argument("--family", choices=FAMILIES, default="truncnormal",
                   help="component family (default truncnormal: prominences are >= 0 N and "
                        "the pipeline's no-peak sweeps are exactly 0 N)")


if __name__ == "__main__":
    import sys

    from . import main

    sys.exit(main(["make-default", *sys.argv[1:]]))
