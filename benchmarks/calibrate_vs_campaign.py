"""Do ``jaxpalp calibrate --rig sim`` and ``jaxpalp.sim.campaign`` measure the same thing?

Both paths run the paper's protocol on the physics simulator and reduce each sweep with
the signal pipeline, by different code: the campaign vmaps the simulator over cells, each
cell on its own one-nodule phantom; the calibration drives a :class:`hw.simrig.SimRig`
built from the shipped phantom map (all nodules on one phantom), one command at a time
through the run log. With a flat surface (the surface's unevenness is a per-site effect:
the map has one site per condition, the campaign draws a new one per trial) the per-cell
distributions must agree: this script compares per-cell medians and IQRs and runs a
two-sided Mann-Whitney U test per cell (scipy).

Usage: ``.venv/bin/python benchmarks/calibrate_vs_campaign.py [--stiffness 0.68,0.87]
[--trials 25] [--rough]`` (``--rough``: both on their default uneven surfaces instead).
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np


def calibrate_path(ks, rough: bool, log_dir: str):
    from hw.calibrate import campaign_from_log, run_calibration
    from hw.simrig import SimRig
    from jaxpalp.lab.calibration_design import make_plan
    from jaxpalp.lab.phantom_map import default_map, from_dict, to_sim_phantom

    doc = default_map().to_dict()
    if not rough:
        doc["simulation"]["surface_rms_mm"] = 0.0
    m = from_dict(doc)
    plan = make_plan(m, "paper", stiffnesses=ks, seed=0)
    rig = SimRig(seed=11, model="physics", phantom=to_sim_phantom(m))
    t = time.perf_counter()
    run_calibration(rig, plan, log_dir, phantom=m, progress=False)
    return campaign_from_log(log_dir), time.perf_counter() - t, len(plan)


def campaign_path(ks, trials: int, rough: bool):
    import jax

    from jaxpalp.sim.campaign import campaign

    t = time.perf_counter()
    res = campaign(jax.random.key(5), stiffnesses=ks, n_trials=trials, progress=False,
                   surface_overrides=None if rough else {"rms_mm": 0.0})
    return res.dataset, time.perf_counter() - t


def main() -> None:
    from scipy.stats import mannwhitneyu

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stiffness", default="0.68,0.87")
    ap.add_argument("--trials", type=int, default=25)
    ap.add_argument("--rough", action="store_true")
    args = ap.parse_args()
    ks = [float(v) for v in args.stiffness.split(",")]
    with tempfile.TemporaryDirectory() as tmp:
        cal, t_cal, n = calibrate_path(ks, args.rough, f"{tmp}/log")
    sim, t_sim = campaign_path(ks, args.trials, args.rough)
    print(f"calibrate --rig sim: {n} sweeps in {t_cal:.0f} s; sim.campaign: {t_sim:.0f} s "
          f"({'rough' if args.rough else 'flat'} surface)")
    print(f"{'direction':12s} {'K':>5s} {'cond':>5s} {'median cal':>10s} {'median sim':>10s} "
          f"{'IQR cal':>8s} {'IQR sim':>8s} {'MWU p':>7s}")
    ps = []
    for d in cal.direction.values:
        for k in ks:
            for c in cal.condition.values:
                a = cal.prominence.sel(direction=d, stiffness=k, condition=c).values
                b = sim.prominence.sel(direction=d, stiffness=k, condition=c).values
                a, b = a[np.isfinite(a)], b[np.isfinite(b)]
                p = mannwhitneyu(a, b).pvalue if np.ptp(np.r_[a, b]) > 0 else 1.0
                ps.append(p)
                iqr = [np.subtract(*np.percentile(x, [75, 25])) for x in (a, b)]
                print(f"{d:12s} {k:5.2f} {c:>5s} {np.median(a):10.4f} {np.median(b):10.4f} "
                      f"{iqr[0]:8.4f} {iqr[1]:8.4f} {p:7.3f}")
    ps = np.asarray(ps)
    print(f"{len(ps)} cells: {int((ps < 0.01).sum())} with p < 0.01, "
          f"{int((ps < 0.05).sum())} with p < 0.05")


if __name__ == "__main__":
    main()
