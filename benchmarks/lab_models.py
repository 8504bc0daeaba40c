"""A lab's own models on a tissue the project never saw, in closed loop at fresh sites.

The tissue: a softer, thicker silicone than the simulator's Ecoflex (shear modulus 0.75 x,
28 mm layer; nothing of the project was fitted on it). Two ways a lab gets its model:

- **full refit**: a ``sites:S,R`` calibration (``fitting.site.sites_dataset``: S lines x R
  repeats per condition and stiffness, what ``jaxpalp calibrate --protocol sites:S,R``
  gives), ``fit_svi`` on all of it and the site effect from its repeats
  (``fitting.site.fit_campaign_site_effect``), as ``jaxpalp fit`` does;
- **transfer from 25 sweeps**: the few-shot design's 25 labelled sweeps (``few_shot``) of
  a campaign whose longitudinal sweeps of one condition all run along one line and whose
  lateral ones take the paper's five shifts in turn (as a few-shot plan puts them: each
  condition's longitudinal sweeps share that line's error), transferred from the
  shipped model (``fitting.transfer.transfer``), which carries its site effect and, with
  it, integrates one site factor per line in the fit ("+lines"); "plain" is the transfer
  without either (every sweep independent); "own" is a diagnostic, the same transfer with
  the tissue's own site effect (the refit's sigma and omega) in place of the source's: what
  the carried site variance does to the transfer's intervals.

Closed loop: trace level (``jaxpalp.studies.episodes.trace_level``: raw simulated sweeps of
the tissue through the signal pipeline in the episode loop), each episode on an uneven
surface of its own (``trace_level``'s ``fresh_surfaces``) drawn from a key no campaign used,
every episode's nodule at a fresh random place and depth uniform in [2, 8] mm, the
longitudinal zero at the sweep's start (as ``jaxpalp calibrate`` finds it), the min-variance
rule; each model with and without its site effect (``+site``), every controller on the same
episode keys; ``+site+width`` adds the model's peak-width term (``jaxpalp.width``: fitted on
the sites campaign by ``fitting.width``, moved by the transfer's sweeps). Reported: depth
RMSE, mean error, coverage of the 90 % and 50 % credible intervals of the final P(d), median
sweeps, per 1 mm bin.

``--rule eig`` closes the loop with ``palpate``'s default rule instead of the paper's.
``--zero nodule`` changes one thing: every longitudinal sweep (the calibration's, the few
shots', the closed loop's) finds its zero indentation over the nodule, the middle of the
line (``jaxpalp.grid.ZERO_POINTS``), as ``palpate`` does with the shipped model, and the
transfer starts from the shipped model of that zero.

``--tissue stiff`` palpates a second unseen tissue (1.3 x Ecoflex's shear modulus, 23 mm)
instead of the softer, thicker default.

Usage: ``python benchmarks/lab_models.py [--size small|full] [--zero start|nodule]
[--rule eig] [--tissue soft|stiff]`` (writes benchmarks/results/lab_models.md and .json,
``lab_models_zero_nodule`` with ``--zero nodule``, ``_eig`` and ``_stiff`` suffixes;
small: a smoke run, not for the table).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import time
from pathlib import Path

import numpy as np

SIZES = {
    "small": dict(stiffnesses=(0.68, 0.80, 0.94), sites=2, repeats=3, few_trials=10,
                  n_few=25, transfers=1, episodes=16, chunk=16),
    "full": dict(stiffnesses=(0.65, 0.68, 0.74, 0.80, 0.87, 0.94), sites=5, repeats=5,
                 few_trials=25, n_few=25, transfers=1, episodes=320, chunk=64),
}
#: The target tissues (``jaxpalp.sim.ecoflex_phantom`` overrides; the simulator's Ecoflex
#: is 12.605 kPa, 25 mm): "soft" (the default) and "stiff".
TISSUES = {
    "soft": {"shear_modulus_kpa": round(0.75 * 12.605, 3), "thickness_mm": 28.0},
    "stiff": {"shear_modulus_kpa": round(1.3 * 12.605, 3), "thickness_mm": 23.0},
}
TISSUE = TISSUES["soft"]
KEYS = {"sites": 9100, "few": 9200, "surface": 9300, "episodes": 9400, "draw": 9500}
BIN_EDGES = (2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0)
ZERO_TEXT = {"start": "at the sweep's start", "nodule": "over the nodule (calibration, "
             "few shots and closed loop; the transfer from the shipped model of that zero)"}


def _metrics(err, lo90, hi90, lo50, hi50, true, sweeps) -> dict:
    ok = np.isfinite(err)
    e = err[ok]
    if e.size == 0:
        return {"n": 0}
    t = true[ok]
    return {"n": int(e.size), "rmse_mm": float(np.sqrt(np.mean(e**2))),
            "mean_error_mm": float(np.mean(e)),
            "coverage_90": float(np.mean((t >= lo90[ok]) & (t <= hi90[ok]))),
            "coverage_50": float(np.mean((t >= lo50[ok]) & (t <= hi50[ok]))),
            "sweeps_median": float(np.median(sweeps[ok]))}


def _intervals(p_depth, depths, mass):
    """Central credible interval of each P(d) on the grid (the cell edges half-way)."""
    from jaxpalp.grid import credible_interval

    return credible_interval(p_depth, depths, mass)


def score(out, grid, threshold: float = 0.8, xy=None) -> dict:
    """Overall and per-bin metrics of trace-level outcomes with continuous true depths;
    with the true nodule positions ``xy`` (n, 2) also the detected episodes' x, y and
    (x, y) RMSE."""
    depths = np.asarray(grid.depths, float)
    true = np.asarray(out.true_depth_mm, float)
    has = np.isfinite(true)
    det = np.asarray(out.p_nodule) >= threshold
    err = np.where(has & det, np.asarray(out.depth_mm, float) - true, np.nan)
    lo90, hi90 = _intervals(np.asarray(out.p_depth), depths, 0.9)
    lo50, hi50 = _intervals(np.asarray(out.p_depth), depths, 0.5)
    sw = np.asarray(out.sweeps, float)
    res = {"overall": _metrics(err, lo90, hi90, lo50, hi50, true, sw),
           "detection_rate": float(det[has].mean()) if has.any() else float("nan"),
           "false_positive_rate": float(det[~has].mean()) if (~has).any() else float("nan"),
           "bins": []}
    if xy is not None:
        dx = np.where(has & det, np.asarray(out.x_mm, float) - xy[:, 0], np.nan)
        dy = np.where(has & det, np.asarray(out.y_mm, float) - xy[:, 1], np.nan)
        fin = np.isfinite(dx) & np.isfinite(dy)
        res["overall"].update({
            "x_rmse_mm": float(np.sqrt(np.mean(dx[fin] ** 2))),
            "y_rmse_mm": float(np.sqrt(np.mean(dy[fin] ** 2))),
            "xy_rmse_mm": float(np.sqrt(np.mean(dx[fin] ** 2 + dy[fin] ** 2)))})
    for a, b in zip(BIN_EDGES[:-1], BIN_EDGES[1:], strict=True):
        m = has & (true >= a) & (true < b if b < BIN_EDGES[-1] else true <= b)
        sel = np.where(m, err, np.nan)
        res["bins"].append({"bin": f"[{a:g}, {b:g})", **_metrics(sel, lo90, hi90, lo50, hi50,
                                                                 true, sw)})
    return res


def _zero_along_mm(zero: str) -> float:
    """Where along a longitudinal sweep its zero is found (mm) for the reference ``zero``."""
    from jaxpalp import sim
    from jaxpalp.grid import ZERO_POINTS

    return ZERO_POINTS[zero] * sim.longitudinal_protocol().length_mm


def _longitudinal_zero(zero_mm: float) -> dict:
    """Campaign protocol overrides: the longitudinal sweeps' zero ``zero_mm`` along them."""
    return {"lateral": {}, "longitudinal": {"zero_along_mm": float(zero_mm)}}


def build_models(size: dict, log, zero: str = "start", tissue: dict = TISSUE) -> dict:
    """The lab's models of the tissue: {name: (FittedModel, SiteFit or None)}."""
    import jax

    from fitting.data import from_campaign
    from fitting.position import fit_campaign_position
    from fitting.site import curve_variance, fit_campaign_site_effect, sites_dataset
    from fitting.svi import fit_svi
    from fitting.transfer import few_shot, transfer
    from fitting.width import fit_campaign_width
    from jaxpalp.sim import campaign
    from models import load_default
    from models.position import with_position_fit
    from models.site import site_fit_of, with_site_fit
    from models.width import with_width_fit

    ks = size["stiffnesses"]
    t0 = time.perf_counter()
    zero_mm = _zero_along_mm(zero)
    ds = sites_dataset(jax.random.key(KEYS["sites"]), n_sites=size["sites"],
                       n_repeats=size["repeats"], stiffnesses=ks, phantom_overrides=tissue,
                       protocol_overrides=_longitudinal_zero(zero_mm))
    log(f"sites campaign {ds.attrs['design']}: {int(ds['valid'].sum())} valid sweeps "
        f"({time.perf_counter() - t0:.0f} s)")
    t0 = time.perf_counter()
    refit = fit_svi(from_campaign(ds), seed=0, name="lab refit")
    site = fit_campaign_site_effect(ds, seed=0)
    site = dataclasses.replace(site, curve_var=curve_variance(refit, site))  # as jaxpalp fit
    refit = with_site_fit(refit, site, "fitted on the sites campaign's repeats")
    refit = with_width_fit(refit, fit_campaign_width(ds, refit, site, seed=0),
                           "fitted on the sites campaign's repeats")
    refit = with_position_fit(refit, fit_campaign_position(ds),
                              "fitted on the sites campaign's nodule positions")
    log(f"full refit + site effect ({time.perf_counter() - t0:.0f} s); sigma "
        f"{np.round(site.sigma, 3).tolist()}")
    few_ds = campaign(jax.random.key(KEYS["few"]), n_trials=size["few_trials"],
                      stiffnesses=ks, site_range_mm=0.0, phantom_overrides=tissue,
                      protocol_overrides=_longitudinal_zero(zero_mm), progress=False).dataset
    source = load_default(zero)
    out = {"refit": (refit, site_fit_of(refit))}
    t0 = time.perf_counter()
    own = dataclasses.replace(site, curve_var=None)  # the tissue's own sigma and omega
    for r in range(size["transfers"]):
        cal = few_shot(few_ds, size["n_few"], jax.random.key(KEYS["draw"] + r))
        lined = transfer(source, cal, seed=r, name="lab transfer")
        plain = transfer(source, cal, seed=r, site=None, name="lab transfer plain")
        oracle = transfer(source, cal, seed=r, site=own, name="lab transfer, own site")
        out[f"transfer{r}"] = (lined, site_fit_of(lined))
        out[f"transfer_own{r}"] = (oracle, site_fit_of(oracle))
        out[f"transfer_plain{r}"] = (plain, None)
    log(f"{size['transfers']} x 3 transfers from {size['n_few']} sweeps "
        f"({time.perf_counter() - t0:.0f} s)")
    return out, source


def loop_setup(size: dict, zero: str = "start", tissue: dict = TISSUE) -> dict:
    """The closed loop's grid, phantom (its surface only fixes the shapes: every episode
    draws its own, ``run_variant``), probe and longitudinal protocol on the tissue."""
    import jax

    from jaxpalp import sim
    from jaxpalp.grid import Grid

    grid = Grid(Grid.paper().depths, np.asarray(size["stiffnesses"]), k_detect=0.68)
    surface = sim.random_surface(jax.random.key(KEYS["surface"]))
    phantom = sim.ecoflex_phantom(surface=surface, nodule_depth_mm=[5.0], nodule_x_mm=[0.0],
                                  nodule_y_mm=[0.0], **tissue)
    return {"grid": grid, "phantom": phantom, "probe": sim.vlm_probe(grid.k_detect),
            "lon_p": sim.longitudinal_protocol().replace(zero_along_mm=_zero_along_mm(zero))}


def episode_cells(n: int, grid) -> np.ndarray:
    """``n`` nodule episodes (any depth cell: the depth is drawn in [2, 8] mm) and a few
    without a nodule for the false-positive rate."""
    return np.concatenate([np.zeros(n, np.int32),
                           np.full(max(n // 8, 2), grid.n_depth, np.int32)])


def variants_of(model, site_fit, grid, bare: bool) -> tuple[dict, dict]:
    """The model's predictive tables and its controller variants {suffix: (site, width,
    x offset, signal params)}: bare (``bare``), +site, +site+width, +site+width+x, as far
    as the model has the terms."""
    from jaxpalp.grid import DIRECTIONS
    from jaxpalp.signal import SignalParams
    from models.position import position_fit_of
    from models.table import predictive_table
    from models.width import width_fit_of

    tables = {d: predictive_table(model, grid, d, 32) for d in DIRECTIONS}
    variants = {"": (None, None, None, None)} if bare or site_fit is None else {}
    if site_fit is not None:
        site = site_fit.site_effect(tables["longitudinal"], grid.depths, grid.stiffnesses)
        variants["+site"] = (site, None, None, None)
        wf = width_fit_of(model)
        if wf is not None:  # the peak width with the prominence (jaxpalp.width)
            width = wf.width_effect(site_fit, grid.depths, grid.stiffnesses)
            variants["+site+width"] = (site, width, None, None)
            pf = position_fit_of(model)
            if pf is not None:  # and the longitudinal peak's x offset, the tactile bias
                variants["+site+width+x"] = (
                    site, width, pf.offset_on(grid.depths, grid.stiffnesses),
                    SignalParams(tactile_x_correction=pf.tactile_correction()))
    return tables, variants


def run_variant(setup: dict, tables: dict, variant: tuple, rule: str, cells, key, chunk: int,
                fresh_surfaces: bool = True):
    """Trace-level episodes of one controller variant, with ``palpate``'s detection options
    (``jaxpalp.controller.DETECTION_DEFAULTS``): (outcomes, true (x, y)); each episode on
    its own surface, or (``fresh_surfaces=False``) all on the setup phantom's."""
    from jaxpalp.controller import DETECTION_DEFAULTS, Controller
    from jaxpalp.studies.episodes import trace_level

    site, width, x_offset, signal_params = variant
    ctrl = Controller(setup["grid"], tables["lateral"], tables["longitudinal"], rule=rule,
                      max_sweeps=15, site=site, width=width, x_offset=x_offset,
                      **DETECTION_DEFAULTS)
    out, xy, _ = trace_level(ctrl, setup["phantom"], setup["probe"], cells, key, chunk=chunk,
                             longitudinal_protocol=setup["lon_p"], depth_range_mm=(2.0, 8.0),
                             signal_params=signal_params, fresh_surfaces=fresh_surfaces)
    return out, xy


def closed_loop(models: dict, size: dict, log, zero: str = "start",
                rule: str = "min_variance", tissue: dict = TISSUE) -> dict:
    """Trace-level episodes of every model (and with its site effect) on the tissue."""
    import jax

    setup = loop_setup(size, zero, tissue)
    grid = setup["grid"]
    cells = episode_cells(int(size["episodes"]), grid)
    key = jax.random.key(KEYS["episodes"])
    res = {}
    for name, (model, site_fit) in models.items():
        # the refit with and without its site effect; a transfer as palpate uses it (with
        # the site effect it carries; the plain transfer has none)
        tables, variants = variants_of(model, site_fit, grid, bare=name == "refit")
        if name.startswith("transfer_own"):  # a diagnostic: palpate's variant only
            variants = dict(list(variants.items())[-1:])
        for suffix, variant in variants.items():
            t0 = time.perf_counter()
            out, xy = run_variant(setup, tables, variant, rule, cells, key, size["chunk"])
            res[name + suffix] = score(out, grid, xy=xy)
            o = res[name + suffix]["overall"]
            log(f"{name + suffix}: RMSE {o.get('rmse_mm', float('nan')):.3f} mm, mean error "
                f"{o.get('mean_error_mm', float('nan')):+.3f} mm, 90 % coverage "
                f"{o.get('coverage_90', float('nan')):.2f}, 50 % "
                f"{o.get('coverage_50', float('nan')):.2f} "
                f"({time.perf_counter() - t0:.0f} s)")
    return res


def write(results: dict, meta: dict, out: Path) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps({"meta": meta, "results": results},
                                                   indent=1) + "\n")
    t = meta.get("tissue", TISSUE)
    lines = [
        "# A lab's own models on a tissue the project never saw",
        "",
        f"{meta['date']}; {meta['machine']}. Command: `{meta['command']}` ({meta['seconds']:.0f}"
        " s). Generated by benchmarks/lab_models.py (its docstring has the design).",
        "",
        f"Tissue: shear modulus {t['shear_modulus_kpa']} kPa "
        f"({t['shear_modulus_kpa'] / 12.605:.2f} x Ecoflex), "
        f"{t['thickness_mm']:g} mm layer. Stiffness levels {list(meta['stiffnesses'])}. "
        f"Full refit: sites:{meta['sites']},{meta['repeats']} campaign. Transfer: "
        f"{meta['n_few']} labelled sweeps (longitudinal: each condition along one line; "
        f"lateral: the paper's shifts in turn), from the shipped model. Closed loop: "
        f"{meta['episodes']} nodule episodes per row at fresh sites, "
        f"depths uniform in [2, 8] mm, zero {ZERO_TEXT[meta.get('zero', 'start')]}, "
        f"{meta.get('rule', 'min_variance').replace('_', '-')} rule. "
        "+site: the model's own site effect in the belief; +site+width: with the model's "
        "peak-width term too (fitted on the sites campaign, or moved by the transfer's "
        "sweeps; what `palpate --model` uses by default); plain: the transfer without the "
        "line factors, site effect or width; own: the transfer with the tissue's own site "
        "effect (the refit's) in place of the source's, a diagnostic.",
        "",
        "| model | RMSE (mm) | mean error (mm) | 90 % coverage | 50 % coverage | median "
        "sweeps | detection | false positives | x / y / (x, y) RMSE (mm) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]

    def f(v, fmt):
        return "—" if v is None or not np.isfinite(v) else format(v, fmt)

    for name, r in results.items():
        o = r["overall"]
        lines.append(f"| {name} | {f(o.get('rmse_mm'), '.3f')} | "
                     f"{f(o.get('mean_error_mm'), '+.3f')} | {f(o.get('coverage_90'), '.2f')} | "
                     f"{f(o.get('coverage_50'), '.2f')} | {f(o.get('sweeps_median'), '.1f')} | "
                     f"{f(r['detection_rate'], '.3f')} | {f(r['false_positive_rate'], '.3f')} | "
                     f"{f(o.get('x_rmse_mm'), '.2f')} / {f(o.get('y_rmse_mm'), '.2f')} / "
                     f"{f(o.get('xy_rmse_mm'), '.2f')} |")
    lines += ["", "Per 1 mm depth bin (RMSE mm / mean error mm / 90 % coverage / 50 % "
              "coverage, n):", "",
              "| model | " + " | ".join(b["bin"] for b in next(iter(results.values()))["bins"])
              + " |", "|---|" + "---|" * (len(BIN_EDGES) - 1)]
    for name, r in results.items():
        cells = []
        for b in r["bins"]:
            if not b.get("n"):
                cells.append("—")
                continue
            cells.append(f"{b['rmse_mm']:.2f} / {b['mean_error_mm']:+.2f} / "
                         f"{b['coverage_90']:.2f} / {b['coverage_50']:.2f}, {b['n']}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", choices=tuple(SIZES), default="full")
    p.add_argument("--rule", choices=("min_variance", "eig"), default="min_variance",
                   help="the longitudinal stiffness rule (default the paper's; eig is "
                        "palpate's default)")
    p.add_argument("--zero", choices=("start", "nodule"), default="start",
                   help="where every longitudinal sweep finds its zero (default start, as "
                        "jaxpalp calibrate does)")
    p.add_argument("--tissue", choices=tuple(TISSUES), default="soft",
                   help="the unseen tissue (TISSUES; default soft)")
    p.add_argument("--out", default=None,
                   help="results path without suffix (default benchmarks/results/lab_models; "
                        "small: a temporary name)")
    args = p.parse_args(argv)
    from common import machine

    size = SIZES[args.size]
    t_start = time.perf_counter()

    def log(msg):
        print(f"[{time.perf_counter() - t_start:7.0f} s] {msg}", flush=True)

    tissue = TISSUES[args.tissue]
    models, _ = build_models(size, log, args.zero, tissue)
    results = closed_loop(models, size, log, args.zero, args.rule, tissue)
    meta = {"date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
            "machine": machine(), "command": f"python benchmarks/lab_models.py --size "
                                            f"{args.size}"
                                            + (" --zero nodule" if args.zero == "nodule" else "")
                                            + (" --rule eig" if args.rule == "eig" else "")
                                            + (f" --tissue {args.tissue}"
                                               if args.tissue != "soft" else ""),
            "zero": args.zero, "rule": args.rule,
            "seconds": time.perf_counter() - t_start, **size, "tissue": tissue, "keys": KEYS}
    default = "lab_models" if args.size == "full" else f"lab_models_{args.size}"
    if args.zero == "nodule":
        default += "_zero_nodule"
    if args.rule == "eig":
        default += "_eig"
    if args.tissue != "soft":
        default += f"_{args.tissue}"
    out = Path(args.out) if args.out else Path(__file__).parent / "results" / default
    write(results, meta, out)
    log(f"wrote {out}.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
