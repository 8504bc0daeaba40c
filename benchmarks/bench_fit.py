"""Benchmark: fitting the likelihood mixtures on the whole campaign (3,750 prominences),
side by side with the paper's KDE route, in one process.

Figures (printed, and returned by ``run()``):

- fit time of SVI and of NUTS (``fit_nuts`` defaults: Laplace start, 4 chains x 200 warm-up
  + 500 draws, 2 components) on all 3,750 rows (compile included), and of the KDE route on
  the same rows; NUTS worst R-hat, smallest bulk ESS, seconds per direction;
- held-out score: mean log predictive density per observation (nats) on the held-out
  trials (trial % 5 == 4: one repeat of every lateral shift), mixture (SVI) vs KDE;
- depth interpolation: fit without the 6 mm rows, score the 6 mm rows: mixture vs the
  KDE route's linear interpolation between 4 and 8 mm.

Targets: SVI <= 20 s, NUTS <= 3 min, R-hat < 1.01, mixture >= KDE.

Usage: ``.venv/bin/python benchmarks/bench_fit.py [--campaign campaign.nc] [--no-nuts]``
(or ``JAXPALP_CAMPAIGN=campaign.nc``); without a campaign file, a synthetic-table
campaign (``fitting.data.synthetic_campaign``) stands in, and the output says so.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))


def _calibration(path: str | None):
    import jax

    from fitting.data import from_campaign, load_calibration, synthetic_campaign

    if path:
        return load_calibration(path), f"campaign file {os.path.basename(path)}"
    return (from_campaign(synthetic_campaign(jax.random.PRNGKey(0))),
            "synthetic-table campaign (no campaign file given)")


def _trial_index(cal) -> np.ndarray:
    """Trial number of each long-form row of a full campaign (direction, K, cond, trial)."""
    n_trials = len(cal) // (2 * np.unique(cal.stiffness_nm_per_rad).size * 5)
    return np.tile(np.arange(n_trials), len(cal) // n_trials)


def run(campaign: str | None = None, nuts: bool = True, scores: bool = True,
        kde_repeats: int = 5) -> dict:
    """The figures; ``nuts`` / ``scores`` add NUTS and the held-out / depth-6 scores (not
    ratios: ``make bench`` leaves them out for its time budget). The KDE route's fit time
    is the median of ``kde_repeats`` fits (it takes milliseconds)."""
    import statistics

    from common import row

    from fitting import diagnostics, fit_nuts, fit_svi
    from models import fit_kde

    cal, source = _calibration(campaign or os.environ.get("JAXPALP_CAMPAIGN"))
    out = {"data": source, "n_rows": len(cal), "load_average_1min": os.getloadavg()[0]}

    t0 = time.perf_counter()
    svi = fit_svi(cal, progress=False)
    out["svi_fit_s"] = time.perf_counter() - t0
    out["svi_steps"] = {d: v["steps"] for d, v in svi.meta["fit_info"].items()}
    out["svi_converged"] = {d: v["converged"] for d, v in svi.meta["fit_info"].items()}
    out["n_components"] = {d: f.spec.n_components for d, f in svi.fits.items()}
    kde_s = []
    for _ in range(max(1, kde_repeats)):
        t0 = time.perf_counter()
        fit_kde(cal)
        kde_s.append(time.perf_counter() - t0)
    out["kde_fit_s"] = statistics.median(kde_s)
    if nuts:
        t0 = time.perf_counter()
        mc = fit_nuts(cal, progress=False)
        out["nuts_fit_s"] = time.perf_counter() - t0
        conv = diagnostics.convergence(mc)
        out["nuts_rhat_max"] = {d: c["rhat_max"] for d, c in conv.items()}
        out["nuts_ess_bulk_min"] = {d: c["ess_bulk_min"] for d, c in conv.items()}
        out["nuts_divergences"] = {d: v["divergences"] for d, v in mc.meta["fit_info"].items()}
        out["nuts_seconds"] = {d: v["seconds"] for d, v in mc.meta["fit_info"].items()}
        out["nuts_n_components"] = {d: f.spec.n_components for d, f in mc.fits.items()}
        out["nuts_mode_rounds"] = {  # pilot runs that moved the Laplace centre
            d: v.get("mode_rounds", 0) for d, v in mc.meta["fit_info"].items()
        }
        out["nuts_mean_leapfrog"] = {
            d: v["mean_leapfrog_steps"] for d, v in mc.meta["fit_info"].items()
        }

    if scores:
        _scores(cal, out)
    # one row for benchmarks/run_all.py: SVI fit vs the KDE route's fit, all figures attached
    return row("fit_svi_whole_campaign", out["svi_fit_s"], out["kde_fit_s"],
               "KDE route (models.kde, numpy)", target="SVI <= 20 s, NUTS <= 180 s", **out)


def _scores(cal, out: dict) -> None:
    """Held-out and depth-6 mean log predictive densities, mixture vs KDE, into ``out``."""
    from fitting import diagnostics, fit_svi
    from models import fit_kde

    trial = _trial_index(cal)
    test = trial % 5 == 4
    train, held = cal.select(~test), cal.select(test)
    m = fit_svi(train, progress=False)
    out["heldout_mlpd_mixture"] = diagnostics.mean_log_predictive_density(m, held)
    out["heldout_mlpd_kde"] = diagnostics.mean_log_predictive_density(fit_kde(train), held)

    six = cal.depth_mm == 6.0
    no6, only6 = cal.select(~six), cal.select(six)
    m6 = fit_svi(no6, progress=False)
    out["depth6_mlpd_mixture"] = diagnostics.mean_log_predictive_density(m6, only6)
    out["depth6_mlpd_kde_linear"] = diagnostics.mean_log_predictive_density(fit_kde(no6), only6)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--campaign", default=None, help="campaign netCDF (or tidy CSV)")
    ap.add_argument("--no-nuts", action="store_true")
    args = ap.parse_args()
    r = run(args.campaign, nuts=not args.no_nuts)
    for k, v in r.items():
        if k in ("name", "jaxpalp", "reference", "ratio", "unit", "reference_impl", "target"):
            continue
        if isinstance(v, dict):
            v = {d: round(x, 4) if isinstance(x, float) else x for d, x in v.items()}
        elif isinstance(v, float):
            v = round(v, 3)
        print(f"{k:26s} {v}")
    if "nuts_fit_s" in r:
        print(f"{'NUTS / SVI time ratio':26s} {r['nuts_fit_s'] / r['svi_fit_s']:.1f}")


if __name__ == "__main__":
    main()
