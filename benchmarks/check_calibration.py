"""Calibration check of the simulated campaign against the paper's targets.

Reports, per direction: the per-depth prominence mean / sd at a few stiffnesses; the
stiffness maximising the minimum standardised Euclidean distance (Eq. 1) between the
no-nodule and the nodule distributions (paper: 0.68 lateral, 0.76 longitudinal); the
minimum SED between depths (Fig. 12B); baseline force magnitudes; whether longitudinal
depths are separable (adjacent depths' means more than one pooled sd apart) per stiffness.

The prominence here is PROVISIONAL until the signal pipeline lands (a campaign Dataset
made with it can be passed with --dataset): Savitzky-Golay (scipy) of the sweeping
period, decimated to 1 kHz, minus the pybaselines ASLS baseline at the peak.

Usage: ``.venv/bin/python benchmarks/check_calibration.py [--dataset campaign.nc]``

``--sources`` instead re-simulates reduced campaigns (2 and 8 mm, none; three stiffnesses)
with one source of trial-to-trial randomness switched off at a time (the surface's
unevenness; zero-detection error and start jitter; the film's friction texture; the F/T
noise and quantisation) and prints the spread and the SED of each, to show which source
drives the spread the SED is made of.
"""

from __future__ import annotations

import argparse

import numpy as np

PAPER_BEST = {"lateral": 0.68, "longitudinal": 0.76}


def provisional_features(stacked):
    """Provisional per-sweep features (check script only; not part of jaxpalp)."""
    from pybaselines.whittaker import asls
    from scipy.signal import savgol_filter

    from jaxpalp.sim.campaign import unstack

    n = stacked.force.shape[0]
    out = {k: np.full(n, np.nan) for k in ("prominence", "t_peak_s", "x_n_mm", "y_n_mm")}
    valid = np.zeros(n)
    for i in range(n):
        rec = unstack(stacked, i)
        t = np.asarray(rec.force_time)
        x = np.asarray(rec.x) if rec.direction == "longitudinal" else np.asarray(rec.y)
        moving = np.abs(np.gradient(x, np.asarray(rec.position_time))) > 1.0
        t3, t4 = rec.position_time[moving][0], rec.position_time[moving][-1]
        m = (t >= t3) & (t <= t4)
        fs = savgol_filter(np.asarray(rec.force)[m], 501, 3)[::10]
        base, _ = asls(fs, lam=1e7, p=0.01, max_iter=10)
        j = int(np.argmax(fs))
        out["prominence"][i] = fs[j] - base[j]
        out["t_peak_s"][i] = t[m][::10][j]
        out["x_n_mm"][i] = np.interp(out["t_peak_s"][i], rec.position_time, rec.x)
        out["y_n_mm"][i] = np.interp(out["t_peak_s"][i], rec.position_time, rec.y)
        valid[i] = 1.0
    out["valid"] = valid
    return out


def sed(x: np.ndarray, y: np.ndarray) -> float:
    """Eq. 1: sqrt((x - y)^T (x - y) / (sd_x sd_y)), on equal-length trial vectors."""
    d = x - y
    return float(np.sqrt(d @ d / (x.std(ddof=1) * y.std(ddof=1))))


def report(ds) -> dict:
    out = {}
    for direction in ds.direction.values.tolist():
        p = ds.prominence.sel(direction=direction)
        ks = ds.stiffness.values
        conds = [c for c in ds.condition.values.tolist() if c != "none"]
        print(f"\n== {direction} ==")
        print("K      " + "  ".join(f"{c:>13s}" for c in ds.condition.values.tolist()))
        for k in ks[[0, 3, 9, 14]] if len(ks) == 15 else ks:
            row = p.sel(stiffness=k)
            cells = [
                f"{float(row.sel(condition=c).mean()):6.3f}+-"
                f"{float(row.sel(condition=c).std()):5.3f}"
                for c in ds.condition.values.tolist()
            ]
            print(f"{k:5.2f}  " + "  ".join(cells))
        sed_nn = []
        sed_dd = []
        sep = []
        for k in ks:
            row = p.sel(stiffness=k)
            nn = row.sel(condition="none").values
            sed_nn.append(min(sed(row.sel(condition=c).values, nn) for c in conds))
            sed_dd.append(min(sed(row.sel(condition=a).values, row.sel(condition=b).values)
                              for i, a in enumerate(conds) for b in conds[i + 1:]))
            means = [float(row.sel(condition=c).mean()) for c in conds]
            sds = [float(row.sel(condition=c).std()) for c in conds]
            sep.append(all(abs(means[i] - means[i + 1]) > 0.5 * (sds[i] + sds[i + 1])
                           for i in range(len(conds) - 1)))
        best = float(ks[int(np.argmax(sed_nn))])
        lv = list(ks)
        dist = abs(lv.index(best) - lv.index(PAPER_BEST[direction])) if PAPER_BEST[
            direction] in lv else None
        print("min SED(none, nodule) per K:", np.round(sed_nn, 2).tolist())
        print("min SED(depth, depth) per K:", np.round(sed_dd, 2).tolist())
        print(f"argmax K = {best} (paper {PAPER_BEST[direction]}, {dist} levels apart)")
        print(f"depths separable (adjacent means > mean sd apart) at {sum(sep)}/{len(ks)} K")
        out[direction] = dict(best_k=best, levels_from_paper=dist, n_separable=int(sum(sep)),
                              sed_none=sed_nn, sed_depth=sed_dd)
    return out


#: name -> campaign keyword arguments: one source of randomness switched off.
SOURCES = {
    "all sources": {},
    "flat surface": {"surface_overrides": {"rms_mm": 1e-4}},
    "no zero error / start jitter": {
        "protocol_overrides": {"zero_error_mm": 0.0, "start_jitter_mm": 0.0}},
    "no friction texture": {"phantom_overrides": {"friction_texture": 0.0}},
    "no F/T noise / quantisation": {
        "probe_overrides": {"force_noise_n": 0.0, "force_resolution_n": 1e-6}},
}


def sources(seed: int, n_trials: int, stiffnesses=(0.65, 0.76, 0.94)) -> dict:
    """Spread and SED (none against 8 mm) per stiffness with each source switched off."""
    import jax

    from jaxpalp.sim import campaign

    out = {}
    for name, kw in SOURCES.items():
        ds = campaign(jax.random.key(seed), stiffnesses=stiffnesses, n_trials=n_trials,
                      conditions=("d2", "d8", "none"), progress=False, **kw).dataset
        print(f"\n== {name}")
        out[name] = {}
        for direction in ds.direction.values.tolist():
            p = ds.prominence.sel(direction=direction)
            for k in ds.stiffness.values:
                row = p.sel(stiffness=k)
                d8, nn = row.sel(condition="d8").values, row.sel(condition="none").values
                s = min(sed(row.sel(condition=c).values, nn) for c in ("d2", "d8"))
                out[name][(direction, float(k))] = s
                print(f"{direction:12s} K={k:.2f}  8 mm {d8.mean():.3f} +- {d8.std(ddof=1):.3f}"
                      f"  none {nn.mean():.3f} +- {nn.std(ddof=1):.3f}  min SED {s:6.1f}")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", default=None, help="a saved campaign (netCDF)")
    ap.add_argument("--trials", type=int, default=25)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sources", action="store_true",
                    help="re-simulate with one source of randomness off at a time")
    args = ap.parse_args()
    if args.sources:
        sources(args.seed, args.trials)
        return
    if args.dataset:
        from jaxpalp.sim import load_campaign

        ds = load_campaign(args.dataset)
    else:
        import jax

        from jaxpalp.sim import campaign

        ds = campaign(jax.random.PRNGKey(args.seed), n_trials=args.trials,
                      features_fn=provisional_features, batch_size=375).dataset
    report(ds)


if __name__ == "__main__":
    main()
