"""Lateral x error of the tactile estimate over the campaign's module shifts: fit vs centroid.

Simulated lateral sweeps (``jaxpalp.sim``, the paper's protocol) over one nodule at x = 0,
the module started at x = shift (0, 5, 10, 15, 20 mm, the campaign's shifts), at a few
sites (nodule depth and joint stiffness) with a few noise seeds each, through
``jaxpalp.signal.process`` with ``SignalParams(tactile_method=...)`` "centroid" (the
estimate before issue 14) and "fit" (the default). The error is x_n minus the nodule's x
(mm). Prints, per shift, the mean and the worst |error| of each method, and returns them.

Run: ``.venv/bin/python benchmarks/tactile_bias.py`` (about 30 s on a CPU, mostly
compilation); ``run() -> dict`` returns the figures. Figures in docs/tactile.md.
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


def run(seeds: int = SEEDS) -> dict:
    protocol = lateral_protocol()
    recs, shift_of = [], []
    for site, (depth, k) in enumerate(SITES):
        phantom = ecoflex_phantom(nodule_depth_mm=[depth], nodule_x_mm=[0.0],
                                  nodule_y_mm=[0.0])
        probe = vlm_probe(k)
        for i, shift in enumerate(SHIFTS_MM):
            for seed in range(seeds):
                key = jax.random.PRNGKey(1000 * site + 10 * i + seed)
                recs.append(simulate_sweep(key, phantom, probe, protocol, (shift, -60.0)))
                shift_of.append(shift)
    shift_of = np.asarray(shift_of)
    out = {"shifts_mm": list(SHIFTS_MM), "sites": [list(s) for s in SITES], "seeds": seeds}
    for method in ("centroid", "fit"):
        f = sig.process_batch(recs, sig.SignalParams(tactile_method=method))
        err = np.asarray(f.x_n, np.float64)  # the nodule is at x = 0
        out[method] = {
            "mean_abs_mm": [float(np.abs(err[shift_of == s]).mean()) for s in SHIFTS_MM],
            "mean_mm": [float(err[shift_of == s].mean()) for s in SHIFTS_MM],
            "worst_abs_mm": [float(np.abs(err[shift_of == s]).max()) for s in SHIFTS_MM],
        }
        if method == "fit":
            out[method]["fallbacks"] = int((~np.asarray(f.tactile_fit_ok)).sum())
    return out


def main() -> None:
    res = run()
    print(f"{len(res['sites'])} sites x {res['seeds']} seeds per shift; error = x_n - x (mm)")
    print("shift mm | centroid mean / mean|e| / worst | fit mean / mean|e| / worst")
    for i, s in enumerate(res["shifts_mm"]):
        c, f = res["centroid"], res["fit"]
        print(f"{s:8.0f} | {c['mean_mm'][i]:+6.2f} / {c['mean_abs_mm'][i]:5.2f} / "
              f"{c['worst_abs_mm'][i]:5.2f} | {f['mean_mm'][i]:+6.2f} / "
              f"{f['mean_abs_mm'][i]:5.2f} / {f['worst_abs_mm'][i]:5.2f}")
    print(f"fit fallbacks to the centroid: {res['fit']['fallbacks']}")


if __name__ == "__main__":
    main()
