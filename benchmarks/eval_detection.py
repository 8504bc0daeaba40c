"""Detection on weak nodules: the paper's fixed lateral rule against the
information-chosen lateral stiffness and a second lateral sweep when P(N) is ambiguous.

For each weak phantom two campaigns are simulated (``jaxpalp.sim.campaign``, two keys: two
phantoms of the same material, other surfaces and nodule sites); a full refit
(``fitting.svi.fit_svi`` on ``fitting.data.from_campaign``) on one palpates the other in
closed loop as ``fitting.transfer.closed_loop`` does (Algorithm 1 with the model's
predictive tables, each sweep resampling a held-out trial's prominence), and the folds are
swapped. The controllers share every fold's episode key (common random numbers):

- (a) ``paper``: the paper's rule (lateral sweeps at K_detect, IG stopping rule);
- (b) ``info``: the lateral stiffness maximising I(F_K; N) (``lateral_rule="info"``);
- (c) ``ambiguous1`` / ``ambiguous2`` / ``ambiguous3``: K_detect, up to 1 / 2 / 3 sweeps
  past the IG criterion while P(N) is ambiguous (``ambiguous_sweeps``);
- (d) ``both1`` / ``both2`` / ``both3``: (b) and (c); ``both1`` is ``palpate``'s
  (``jaxpalp.controller.DETECTION_DEFAULTS``).

Reported per phantom and controller: detection rate per depth, false-positive rate,
median sweeps, depth RMSE over the detected episodes (the longitudinal rule is the
paper's min-variance in all four), and the first lateral sweep's I(F; N) at K_detect and
at the best level under the flat belief (how weak the phantom is for the model).

Usage::

    python benchmarks/eval_detection.py [--reduced] [--cache DIR] [--phantoms NAME ...]
                                        [--simulate-only]

Writes ``benchmarks/results/detection.md`` and ``.json`` (``detection_reduced.*`` with
``--reduced``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
sys.path.insert(0, str(HERE))

#: name -> (phantom, probe, surface, protocol overrides, description). ``weak9`` is
#: ``transfer_config.WEAK``, the transfer evaluation's weak-nodule target; the others are
#: weaker and noisier: twice the surface roughness and the F/T sensor's noise, smaller
#: nodules; then (``rough``) a surface rough enough (0.8-1.5 mm rms against 0.12) that a
#: no-nodule sweep's prominence overlaps a nodule's, more sensor noise and, for the 7 mm
#: nodules, a shallower lateral indentation.
_LAYER = {"thickness_mm": 32.0}
PHANTOMS = {
    "weak9": ({"nodule_diameter_mm": 9.0, **_LAYER}, {}, {}, {},
              "9 mm nodules, 32 mm layer"),
    "weak9_noisy": ({"nodule_diameter_mm": 9.0, **_LAYER}, {"force_noise_n": 0.012},
                    {"rms_mm": 0.24}, {},
                    "9 mm nodules, 32 mm layer, surface 0.24 mm rms, force noise 0.012 N"),
    "weak7_noisy": ({"nodule_diameter_mm": 7.0, **_LAYER}, {"force_noise_n": 0.012},
                    {"rms_mm": 0.24}, {},
                    "7 mm nodules, 32 mm layer, surface 0.24 mm rms, force noise 0.012 N"),
    "weak9_rough": ({"nodule_diameter_mm": 9.0, **_LAYER}, {"force_noise_n": 0.03},
                    {"rms_mm": 0.8}, {},
                    "9 mm nodules, 32 mm layer, surface 0.8 mm rms, force noise 0.03 N"),
    "weak7_rough": ({"nodule_diameter_mm": 7.0, **_LAYER}, {"force_noise_n": 0.03},
                    {"rms_mm": 1.0}, {"lateral": {"indentation_mm": 15.0}, "longitudinal": {}},
                    "7 mm nodules, 32 mm layer, surface 1.0 mm rms, force noise 0.03 N, "
                    "lateral indentation 15 mm"),
    "weak7_rougher": ({"nodule_diameter_mm": 7.0, **_LAYER}, {"force_noise_n": 0.03},
                      {"rms_mm": 1.5}, {"lateral": {"indentation_mm": 15.0},
                                        "longitudinal": {}},
                      "7 mm nodules, 32 mm layer, surface 1.5 mm rms, force noise 0.03 N, "
                      "lateral indentation 15 mm"),
}
#: The controllers compared: name -> (lateral_rule, ambiguous_sweeps); the waiver with one
#: extra sweep (a second lateral sweep), with two and with three.
CONTROLLERS = {
    "paper": ("fixed", 0),
    "info": ("info", 0),
    "ambiguous1": ("fixed", 1),
    "ambiguous2": ("fixed", 2),
    "ambiguous3": ("fixed", 3),
    "both1": ("info", 1),
    "both2": ("info", 2),
    "both3": ("info", 3),
}
SIZES = {
    False: {"n_trials": 6, "stiffness_stride": 2, "n_episodes": 200, "n_draws": 32,
            "folds": 2},
    True: {"n_trials": 3, "stiffness_stride": 3, "n_episodes": 60, "n_draws": 8, "folds": 1},
}
#: Campaign keys of a phantom's two campaigns (fold f fits on KEYS[f], palpates the other).
KEYS = (7100, 7101)


def stiffness_levels(stride: int) -> tuple[float, ...]:
    """Every ``stride``-th paper level, with K_detect (0.68), nudged inside the probe's
    range as ``transfer_cache.simulate`` does (the simulator carries K in float32)."""
    from jaxpalp.grid import PAPER_STIFFNESSES

    ks = tuple(PAPER_STIFFNESSES[::stride])
    if 0.68 not in ks:
        ks = tuple(sorted({*ks, 0.68}))
    return tuple(float(np.clip(k, 0.65 + 1e-6, 0.94 - 1e-6)) for k in ks)


def simulate(name: str, key_seed: int, size: dict, cache: Path):
    """One campaign of phantom ``name`` (cached by name, key, size and simulator)."""
    import jax
    from transfer_cache import simulator_fingerprint

    from jaxpalp.sim.campaign import campaign
    from jaxpalp.sim.campaign_io import load_campaign, save_campaign

    ks = stiffness_levels(size["stiffness_stride"])
    n = int(size["n_trials"])
    path = cache / f"det_{name}_s{key_seed}_t{n}_k{len(ks)}_{simulator_fingerprint()}.nc"
    if path.is_file():
        return load_campaign(path)
    ph, probe, surface, protocol = PHANTOMS[name][:4]
    res = campaign(jax.random.PRNGKey(key_seed), stiffnesses=ks, n_trials=n,
                   phantom_overrides=ph, probe_overrides=probe, surface_overrides=surface,
                   protocol_overrides=protocol,
                   tissue=f"sim-{name}", progress=False, batch_size=len(ks) * 5 * n)
    cache.mkdir(parents=True, exist_ok=True)
    save_campaign(res.dataset, path)
    return res.dataset


def presence_information_flat(model, grid, n_draws: int) -> tuple[float, float, float]:
    """I(F_K; N) of the first lateral sweep (P(N) = 0.5, flat P(d)) under the model's
    predictive lateral table: (at K_detect, the best level's, the best level in Nm/rad)."""
    from jaxpalp import belief as belief_lib
    from jaxpalp import policy
    from models.table import predictive_table

    quad = policy.eig_quadrature(predictive_table(model, grid, "lateral", n_draws),
                                 presence=True)
    info = np.asarray(policy.presence_information(belief_lib.init(grid.n_depth), quad))
    best = int(np.argmax(info))
    return float(info[grid.k_detect_index]), float(info[best]), float(grid.stiffnesses[best])


def run(reduced: bool = False, *, cache: str | os.PathLike | None = None, seed: int = 0,
        phantoms: tuple[str, ...] | None = None, simulate_only: bool = False,
        log=print) -> dict:
    """Simulate, fit and palpate every phantom of ``phantoms`` with the four controllers;
    write the results (unless ``simulate_only``) and return them."""
    import jax
    from common import machine

    from fitting.data import from_campaign
    from fitting.svi import fit_svi
    from fitting.transfer import closed_loop
    from fitting.transfer.holdout import controller_grid

    size = SIZES[bool(reduced)]
    cache = Path(cache) if cache else Path(tempfile.gettempdir()) / "jaxpalp_detection_cache"
    names = tuple(PHANTOMS) if phantoms is None else tuple(phantoms)
    t_start = time.perf_counter()
    times = {"simulate (or load from the cache)": 0.0, "fit": 0.0, "closed loop": 0.0}
    load = [os.getloadavg()[0]]
    rows = {}
    for name in names:
        t0 = time.perf_counter()
        camps = [simulate(name, k, size, cache) for k in KEYS]
        times["simulate (or load from the cache)"] += time.perf_counter() - t0
        log(f"{name}: campaigns ready ({time.perf_counter() - t0:.0f} s)")
        if simulate_only:
            continue
        folds = []
        for f in range(int(size["folds"])):
            train, test = camps[f], camps[1 - f]
            t0 = time.perf_counter()
            model = fit_svi(from_campaign(train), seed=seed, progress=False)
            times["fit"] += time.perf_counter() - t0
            grid = controller_grid(test)
            fold = {"information_first_sweep": presence_information_flat(
                model, grid, size["n_draws"])}
            key = jax.random.key(seed + 100 * f)  # every controller on the same episodes
            for ctrl_name, (lateral_rule, ambiguous) in CONTROLLERS.items():
                t0 = time.perf_counter()
                r = closed_loop(model, test, key, n_episodes=size["n_episodes"],
                                n_draws=size["n_draws"], lateral_rule=lateral_rule,
                                ambiguous_sweeps=ambiguous)
                times["closed loop"] += time.perf_counter() - t0
                cases = r["summary"]["cases"]
                fold[ctrl_name] = {
                    "detection_by_depth": {c["case"]: c["detection_rate"] for c in cases
                                           if "detection_rate" in c},
                    "detection_rate": r["detection_rate"],
                    "false_positive_rate": r["false_positive_rate"],
                    "median_sweeps": r["median_sweeps"],
                    "rmse_mm": r["rmse_mm"],
                    "nodule_episodes": int(sum(c["episodes"] for c in cases
                                               if "detection_rate" in c)),
                }
                log(f"{name} fold {f} {ctrl_name}: detection {r['detection_rate']:.4f}, "
                    f"false pos. {r['false_positive_rate']:.4f}, median sweeps "
                    f"{r['median_sweeps']:.1f}, RMSE {r['rmse_mm']:.3f} mm")
            load.append(os.getloadavg()[0])
            folds.append(fold)
        rows[name] = {"description": PHANTOMS[name][4], "folds": folds,
                      "mean": _mean(folds)}
    out = {
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "machine": machine(),
        "load_average_1min": {"min": min(load), "max": max(load)},
        "command": "python benchmarks/eval_detection.py" + (" --reduced" if reduced else "")
                   + ("" if phantoms is None else " --phantoms " + " ".join(names)),
        "size": size, "controllers": {k: {"lateral_rule": v[0], "ambiguous_sweeps": v[1]}
                                      for k, v in CONTROLLERS.items()},
        "campaign_keys": KEYS, "seed": seed, "phantoms": rows,
        "timings_s": times, "total_s": time.perf_counter() - t_start,
    }
    if not simulate_only:
        stem = "detection_reduced" if reduced else "detection"
        RESULTS.mkdir(exist_ok=True)
        (RESULTS / f"{stem}.json").write_text(json.dumps(out, indent=1, default=float))
        (RESULTS / f"{stem}.md").write_text(markdown(out))
    return out


def _mean(folds: list[dict]) -> dict:
    """Per controller: the folds' mean detection (per depth), false positives, median
    sweeps and RMSE, and the missed episodes summed over the folds."""
    out = {"information_first_sweep": [float(np.mean([f["information_first_sweep"][i]
                                                      for f in folds])) for i in range(3)]}
    for c in CONTROLLERS:
        rs = [f[c] for f in folds]
        depths = rs[0]["detection_by_depth"]
        out[c] = {
            "detection_by_depth": {d: float(np.mean([r["detection_by_depth"][d] for r in rs]))
                                   for d in depths},
            **{k: float(np.mean([r[k] for r in rs])) for k in
               ("detection_rate", "false_positive_rate", "median_sweeps", "rmse_mm")},
            "missed": int(round(sum((1 - r["detection_rate"]) * r["nodule_episodes"]
                                    for r in rs))),
            "nodule_episodes": int(sum(r["nodule_episodes"] for r in rs)),
        }
    return out


LABELS = {
    "paper": "(a) paper: K_detect, IG stop",
    "info": "(b) lateral K by I(F; N)",
    "ambiguous1": "(c) K_detect, 1 sweep past the IG stop while P(N) ambiguous",
    "ambiguous2": "(c) K_detect, up to 2 sweeps past the IG stop",
    "ambiguous3": "(c) K_detect, up to 3 sweeps past the IG stop",
    "both1": "(d) (b) + (c), 1 sweep (palpate's)",
    "both2": "(d) (b) + (c), up to 2 sweeps",
    "both3": "(d) (b) + (c), up to 3 sweeps",
}


def markdown(out: dict) -> str:
    """The results as markdown: one table per phantom."""
    size = out["size"]
    lines = [
        "# Detection on weak nodules",
        "",
        f"{out['date']}; {out['machine']}; load average (1 min) "
        f"{out['load_average_1min']['min']:.1f} to {out['load_average_1min']['max']:.1f} "
        f"(2-core machine shared with other work). "
        f"Command: `{out['command']}`.",
        "",
        f"Per phantom two simulated campaigns (keys {out['campaign_keys'][0]}, "
        f"{out['campaign_keys'][1]}; {size['n_trials']} trials per cell at "
        f"{len(stiffness_levels(size['stiffness_stride']))} stiffness levels: the paper's 15 "
        f"with stride {size['stiffness_stride']}, and 0.68); a full refit "
        f"(fit_svi on from_campaign) on one palpates the other in closed loop "
        f"(fitting.transfer.closed_loop: predictive tables of {size['n_draws']} posterior "
        f"draws, each sweep resampling a held-out trial), {size['n_episodes']} episodes per "
        f"case (nodule at 2, 4, 6, 8 mm, and none), {size['folds']} fold(s) (fold f fits on "
        f"campaign key {out['campaign_keys'][0]} + f and palpates the other; mean shown, "
        f"missed: episodes summed over folds). Longitudinal rule: min-variance throughout; "
        f"every controller on the same episode keys. I(F; N): the first lateral sweep's "
        f"information about N (P(N) = 0.5, flat P(d)) at K_detect and at the best level "
        f"under the refit's predictive lateral table.",
        "",
    ]
    for name, row in out["phantoms"].items():
        m = row["mean"]
        i_kd, i_best, k_best = m["information_first_sweep"]
        lines += [f"## {name}: {row['description']}", "",
                  f"I(F; N) of the first lateral sweep: {i_kd:.3f} nats at K_detect, "
                  f"{i_best:.3f} nats at the best level ({k_best:.2f} Nm/rad; fold mean).",
                  ""]
        depths = list(m["paper"]["detection_by_depth"])
        lines += ["| controller | " + " | ".join(f"detection {d}" for d in depths)
                  + " | missed | false positives | median sweeps | depth RMSE (mm) "
                  "| per fold: detection / false positives |",
                  "|---" * (len(depths) + 6) + "|"]
        for c in CONTROLLERS:
            r = m[c]
            per_fold = "; ".join(
                f"{100 * f[c]['detection_rate']:.1f} % / {100 * f[c]['false_positive_rate']:.1f} %"
                for f in row["folds"])
            lines.append(
                f"| {LABELS[c]} | "
                + " | ".join(f"{100 * r['detection_by_depth'][d]:.1f} %" for d in depths)
                + f" | {r['missed']} of {r['nodule_episodes']} | "
                f"{100 * r['false_positive_rate']:.1f} % | {r['median_sweeps']:.1f} | "
                f"{r['rmse_mm']:.3f} | {per_fold} |")
        lines.append("")
    t = out["timings_s"]
    lines += ["Wall time (s): " + ", ".join(f"{k} {v:.0f}" for k, v in t.items())
              + f", total {out['total_s']:.0f}."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reduced", action="store_true", help="small campaigns, one fold")
    ap.add_argument("--cache", default=None, help="campaign cache folder")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--phantoms", nargs="+", choices=tuple(PHANTOMS), default=None)
    ap.add_argument("--simulate-only", action="store_true",
                    help="only simulate the campaigns into the cache")
    a = ap.parse_args(argv)
    run(a.reduced, cache=a.cache, seed=a.seed, phantoms=a.phantoms,
        simulate_only=a.simulate_only)
    return 0


if __name__ == "__main__":
    sys.exit(main())
