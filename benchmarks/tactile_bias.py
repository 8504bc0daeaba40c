"""Lateral x error of the tactile estimate over the campaign's module shifts, per estimate.

Simulated lateral sweeps (``jaxpalp.sim``, the paper's protocol) over one nodule at
(0, 0), the module started at x = shift (0, 5, 10, 15, 20 mm, the campaign's shifts), at a
few sites (nodule depth and joint stiffness) with a few noise seeds each, through
``jaxpalp.signal.process`` with these ``SignalParams``:

* ``centroid``: ``tactile_method="centroid"``, the estimate before issue 14;
* ``fit``: the Gaussian bump fit on the plain map at the recording's taxel positions
  (``tactile_gain_normalise=False, tactile_deflection=False``, the first fit of issue 14);
* ``fit+gain``: the fit on the map divided by each taxel's baseline;
* ``fit+deflection``: the fit at the taxel positions of the deflected palm;
* ``fit+both``: both corrections (the default ``SignalParams()``).

The error is x_n minus the nodule's x (mm); y_n minus its y for the (x, y) RMSE. Prints,
per shift, the mean and the worst |error| of each estimate, and returns them.

Run: ``.venv/bin/python benchmarks/tactile_bias.py`` (about a minute on a CPU, mostly
simulation and compilation); ``run() -> dict`` returns the figures. Figures in
docs/tactile.md.
"""

from __future__ import annotations

import jax
import numpy as np

import jaxpalp.signal as sig
from jaxpalp.sim import ecoflex_phantom, lateral_protocol, simulate_sweep, vlm_probe

SHIFTS_MM = (0.0, 5.0, 10.0, 15.0, 20.0)
#: (nodule depth mm, joint stiffness Nm/rad) of each site.
SITES = ((3.0, 0.68), (5.0, 0.68), (5.0, 0.94), (8.0, 0.80))
SEEDS = 3
PLAIN = dict(tactile_gain_normalise=False, tactile_deflection=False)
ESTIMATES = {
    "centroid": sig.SignalParams(tactile_method="centroid"),
    "fit": sig.SignalParams(**PLAIN),
    "fit+gain": sig.SignalParams(tactile_deflection=False),
    "fit+deflection": sig.SignalParams(tactile_gain_normalise=False),
    "fit+both": sig.SignalParams(),
}


def simulated_sweeps(seeds: int = SEEDS, sites=SITES, shifts=SHIFTS_MM):
    """The benchmark's lateral sweeps and the module shift (mm) of each."""
    protocol = lateral_protocol()
    recs, shift_of = [], []
    for site, (depth, k) in enumerate(sites):
        phantom = ecoflex_phantom(nodule_depth_mm=[depth], nodule_x_mm=[0.0],
                                  nodule_y_mm=[0.0])
        probe = vlm_probe(k)
        for i, shift in enumerate(shifts):
            for seed in range(seeds):
                key = jax.random.PRNGKey(1000 * site + 10 * i + seed)
                recs.append(simulate_sweep(key, phantom, probe, protocol, (shift, -60.0)))
                shift_of.append(shift)
    return recs, np.asarray(shift_of)


def run(seeds: int = SEEDS) -> dict:
    recs, shift_of = simulated_sweeps(seeds)
    out = {"shifts_mm": list(SHIFTS_MM), "sites": [list(s) for s in SITES], "seeds": seeds}
    for name, params in ESTIMATES.items():
        f = sig.process_batch(recs, params)
        err = np.asarray(f.x_n, np.float64)  # the nodule is at (0, 0)
        err_y = np.asarray(f.y_n, np.float64)
        out[name] = {
            "mean_abs_mm": [float(np.abs(err[shift_of == s]).mean()) for s in SHIFTS_MM],
            "mean_mm": [float(err[shift_of == s].mean()) for s in SHIFTS_MM],
            "worst_abs_mm": [float(np.abs(err[shift_of == s]).max()) for s in SHIFTS_MM],
            "worst_mm": float(np.abs(err).max()),
            "x_rmse_mm": float(np.sqrt(np.mean(err**2))),
            "xy_rmse_mm": float(np.sqrt(np.mean(err**2 + err_y**2))),
            "fallbacks": int((~np.asarray(f.tactile_fit_ok)).sum()),
        }
    return out


def main() -> None:
    res = run()
    print(f"{len(res['sites'])} sites x {res['seeds']} seeds per shift; error = x_n - x (mm)")
    print("estimate        | per shift " + " ".join(f"{s:>11.0f}" for s in res["shifts_mm"])
          + " | worst  x RMSE  (x,y) RMSE  fallbacks")
    for name in ESTIMATES:
        r = res[name]
        pairs = zip(r["mean_mm"], r["worst_abs_mm"], strict=True)
        cells = " ".join(f"{m:+5.2f}/{w:4.2f}" for m, w in pairs)
        print(f"{name:15s} | mean/worst {cells} | {r['worst_mm']:5.2f}  {r['x_rmse_mm']:5.2f}"
              f"   {r['xy_rmse_mm']:5.2f}       {r['fallbacks'] if name != 'centroid' else '-'}")


if __name__ == "__main__":
    main()
