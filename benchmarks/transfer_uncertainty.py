"""What a transfer from 25 sweeps says it does not know, against what it gets wrong.

On an unseen tissue of ``benchmarks/lab_models.py`` (``--tissue``: its TISSUES, default
soft; ``--zero``: the longitudinal zero over the nodule, ``palpate``'s default, or at the
sweep's start, the paper's, for every sweep and the shipped model of that zero), a full refit
(``sites:5,5``, as ``jaxpalp fit``) stands for the tissue's truth: its mean log F per
condition and stiffness, its mean log W, its site effect. Each of ``--draws`` transfers of
the shipped model starts from its own 25-sweep campaign (a fresh campaign key and draw: the
sweeps' lines and surfaces differ) and states two uncertainties the belief shares over a
session's sweeps:

- ``SiteFit.curve_var``: the posterior variance of the moved log F curve per condition
  (``fitting.site.curve_variance``);
- ``WidthFit.shift_var``: the posterior variance of the moved mean log W per condition
  beyond gamma times the curve's error (``fitting.width.transfer_width``: the width term
  is anchored on the moved curve at site node 0, as the refit's is on its own, so its mean
  errs by gamma times that curve's error by design).

For each, the table gives the realised error (transfer minus refit, averaged over the
stiffness levels; for W, less gamma times the node-0 curve's error) in units of its stated
sd: a calibrated statement has z of RMS 1 over the draws and conditions (the refit's own
curve sd, a fifth of the transfer's or less, is neglected). The mean over the levels lets
errors of opposite sign at the soft and the stiff levels cancel, while a session sweeps at
the levels its rule takes (min-variance the soft ones, eig the stiff ones): a second table
scores each level's own error against the same stated sd. Beside them, over the draws and
conditions, the correlation of the mean log W's error with the node-0 curve's and the slope
of one on the other: the belief's width term takes the W error as gamma times the curve's
(``models.width.WidthFit.width_effect``). Every transfer is made
twice: with the site effect it carries from the source
(what ``jaxpalp transfer`` does) and with the tissue's own (the refit's sigma and omega,
what a lab with a sites campaign of the new tissue could carry), so the table shows how
much of the stated uncertainty is the source's site variance.

The transfer moves the source's width term with its moved curve by gamma
(``transfer_width``'s follow term) and fits a level and a depth slope on top; whether the
tissue's own change of the mean log W follows its change of log F so is measured on the
truth itself: the refit's mean log W and curve at node 0 minus the source's, Dm and Dmu per
(stiffness, condition), and the RMS of what a level and a depth slope leave of Dm (what the
transfer without the follow term cannot state) and of Dm - gamma Dmu (what it leaves with it).

Both transfers of every draw then palpate in closed loop as ``palpate --model`` runs them
(``lab_models``' ``+site+width+x`` variant: trace level, fresh sites, depths uniform in
[2, 8] mm, eig rule or ``--rule``), ``EPISODES_PER_DRAW`` nodule episodes per draw: the
coverage of a transfer from 25 sweeps as a method, over its draws, not one draw's.

Usage: ``python benchmarks/transfer_uncertainty.py [--draws 8] [--tissue soft|stiff]
[--zero nodule|start] [--rule eig|min_variance]`` (writes
benchmarks/results/transfer_uncertainty.md and .json, ``_stiff`` for that tissue,
``_zero_start`` for that zero, ``_min_variance`` for the paper's rule).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import time
from pathlib import Path

import numpy as np
from lab_models import (
    KEYS,
    SIZES,
    TISSUES,
    ZERO_TEXT,
    _longitudinal_zero,
    _zero_along_mm,
    episode_cells,
    loop_setup,
    run_variant,
    score,
    variants_of,
)

STREAM = 17  #: campaign key stride between draws
#: Closed-loop nodule episodes per draw (and an eighth as many without a nodule).
EPISODES_PER_DRAW = 40


def _log_mean_curve(model, depths, ks):
    """The model's mean over its posterior draws of log E[F] per (stiffness, condition)."""
    from fitting.site import log_mean_curves
    from jaxpalp.grid import Grid

    grid = Grid(np.asarray(depths, float), np.asarray(ks, float), k_detect=float(ks[0]))
    return log_mean_curves(model, grid, "longitudinal").mean(0)


def _errors(model, truth, depths, ks) -> dict:
    """Per condition, the transfer's F curve and W errors and their stated sds."""
    from fitting.width import log_f_reference
    from models.site import site_fit_of
    from models.width import width_fit_of

    site = site_fit_of(model)
    width = width_fit_of(model)
    d = np.asarray(site.depths_mm, float)
    nod = np.isfinite(d)
    order = np.argsort(d[nod])
    # (stiffness, condition) errors; the tables score them per condition (their mean over
    # the levels) and per level (each level's, against the same per-condition sd: the
    # belief states one per cell, whatever the level a session sweeps at)
    f_err_k = _log_mean_curve(model, depths, ks) - truth["log_f"]
    f_sd = np.sqrt(np.asarray(site.curve_var, float)[nod][order])
    w_loc = width.loc_on(depths, ks)[:, :-1]
    w_err_k = w_loc - truth["log_w"]
    # both width terms are anchored on their model's curve at site node 0 (mu): the moved
    # mean log W errs by gamma times that curve's error by design, and shift_var states
    # what is beyond it
    mu_err_k = log_f_reference(model, site, depths, ks) - truth["mu"]
    beyond_k = w_err_k - width.gamma_on(depths)[None, :] * mu_err_k
    w_sd = np.sqrt(np.interp(depths, width.depths_mm, width.shift_var))
    return {"f_err": f_err_k.mean(0).tolist(), "f_sd": f_sd.tolist(),
            "w_err": w_err_k.mean(0).tolist(), "mu_err": mu_err_k.mean(0).tolist(),
            "w_beyond_err": beyond_k.mean(0).tolist(), "w_sd": w_sd.tolist(),
            "f_err_by_level": f_err_k.tolist(), "w_beyond_err_by_level": beyond_k.tolist(),
            "sigma": np.asarray(site.sigma, float)[nod][order].tolist(),
            "gamma": float(np.mean(width.gamma))}


def tissue_move(source, truth: dict, depths, ks) -> dict:
    """What a level and a depth slope leave of the tissue's change of the mean log W, Dm
    (truth minus source per (stiffness, condition)), and of Dm - gamma Dmu (Dmu: the change
    of the curve at site node 0): RMS over the table and per stiffness level."""
    from fitting.width import log_f_reference
    from models.site import site_fit_of
    from models.width import width_fit_of

    width = width_fit_of(source)
    d_m = truth["log_w"] - width.loc_on(depths, ks)[:, :-1]
    d_mu = truth["mu"] - log_f_reference(source, site_fit_of(source), depths, ks)
    dz = (depths - 0.5 * (depths[0] + depths[-1])) / (0.5 * (depths[-1] - depths[0]))
    a = np.stack([np.ones(d_m.size), np.broadcast_to(dz, d_m.shape).ravel()], axis=1)
    out = {}
    for name, x in (("alone", d_m), ("follow", d_m - width.gamma_on(depths)[None, :] * d_mu)):
        coef, *_ = np.linalg.lstsq(a, x.ravel(), rcond=None)
        r = (x.ravel() - a @ coef).reshape(x.shape)
        out[name] = {"rms": float(np.sqrt(np.mean(r**2))),
                     "rms_by_level": np.sqrt(np.mean(r**2, axis=1)).tolist()}
    return out


def run(draws: int, log, tissue: dict, zero_name: str = "nodule", rule: str = "eig") -> dict:
    import jax

    from fitting.data import from_campaign
    from fitting.site import fit_campaign_site_effect, sites_dataset
    from fitting.svi import fit_svi
    from fitting.transfer import few_shot, transfer
    from fitting.width import fit_campaign_width, log_f_reference
    from jaxpalp.sim import campaign
    from models import load_default
    from models.site import site_fit_of

    size = SIZES["full"]
    ks = np.asarray(size["stiffnesses"], float)
    zero = _longitudinal_zero(_zero_along_mm(zero_name))
    t0 = time.perf_counter()
    ds = sites_dataset(jax.random.key(KEYS["sites"]), n_sites=size["sites"],
                       n_repeats=size["repeats"], stiffnesses=tuple(ks),
                       phantom_overrides=tissue, protocol_overrides=zero)
    refit = fit_svi(from_campaign(ds), seed=0, name="lab refit")
    own_site = fit_campaign_site_effect(ds, seed=0)
    width = fit_campaign_width(ds, refit, own_site, seed=0)
    d = np.asarray(own_site.depths_mm, float)
    depths = np.sort(d[np.isfinite(d)])
    truth = {"log_f": _log_mean_curve(refit, depths, ks),
             "log_w": width.loc_on(depths, ks)[:, :-1],
             "mu": log_f_reference(refit, own_site, depths, ks)}
    log(f"refit on the sites campaign ({time.perf_counter() - t0:.0f} s)")
    source = load_default(zero_name)
    move = tissue_move(source, truth, depths, ks)
    own = dataclasses.replace(own_site, curve_var=None)
    setup = loop_setup(size, zero_name, tissue)
    cells = episode_cells(EPISODES_PER_DRAW, setup["grid"])
    loops = {"carried": [], "own": []}
    rows = []
    for r in range(draws):
        t0 = time.perf_counter()
        few = campaign(jax.random.key(KEYS["few"] + STREAM * r), n_trials=size["few_trials"],
                       stiffnesses=tuple(ks), site_range_mm=0.0, phantom_overrides=tissue,
                       protocol_overrides=zero, progress=False).dataset
        cal = few_shot(few, size["n_few"], jax.random.key(KEYS["draw"] + r))
        row = {"draw": r}
        for name, site in (("carried", "source"), ("own", own)):
            moved = transfer(source, cal, seed=r, site=site, name=name)
            row[name] = _errors(moved, truth, depths, ks)
            tables, variants = variants_of(moved, site_fit_of(moved), setup["grid"], False)
            key = jax.random.fold_in(jax.random.key(KEYS["episodes"]), r)
            out, xy = run_variant(setup, tables, variants["+site+width+x"], rule, cells, key,
                                  chunk=64)
            loops[name].append((out, xy))
            row[name]["closed_loop"] = score(out, setup["grid"], xy=xy)["overall"]
        rows.append(row)
        log(f"draw {r} ({time.perf_counter() - t0:.0f} s)")
    pooled = {}
    for name, runs in loops.items():
        outs = [o for o, _ in runs]
        out = type(outs[0])(*[np.concatenate([np.asarray(getattr(o, f)) for o in outs])
                              for f in outs[0]._fields])
        pooled[name] = score(out, setup["grid"], xy=np.concatenate([xy for _, xy in runs]))
    return {"depths_mm": depths.tolist(), "stiffnesses": ks.tolist(),
            "tissue_sigma": rows[0]["own"]["sigma"], "tissue_move": move,
            "draws": rows, "closed_loop": pooled}


def summary(res: dict) -> dict:
    """RMS z and RMS error over the draws and conditions, per quantity and site effect;
    the F and W errors' correlation and the slope of W on F (through 0), per site
    effect."""
    out = {}
    for name in ("carried", "own"):
        f = np.asarray([r[name]["mu_err"] for r in res["draws"]]).ravel()
        w = np.asarray([r[name]["w_err"] for r in res["draws"]]).ravel()
        out[f"{name}_joint"] = {"correlation": float(np.corrcoef(f, w)[0, 1]),
                                "slope": float(np.sum(f * w) / np.sum(f * f)),
                                "gamma": float(np.mean([r[name]["gamma"]
                                                        for r in res["draws"]]))}
        for q, key in (("f", "f_err"), ("w", "w_beyond_err")):
            e = np.asarray([r[name][key] for r in res["draws"]])
            s = np.asarray([r[name][f"{q}_sd"] for r in res["draws"]])
            ek = np.asarray([r[name][f"{key}_by_level"] for r in res["draws"]])  # (R, K, C)
            out[f"{name}_{q}"] = {"rms_error": float(np.sqrt(np.mean(e**2))),
                                  "rms_sd": float(np.sqrt(np.mean(s**2))),
                                  "rms_z": float(np.sqrt(np.mean((e / s) ** 2))),
                                  "rms_z_by_depth": np.sqrt(np.mean((e / s) ** 2, 0)).tolist(),
                                  "rms_z_by_level": np.sqrt(np.mean(
                                      (ek / s[:, None, :]) ** 2, axis=(0, 2))).tolist()}
    return out


def write(res: dict, meta: dict, out: Path) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    summ = summary(res)
    out.with_suffix(".json").write_text(json.dumps({"meta": meta, "results": res,
                                                    "summary": summ}, indent=1) + "\n")
    dep = res["depths_mm"]
    t = meta["tissue"]
    src = res["draws"][0]["carried"]["sigma"]
    lines = [
        "# What a transfer from 25 sweeps says it does not know",
        "",
        f"{meta['date']}; {meta['machine']}. Command: `{meta['command']}` "
        f"({meta['seconds']:.0f} s). Generated by benchmarks/transfer_uncertainty.py (its "
        "docstring has the design).",
        "",
        f"Tissue {meta['tissue_name']} of benchmarks/lab_models.py (shear modulus "
        f"{t['shear_modulus_kpa']} kPa, {t['thickness_mm']:g} mm), zero {meta['zero_text']}; "
        f"{len(res['draws'])} transfers of the shipped model, each from its own 25-sweep "
        "campaign; the truth: a refit on a sites:5,5 campaign. Error: transfer minus refit, "
        "per condition (mean over the "
        "stiffness levels; level by level below); sd: the transfer's stated one; z = error / "
        "sd (calibrated: RMS 1).",
        "",
        "Site effect sigma (sd of log F between lines) per condition "
        + ", ".join(f"{v:g} mm" for v in dep) + ": carried from the source "
        + " / ".join(f"{v:.3f}" for v in src) + "; the tissue's own "
        + " / ".join(f"{v:.3f}" for v in res["tissue_sigma"]) + ".",
        "",
        "| site effect in the transfer | quantity | RMS error | RMS stated sd | RMS z | "
        "RMS z per condition |",
        "|---|---|---|---|---|---|",
    ]
    per_level = ["", "The same errors level by level (each stiffness level's own error, not "
                 "their mean, against the same stated sd), RMS z per stiffness level "
                 + " / ".join(f"{k:g}" for k in res["stiffnesses"]) + " Nm/rad:", "",
                 "| site effect in the transfer | quantity | RMS z per stiffness level |",
                 "|---|---|---|"]
    label = {"carried": "carried from the source (jaxpalp transfer)",
             "own": "the tissue's own (oracle)"}
    qname = {"f": "log F curve (curve_var)",
             "w": "mean log W beyond gamma x the curve's error (shift_var)"}
    for name in ("carried", "own"):
        for q in ("f", "w"):
            s = summ[f"{name}_{q}"]
            lines.append(f"| {label[name]} | {qname[q]} | {s['rms_error']:.4f} | "
                         f"{s['rms_sd']:.4f} | {s['rms_z']:.2f} | "
                         + " / ".join(f"{v:.2f}" for v in s["rms_z_by_depth"]) + " |")
            per_level.append(f"| {label[name]} | {qname[q]} | "
                             + " / ".join(f"{v:.2f}" for v in s["rms_z_by_level"]) + " |")
    lines += per_level
    lines += ["", "The two errors together, over the draws and conditions: the mean log W's "
              "and the curve's at site node 0 (mu, what the width term is anchored on; the "
              "belief's width term takes the W error as gamma times the curve's):", "",
              "| site effect in the transfer | correlation of F and W errors | slope of W "
              "error on F error | gamma (mean over the conditions) |", "|---|---|---|---|"]
    for name in ("carried", "own"):
        j = summ[f"{name}_joint"]
        lines.append(f"| {label[name]} | {j['correlation']:.2f} | {j['slope']:.2f} | "
                     f"{j['gamma']:.2f} |")
    mv = res.get("tissue_move")
    if mv is not None:
        lines += ["", "The tissue's own change of the mean log W from the source's (Dm, per "
                  "stiffness and condition, the refit's minus the shipped model's) against its "
                  "change of the curve at site node 0 (Dmu): the RMS of what a level and a "
                  "depth slope leave (what the transfer fits), RMS per stiffness level "
                  + " / ".join(f"{k:g}" for k in res["stiffnesses"]) + " Nm/rad:", "",
                  "| the width's change | RMS left | RMS left per stiffness level |",
                  "|---|---|---|"]
        for key, text in (("alone", "Dm (a level and a slope alone)"),
                          ("follow", "Dm - gamma Dmu (following the curve, the transfer's)")):
            lines.append(f"| {text} | {mv[key]['rms']:.4f} | "
                         + " / ".join(f"{v:.4f}" for v in mv[key]["rms_by_level"]) + " |")
    lines += ["", f"Closed loop, as `palpate --model` runs each transfer ({EPISODES_PER_DRAW} "
              f"nodule episodes per draw at fresh sites, depths uniform in [2, 8] mm, "
              f"{meta.get('rule', 'eig').replace('_', '-')} rule, "
              "+site+width+x), pooled over the draws; the last column: each draw's own.", "",
              "| site effect in the transfer | RMSE (mm) | mean error (mm) | 90 % coverage | "
              "50 % coverage | median sweeps | (x, y) RMSE (mm) | 90 % coverage per draw |",
              "|---|---|---|---|---|---|---|---|"]
    for name in ("carried", "own"):
        o = res["closed_loop"][name]["overall"]
        per = " / ".join(f"{r[name]['closed_loop']['coverage_90']:.2f}" for r in res["draws"])
        lines.append(f"| {label[name]} | {o['rmse_mm']:.3f} | {o['mean_error_mm']:+.3f} | "
                     f"{o['coverage_90']:.2f} | {o['coverage_50']:.2f} | "
                     f"{o['sweeps_median']:.1f} | {o['xy_rmse_mm']:.2f} | {per} |")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--draws", type=int, default=8)
    p.add_argument("--tissue", choices=tuple(TISSUES), default="soft",
                   help="the unseen tissue (lab_models.TISSUES; default soft)")
    p.add_argument("--rule", choices=("eig", "min_variance"), default="eig",
                   help="the closed loop's stiffness rule (default eig, palpate's)")
    p.add_argument("--zero", choices=tuple(ZERO_TEXT), default="nodule",
                   help="where every longitudinal sweep finds its zero (default nodule)")
    p.add_argument("--out", default=None, help="results path without suffix (default "
                   "benchmarks/results/transfer_uncertainty)")
    args = p.parse_args(argv)
    if args.draws < 1:
        p.error("--draws: expected an integer >= 1")
    from common import machine

    t_start = time.perf_counter()

    def log(msg):
        print(f"[{time.perf_counter() - t_start:7.0f} s] {msg}", flush=True)

    res = run(args.draws, log, TISSUES[args.tissue], args.zero, args.rule)
    meta = {"date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
            "machine": machine(), "command": "python benchmarks/transfer_uncertainty.py "
            f"--draws {args.draws}" + (f" --tissue {args.tissue}" if args.tissue != "soft"
                                       else "") + (f" --zero {args.zero}" if args.zero != "nodule"
                                                   else "")
            + (f" --rule {args.rule}" if args.rule != "eig" else ""),
            "seconds": time.perf_counter() - t_start, "tissue": TISSUES[args.tissue],
            "tissue_name": args.tissue, "zero": args.zero, "rule": args.rule,
            "zero_text": "over the nodule" if args.zero == "nodule" else ZERO_TEXT[args.zero],
            "keys": KEYS, "stream": STREAM}
    name = ("transfer_uncertainty" + ("" if args.tissue == "soft" else f"_{args.tissue}")
            + ("" if args.zero == "nodule" else f"_zero_{args.zero}")
            + ("" if args.rule == "eig" else f"_{args.rule}"))
    out = Path(args.out) if args.out else Path(__file__).parent / "results" / name
    write(res, meta, out)
    log(f"wrote {out}.md")
    for k, v in summary(res).items():
        if k.endswith("_joint"):
            print(f"{k}: correlation {v['correlation']:.2f}, slope {v['slope']:.2f}, "
                  f"gamma {v['gamma']:.2f}")
            continue
        print(f"{k}: RMS z {v['rms_z']:.2f} (error {v['rms_error']:.4f}, sd {v['rms_sd']:.4f})")
    for k, v in res["closed_loop"].items():
        o = v["overall"]
        print(f"closed loop, {k}: RMSE {o['rmse_mm']:.3f} mm, mean error "
              f"{o['mean_error_mm']:+.3f} mm, 90 % {o['coverage_90']:.2f}, "
              f"50 % {o['coverage_50']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
