"""How much does more of each longitudinal sweep tell about depth beyond its prominence, and
about the site's offset?

Fresh sites: every site has its own uneven surface (``random_surface`` of its key) and one
nodule at a depth drawn uniformly in [2, 8] mm under the line's middle; each site is swept
longitudinally (through the signal pipeline, the zero found at the sweep's start, or with
``--zero nodule`` over the nodule, ``palpate``'s default) at a few stiffness levels,
``--repeats`` times each. Candidate features per sweep, besides log F and
K:

- baseline: the smoothed force away from the nodule (the first and last fifth of the
  sweep period) and its slope: the relief the indentation followed;
- shape: the peak's width at half prominence, its area above the baseline, asymmetry
  (area after the peak minus before, over the area) and position along the line;
- zero: the zero-detection height at the sweep's start (what the rig's touch-down
  measures: the surface there plus the detection error, sd 0.08 mm; the same at the
  line's start with ``--zero nodule``, where the zero itself is over the nodule), and two extra
  touch-downs, over the nodule estimate and 10 mm past it (which cost rig time);
- tactile: the spread (sd) of the taxel prominence map at the peak.

Oracle: ridge regression on the quadratic expansion of each feature set (standardised),
scored by grouped 5-fold cross-validation over sites (no site in both), for (a) the depth
(RMSE, mm) and (b) the site's offset: the mean over its sweeps of log F minus the
prediction of log F from (depth, K) by the same regression across sites (R^2 and RMSE).
A feature set that lowers (a) carries depth information beyond the prominence; one that
explains (b) measures the error a site shares. The lines pass through the nodule's true
centre (an oracle design): in a session they pass through the estimate, so the peak's
position carries the estimate's error there, and its figure here is optimistic. The area
contains the prominence (about F x width), so its share of (b) is partly F itself.

Usage: ``python benchmarks/sweep_information.py [--sites 120] [--repeats 2]
[--zero start|nodule]`` (writes benchmarks/results/sweep_information.md and .json,
``_zero_nodule`` with that zero).
"""

from __future__ import annotations

import argparse
import datetime
import json
import time
from pathlib import Path

import numpy as np

STIFFNESSES = (0.65, 0.8, 0.94)
ZERO_SD_MM = 0.08  # jaxpalp.sim.Protocol.zero_error_mm
BATCH = 60  # sweeps per vmapped simulator call
ZERO_TEXT = {"start": "at the sweep's start", "nodule": "over the nodule"}
FEATURE_SETS = {
    "prominence": (),
    "+ baseline": ("base_start", "base_end", "base_slope"),
    "+ shape": ("width", "area", "asymmetry", "position"),
    "+ width": ("width",),
    "+ peak width (pipeline)": ("peak_width",),
    "+ area": ("area",),
    "+ asymmetry": ("asymmetry",),
    "+ position": ("position",),
    "+ shape but position": ("width", "area", "asymmetry"),
    "+ zero height": ("zero_start",),
    "+ touch-downs": ("zero_start", "touch_nodule", "touch_past"),
    "+ peak width + touch-downs": ("peak_width", "zero_start", "touch_nodule", "touch_past"),
    "+ peak width + baseline": ("peak_width", "base_start", "base_end", "base_slope"),
    "+ tactile spread": ("tactile_sd",),
    "all": ("base_start", "base_end", "base_slope", "width", "area", "asymmetry", "position",
            "zero_start", "touch_nodule", "touch_past", "tactile_sd"),
}


def simulate(n_sites: int, repeats: int, seed: int, zero: str = "start"):
    """Per sweep: site, depth, K, log F and the candidate features (dict of arrays)."""
    import jax
    import jax.numpy as jnp

    from jaxpalp import sim
    from jaxpalp.grid import ZERO_POINTS
    from jaxpalp.signal import SignalParams, process_arrays
    from jaxpalp.sim.phantom import surface_height_mm

    lon = sim.longitudinal_protocol()
    lon = lon.replace(zero_along_mm=ZERO_POINTS[zero] * lon.length_mm)
    probe = sim.vlm_probe(0.65)
    taxels = jnp.asarray(np.asarray(probe.taxel_positions_mm), jnp.float32)
    t_f, t_p, t_t = (jnp.asarray(a, jnp.float32) for a in (
        lon.force_time(), lon.position_time(), lon.tactile_time()))
    base = sim.ecoflex_phantom(nodule_depth_mm=[5.0], nodule_x_mm=[0.0], nodule_y_mm=[0.0])
    params = SignalParams()
    rng = np.random.default_rng(seed)
    depth_site = rng.uniform(2.0, 8.0, n_sites)
    idx = [(s, k, r) for s in range(n_sites) for k in range(len(STIFFNESSES))
           for r in range(repeats)]
    site = np.asarray([s for s, _, _ in idx])
    ks = np.asarray([STIFFNESSES[k] for _, k, _ in idx], np.float32)
    depth = depth_site[site]
    keys = jnp.stack([jax.random.key(seed * 100000 + i) for i in range(len(idx))])
    skeys = jnp.stack([jax.random.key(seed * 1000 + 7 + s) for s in site])
    x0 = -lon.sweep_sign * 0.5 * lon.length_mm

    def one(key, surf_key, d, k):
        surface = sim.random_surface(surf_key)
        ph = base._replace(surface=surface, nodule_depth_mm=jnp.asarray([d], jnp.float32))
        pr = probe._replace(stiffness=k)
        raw = sim.simulate_raw(key, ph, pr, lon, jnp.asarray([x0, 0.0], jnp.float32))
        feat = process_arrays(t_f, raw.force_n, t_p, raw.x_mm, raw.y_mm,
                              jnp.float32(lon.speed_mm_s), t_t, raw.tactile, taxels, 1.0,
                              direction="longitudinal", params=params, nan_free=True)
        heights = surface_height_mm(surface, jnp.asarray([x0, 0.0, 10.0 * lon.sweep_sign]),
                                    jnp.zeros(3))
        return feat, raw.force_n, heights

    t0 = time.perf_counter()
    run = jax.jit(jax.vmap(one))
    d32, k32 = jnp.asarray(depth, jnp.float32), jnp.asarray(ks)
    n, b = len(idx), BATCH
    pad = -n % b  # whole batches: one compiled shape
    idx_all = np.concatenate([np.arange(n), np.zeros(pad, int)])
    parts = [run(keys[idx_all[i:i + b]], skeys[idx_all[i:i + b]], d32[idx_all[i:i + b]],
                 k32[idx_all[i:i + b]]) for i in range(0, n + pad, b)]
    feat, force, heights = jax.tree.map(lambda *a: np.concatenate(a)[:n], *parts)
    seconds = time.perf_counter() - t0
    out = {"site": site, "depth": depth, "k": ks.astype(float),
           "log_f": np.log(np.maximum(np.asarray(feat.prominence, float), 1e-4))}
    out.update(_shape_features(np.asarray(force, float), np.asarray(t_f, float),
                               np.asarray(feat.sweep_start, float),
                               np.asarray(feat.sweep_end, float),
                               np.asarray(feat.t_peak, float), lon.speed_mm_s))
    h = np.asarray(heights, float) + ZERO_SD_MM * rng.standard_normal(np.shape(heights))
    out["zero_start"], out["touch_nodule"], out["touch_past"] = h[:, 0], h[:, 1], h[:, 2]
    out["peak_width"] = np.asarray(feat.peak_width_mm, float)
    tm = np.asarray(feat.tactile_map_normalised, float)
    out["tactile_sd"] = tm.std(axis=1) if tm.ndim == 2 and tm.shape[1] else np.zeros(len(idx))
    return out, seconds


def _shape_features(force, t, start, end, t_peak, speed):
    """Baseline, width, area, asymmetry and position of each sweep's peak (numpy)."""
    from scipy.signal import savgol_filter

    n = force.shape[0]
    cols = {k: np.zeros(n) for k in ("base_start", "base_end", "base_slope", "width", "area",
                                     "asymmetry", "position")}
    dt = float(t[1] - t[0])
    for i in range(n):
        w = (t >= start[i]) & (t <= end[i])
        tw, fw = t[w], savgol_filter(force[i], 501, 3)[w]
        m = max(int(0.2 * tw.size), 2)
        b0, b1 = float(np.median(fw[:m])), float(np.median(fw[-m:]))
        base = np.interp(tw, [tw[0], tw[-1]], [b0, b1])
        above = fw - base
        ip = int(np.argmin(np.abs(tw - t_peak[i])))
        half = 0.5 * above[ip]
        left = ip - np.argmax(above[ip::-1] < half) if np.any(above[:ip + 1] < half) else 0
        right = ip + np.argmax(above[ip:] < half) if np.any(above[ip:] < half) else tw.size - 1
        pos = np.clip(above, 0.0, None)
        a_l, a_r = pos[:ip].sum() * dt, pos[ip:].sum() * dt
        cols["base_start"][i], cols["base_end"][i] = b0, b1
        cols["base_slope"][i] = (b1 - b0) / max(tw[-1] - tw[0], 1e-9)
        cols["width"][i] = (right - left) * dt * speed  # mm
        cols["area"][i] = (a_l + a_r) * speed  # N mm
        cols["asymmetry"][i] = (a_r - a_l) / max(a_l + a_r, 1e-9)
        cols["position"][i] = (t_peak[i] - 0.5 * (tw[0] + tw[-1])) * speed  # mm
    return cols


def _design(cols: list[np.ndarray]) -> np.ndarray:
    x = np.stack(cols, 1)
    x = (x - x.mean(0)) / np.maximum(x.std(0), 1e-12)
    quad = [x[:, i] * x[:, j] for i in range(x.shape[1]) for j in range(i, x.shape[1])]
    return np.column_stack([np.ones(len(x)), x, *quad])


def cv_predict(cols, y, groups, folds: int = 5, lam: float = 1e-2) -> np.ndarray:
    """Grouped k-fold ridge predictions of ``y`` from the quadratic design of ``cols``."""
    x = _design(cols)
    pred = np.zeros_like(y, dtype=float)
    uniq = np.unique(groups)
    fold_of = {g: i % folds for i, g in enumerate(np.random.default_rng(0).permutation(uniq))}
    f = np.asarray([fold_of[g] for g in groups])
    for k in range(folds):
        tr, te = f != k, f == k
        a = x[tr].T @ x[tr] + lam * len(y) * np.eye(x.shape[1])
        a[0, 0] -= lam * len(y)  # the intercept unpenalised
        beta = np.linalg.solve(a, x[tr].T @ y[tr])
        pred[te] = x[te] @ beta
    return pred


def measure(data: dict) -> list[dict]:
    site, depth, k, lf = data["site"], data["depth"], data["k"], data["log_f"]
    # the site's offset: its mean residual of log F against (depth, K) across sites
    resid = lf - cv_predict([depth, k], lf, site)
    offset_site = np.asarray([resid[site == s].mean() for s in np.unique(site)])
    offset = offset_site[np.searchsorted(np.unique(site), site)]
    rows = []
    for name, extra in FEATURE_SETS.items():
        cols = [lf, k] + [data[c] for c in extra]
        d_hat = np.clip(cv_predict(cols, depth, site), 2.0, 8.0)
        # the site's offset from its sweeps' features (site means of the features)
        o_hat = cv_predict([k, depth] + [data[c] for c in extra], offset, site) if extra \
            else np.zeros_like(offset)
        ss = np.sum((offset - offset.mean()) ** 2)
        rows.append({"features": name, "depth_rmse_mm": float(np.sqrt(np.mean(
            (d_hat - depth) ** 2))), "depth_rmse_site_mean_mm": float(np.sqrt(np.mean([
                (d_hat[site == s].mean() - depth[site == s][0]) ** 2 for s in np.unique(site)]))),
            "offset_r2": float(1 - np.sum((o_hat - offset) ** 2) / ss) if extra else 0.0,
            "offset_rmse": float(np.sqrt(np.mean((o_hat - offset) ** 2)))})
    rows[0]["offset_sd"] = float(offset.std())
    return rows


def write(rows, meta, out: Path) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1)
                                        + "\n")
    lines = ["# What more of each sweep tells about depth and the site's offset, the zero "
             + ZERO_TEXT[meta.get("zero", "start")], "",
             f"{meta['date']}; {meta['machine']}. Command: `{meta['command']}` "
             f"({meta['seconds']:.0f} s, of which {meta['simulate_s']:.0f} s simulating). "
             "Generated by benchmarks/sweep_information.py (its docstring has the design).",
             "",
             f"{meta['sites']} fresh sites (own surface, depth uniform in [2, 8] mm), "
             f"longitudinal sweeps at {list(STIFFNESSES)} Nm/rad x {meta['repeats']} repeats, "
             f"the zero found {ZERO_TEXT[meta.get('zero', 'start')]}; "
             "grouped 5-fold ridge on quadratic features. Site offset sd (log F): "
             f"{rows[0]['offset_sd']:.3f}.", "",
             "| features (with log F and K) | depth RMSE per sweep (mm) | depth RMSE of the "
             "site's mean (mm) | site offset R^2 | site offset RMSE (log F) |",
             "|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['features']} | {r['depth_rmse_mm']:.3f} | "
                     f"{r['depth_rmse_site_mean_mm']:.3f} | {r['offset_r2']:.2f} | "
                     f"{r['offset_rmse']:.3f} |")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sites", type=int, default=120)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--seed", type=int, default=31)
    p.add_argument("--zero", choices=tuple(ZERO_TEXT), default="start",
                   help="where the sweeps find their zero (default start)")
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    from common import machine

    t0 = time.perf_counter()
    data, sim_s = simulate(args.sites, args.repeats, args.seed, args.zero)
    rows = measure(data)
    meta = {"date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
            "machine": machine(), "sites": args.sites, "repeats": args.repeats,
            "seed": args.seed, "zero": args.zero, "simulate_s": sim_s,
            "seconds": time.perf_counter() - t0,
            "command": f"python benchmarks/sweep_information.py --sites {args.sites} "
                       f"--repeats {args.repeats}"
                       + (f" --zero {args.zero}" if args.zero != "start" else "")}
    out = Path(args.out) if args.out else (
        Path(__file__).parent / "results"
        / ("sweep_information" + ("" if args.zero == "start" else f"_zero_{args.zero}")))
    write(rows, meta, out)
    for r in rows:
        print(r)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
