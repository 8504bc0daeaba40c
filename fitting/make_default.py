"""Regenerate the shipped model ``models/data/synthetic_vlm_ecoflex_v1.nc``.

``python -m fitting.make_default CAMPAIGN.nc [--method svi|nuts]`` fits the default
mixture (``fitting.fit_svi``'s defaults: truncated-normal components) on a campaign
file and saves it as the package's default model: by SVI (mean-field guide, 400 draws;
the shipped file) or by NUTS (4 chains x 500 draws after 500 warm-up, every 5th draw
kept; the file stays well under 2 MB). The shipped file
was fitted on the simulated VLM / Ecoflex 00-10 campaign (``jaxpalp.sim.campaign`` with
``PRNGKey(0)``): it is SYNTHETIC, not measured.
"""

from __future__ import annotations

import argparse
from importlib import resources

from models import DEFAULT_MODEL, FittedModel
from models.fitted import DirectionFit

from . import data, diagnostics
from .nuts import fit_nuts
from .persist import save
from .svi import fit_svi

THIN = 5


def thin(model: FittedModel, every: int = THIN) -> FittedModel:
    """Every ``every``-th draw of each chain."""
    fits = {
        d: DirectionFit(f.spec, {k: v[:, ::every] for k, v in f.draws.items()}, f.n_obs)
        for d, f in model.fits.items()
    }
    return FittedModel(fits, model.method, model.grid, model.meta)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("campaign", help="campaign netCDF (jaxpalp.sim.campaign)")
    ap.add_argument("--out", default=None, help="default: the package's models/data file")
    ap.add_argument("--method", choices=("svi", "nuts"), default="svi")
    ap.add_argument("--family", choices=("truncnormal", "lognormal", "normal"),
                    default="truncnormal",
                    help="component family (default truncnormal: prominences are >= 0 N and "
                         "the pipeline's no-peak sweeps are exactly 0 N)")
    args = ap.parse_args(argv)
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


if __name__ == "__main__":
    raise SystemExit(main())
