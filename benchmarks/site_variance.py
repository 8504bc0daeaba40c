"""How much of the prominence's spread is shared by repeated sweeps of one site.

The belief multiplies the likelihoods of repeated longitudinal sweeps as if they were
independent. This script measures, in the simulator and through the signal pipeline, how the
prominence variance splits into a part shared by every sweep of one site (between sites:
the surface's unevenness and the layer under the line) and a part that changes from sweep
to sweep (within a site: F/T noise, friction texture, zero-detection error, start jitter).

Design: ``--sites`` campaigns of the longitudinal direction, each with its own key (its own
uneven surface) and ``site_range_mm=0`` (every trial of a condition on the same line), so
each campaign contributes one site per (stiffness, condition) with ``--repeats`` sweeps.
One-way random-effects ANOVA per (stiffness, depth): within-site variance = the mean of the
sites' sample variances, between-site variance = var(site means) - within / repeats.

It also says what the shared part means for depth: its sd divided by the local slope of
the mean prominence in depth (mm of depth per N, from the campaigns' grand means), i.e.
the depth error a site's offset would cause if every repeat at it saw the same offset.

Usage: ``.venv/bin/python benchmarks/site_variance.py [--sites 6 --repeats 8]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def measure(n_sites: int, repeats: int, stiffnesses, zero_along_mm: float = 0.0) -> dict:
    import jax

    from jaxpalp.sim import campaign

    proms = []
    for s in range(n_sites):
        res = campaign(jax.random.key(1000 + s), stiffnesses=stiffnesses, n_trials=repeats,
                       directions=("longitudinal",), site_range_mm=0.0, progress=False,
                       protocol_overrides={"longitudinal": {"zero_along_mm": zero_along_mm}})
        ds = res.dataset.sel(direction="longitudinal")
        p = ds["prominence"].where(ds["valid"]) if "valid" in ds else ds["prominence"]
        proms.append(np.asarray(p.transpose("stiffness", "condition", "trial").values))
        depths = np.asarray(ds["depth_mm"].values, float)
    a = np.stack(proms)  # (site, stiffness, condition, repeat)
    within = np.nanmean(np.nanvar(a, axis=-1, ddof=1), axis=0)
    site_means = np.nanmean(a, axis=-1)
    between = np.maximum(np.nanvar(site_means, axis=0, ddof=1) - within / repeats, 0.0)
    grand = np.nanmean(site_means, axis=0)  # (stiffness, condition)
    return {"depths": depths, "within": within, "between": between, "grand": grand}


def depth_equivalent(grand: np.ndarray, sd: np.ndarray, depths: np.ndarray) -> np.ndarray:
    """sd (N) / |d mean / d depth| (N per mm) at each nodule depth: mm of depth."""
    nod = np.isfinite(depths)
    d, m = depths[nod], grand[:, nod]
    slope = np.abs(np.gradient(m, d, axis=1))
    return sd[:, nod] / slope


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sites", type=int, default=6)
    ap.add_argument("--repeats", type=int, default=8)
    ap.add_argument("--stiffnesses", type=float, nargs="+", default=[0.65, 0.76, 0.94])
    ap.add_argument("--zero-along-mm", type=float, default=0.0,
                    help="detect the zero indentation this far along the sweep (mm): 0 at "
                         "its start (the paper's), 60 at its middle, over the nodule")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    r = measure(args.sites, args.repeats, args.stiffnesses, args.zero_along_mm)
    print(f"{args.sites} sites x {args.repeats} repeats, longitudinal, zero at "
          f"{args.zero_along_mm:g} mm along the sweep, "
          f"{time.perf_counter() - t0:.0f} s")
    depths = r["depths"]
    names = [f"{d:g} mm" if np.isfinite(d) else "none" for d in depths]
    d_between = depth_equivalent(r["grand"], np.sqrt(r["between"]), depths)
    d_within = depth_equivalent(r["grand"], np.sqrt(r["within"]), depths)
    print("K Nm/rad | depth | mean N | sd between sites N | sd within site N | "
          "between share | depth eq. between mm | depth eq. within mm")
    for i, k in enumerate(args.stiffnesses):
        for j, name in enumerate(names):
            b, w = r["between"][i, j], r["within"][i, j]
            jn = j if j < d_between.shape[1] else None
            eq = (f"{d_between[i, jn]:.2f} | {d_within[i, jn]:.2f}" if jn is not None
                  and np.isfinite(depths[j]) else "- | -")
            print(f"{k:.2f} | {name} | {r['grand'][i, j]:.3f} | {np.sqrt(b):.4f} | "
                  f"{np.sqrt(w):.4f} | {b / (b + w):.2f} | {eq}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
