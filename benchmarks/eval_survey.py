"""Survey evaluation at trace level: the survey against a 5 mm raster + Algorithm 1 and a
GP level-set search + Algorithm 1, on the same simulated specimens, with the same
likelihood, signal pipeline and rig-time accounting.

Each specimen (:func:`jaxpalp.lab.specimen.random_specimen`, 100 x 80 mm, a quarter
without a nodule, fresh surface relief) is surveyed by every method; every sweep is a raw
trace of the simulator through the line profile. Per method: nodule-level precision,
recall and F1 (a found nodule matches a true one within 5 mm, one to one, nearest first),
specimens without a nodule declared empty, depth and (x, y) RMSE of matched nodules,
coverage of the 90 % depth intervals, the reliability of P(nodule) (predicted vs the
fraction that matched, in bins, over every candidate the method reports with P >= 0.05),
sweeps and rig time per specimen. Writes ``benchmarks/results/survey.md`` (with date,
machine and command), ``survey.json`` and the P(nodule) map figure ``docs/img/survey_map.png``.

    python benchmarks/eval_survey.py [--specimens 100] [--methods survey,raster,gp]
                                     [--seed 0] [--out benchmarks/results]
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import sys
import time
import zlib
from pathlib import Path

import jax
import numpy as np

from jaxpalp.cli.tables import survey_depth_controller
from jaxpalp.lab.phantom_map import to_sim_phantom
from jaxpalp.lab.specimen import random_specimen, simulate_line
from jaxpalp.survey import Surveyor
from jaxpalp.survey import belief as area
from jaxpalp.survey.baselines import gp_level_set, raster
from models.offset import load_default_offset_table

AREA = (0.0, 100.0, 0.0, 80.0)
DEPTHS = np.round(np.arange(2.0, 8.0001, 0.2), 1)
MATCH_MM = 5.0
DEPTH_TEXT = {
    "palpation": "the depth phase (jaxpalp.survey.depth: palpate's controller, the shipped "
                 "mixture model with its site effect, peak-width term and x offset, rule eig, "
                 "120 mm longitudinal sweeps "
                 "through the centre with the zero found over the nodule) for every method",
    "area": "the survey's area belief (offset likelihood); the baselines' Algorithm 1 with "
            "the offset likelihood at u = 0",
}
BINS = (0.05, 0.2, 0.5, 0.8, 0.95, 0.99, 1.0001)


def match(found, truth, radius=MATCH_MM):
    """One-to-one matches (i_found, i_true) within ``radius``, nearest pairs first."""
    pairs = sorted((math.hypot(f["x_mm"] - t.x_mm, f["y_mm"] - t.y_mm), i, j)
                   for i, f in enumerate(found) for j, t in enumerate(truth))
    used_f, used_t, out = set(), set(), []
    for d, i, j in pairs:
        if d <= radius and i not in used_f and j not in used_t:
            used_f.add(i)
            used_t.add(j)
            out.append((i, j))
    return out


def run_specimen(seed, lik, methods, budget_s, ctrl=None):
    spec = random_specimen(seed, area_mm=AREA)
    phantom = to_sim_phantom(spec)
    key = jax.random.key(10_000 + seed)
    out = {"seed": seed, "truth": [(n.x_mm, n.y_mm, n.depth_mm) for n in spec.nodules]}
    for name in methods:
        counter = [0]

        def sweep(line, k, zero_along_mm=0.0, _c=counter, _n=name):
            _c[0] += 1
            # a stable per-method stream (str hash() changes between processes)
            return simulate_line(jax.random.fold_in(jax.random.fold_in(
                key, zlib.crc32(_n.encode()) % 997), _c[0]), phantom, line, k,
                                 zero_along_mm=zero_along_mm)

        t0 = time.perf_counter()
        if name == "survey":
            s = Surveyor(lik, AREA, budget_s=budget_s, depth_controller=ctrl)
            while (step := s.next()).line is not None:
                s.observe(step, sweep(step.line, step.stiffness, step.zero_along_mm))
            res = s.result()
            cand = area.nodules(s.belief, s.grid, s.depths, report_p=0.05,
                                cluster_mm=s.th.exclusion_mm)
            res["candidates"] = [{"x_mm": c.x_mm, "y_mm": c.y_mm, "p_nodule": c.p_nodule}
                                 for c in cand]
            res["lines"] = [list(ln) + [k] for ln, k in s.lines]
            res["depth_sweeps"] = sum(ph.n for ph in s.phases)
            res["p_map"] = np.round(s.p_map(), 4).tolist() if seed < 8 else None
        elif name == "raster":
            res = raster(sweep, lik, AREA, depth_controller=ctrl)
        else:
            res = gp_level_set(sweep, lik, AREA, budget_s=budget_s, depth_controller=ctrl)
        res["wall_s"] = round(time.perf_counter() - t0, 1)
        res.setdefault("candidates", [{"x_mm": n["x_mm"], "y_mm": n["y_mm"],
                                       "p_nodule": n["p_nodule"]} for n in res["nodules"]])
        out[name] = res
    return out, spec


def metrics(runs, name):
    tp = fp = fn = 0
    empty_ok = empty_n = 0
    dz, dxy, cover = [], [], []
    rel_p, rel_hit = [], []
    sweeps, rig = [], []
    for r in runs:
        res = r[name]
        truth = [type("T", (), {"x_mm": t[0], "y_mm": t[1], "depth_mm": t[2]})
                 for t in r["truth"]]
        found = [n for n in res["nodules"] if n["p_nodule"] >= 0.5]
        m = match(found, truth)
        tp += len(m)
        fp += len(found) - len(m)
        fn += len(truth) - len(m)
        if not truth:
            empty_n += 1
            empty_ok += not found
        for i, j in m:
            f, t = found[i], truth[j]
            dz.append(f["depth_mm"] - t.depth_mm)
            dxy.append(math.hypot(f["x_mm"] - t.x_mm, f["y_mm"] - t.y_mm))
            lo, hi = f["depth_interval_90_mm"]
            cover.append(lo <= t.depth_mm <= hi)
        cm = match(res["candidates"], truth)
        hit = np.zeros(len(res["candidates"]), bool)
        hit[[i for i, _ in cm]] = True
        rel_p += [c["p_nodule"] for c in res["candidates"]]
        rel_hit += hit.tolist()
        sweeps.append(res["sweeps"])
        rig.append(res["rig_time_s"])
    prec = tp / max(tp + fp, 1)
    rec = tp / max(tp + fn, 1)
    rel_p, rel_hit = np.asarray(rel_p), np.asarray(rel_hit)
    rel = []
    for lo, hi in zip(BINS[:-1], BINS[1:], strict=True):
        sel = (rel_p >= lo) & (rel_p < hi)
        if sel.any():
            rel.append((lo, min(hi, 1.0), int(sel.sum()), float(rel_p[sel].mean()),
                        float(rel_hit[sel].mean())))
    return {
        "precision": prec, "recall": rec, "f1": 2 * prec * rec / max(prec + rec, 1e-12),
        "tp": tp, "fp": fp, "fn": fn, "empty_declared_empty": empty_ok, "empty": empty_n,
        "depth_rmse_mm": float(np.sqrt(np.mean(np.square(dz)))) if dz else float("nan"),
        "depth_bias_mm": float(np.mean(dz)) if dz else float("nan"),
        "xy_rmse_mm": float(np.sqrt(np.mean(np.square(dxy)))) if dxy else float("nan"),
        "coverage_90": float(np.mean(cover)) if cover else float("nan"),
        "reliability": rel, "sweeps_mean": float(np.mean(sweeps)),
        "sweeps_median": float(np.median(sweeps)), "rig_time_mean_s": float(np.mean(rig)),
        "rig_time_median_s": float(np.median(rig)),
    }


def figure(run, spec, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = run["survey"]
    p = np.asarray(res["p_map"])
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    im = ax.imshow(p, origin="lower", extent=(AREA[0] - 1, AREA[1] + 1, AREA[2] - 1, AREA[3] + 1),
                   vmin=0, vmax=1, cmap="magma")
    fig.colorbar(im, ax=ax, label="P(nodule centred in the cell)")
    for ln in res["lines"]:
        d, off, start, length = ln[0], ln[1], ln[2], ln[3]
        if d == "lateral":
            ax.plot([off, off], [start, start + length], color="c", lw=0.8, alpha=0.7)
        else:
            ax.plot([start, start - length], [off, off], color="lime", lw=0.8, alpha=0.7)
    for n in spec.nodules:
        ax.add_patch(plt.Circle((n.x_mm, n.y_mm), n.diameter_mm / 2, fill=False, color="w",
                                ls="--"))
        ax.annotate(f"{n.depth_mm:.1f}", (n.x_mm, n.y_mm + 9), color="w", ha="center",
                    fontsize=8)
    for f in res["nodules"]:
        ax.plot(f["x_mm"], f["y_mm"], "x", color="yellow")
        ax.annotate(f"{f['depth_mm']:.1f} [{f['depth_interval_90_mm'][0]:.1f}, "
                    f"{f['depth_interval_90_mm'][1]:.1f}]", (f["x_mm"], f["y_mm"] - 7),
                    color="yellow", ha="center", fontsize=7)
    ax.set_xlim(AREA[0] - 12, AREA[1] + 12)
    ax.set_ylim(AREA[2] - 12, AREA[3] + 12)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(f"specimen {run['seed']}: {res['sweeps']} sweeps, {res['rig_time_s']:.0f} s "
                 f"rig time (lateral cyan, longitudinal green)", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_table(summary, args, wall_s, out: Path, n_done: int):
    from jaxpalp.io import machine_description as machine

    lines = [
        "# Survey evaluation (trace level)",
        "",
        f"- date: {datetime.date.today().isoformat()}",
        f"- machine: {machine()}",
        f"- command: `python benchmarks/eval_survey.py --specimens {args.specimens} "
        f"--methods {args.methods} --seed {args.seed}"
        + (f" --depth {args.depth}`" if args.depth != "palpation" else "`"),
        f"- depth of a found nodule: {DEPTH_TEXT[args.depth]}",
        f"- specimens: {n_done} of {args.specimens} "
        f"requested (100 x 80 mm, 0-4 nodules >= 25 mm apart, depths "
        f"2-8 mm, a quarter empty by draw), wall time {wall_s / 60:.1f} min, load average "
        f"at the end {os.getloadavg()[0]:.1f} (the machine is shared)",
        "",
        "| method | precision | recall | F1 | empty declared empty | depth RMSE (mm) | "
        "depth bias (mm) | (x, y) RMSE (mm) | 90 % coverage | sweeps (mean / median) | "
        "rig time (s, mean / median) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, m in summary.items():
        lines.append(
            f"| {name} | {m['precision']:.3f} | {m['recall']:.3f} | {m['f1']:.3f} | "
            f"{m['empty_declared_empty']}/{m['empty']} | {m['depth_rmse_mm']:.3f} | "
            f"{m['depth_bias_mm']:+.3f} | {m['xy_rmse_mm']:.2f} | {m['coverage_90']:.3f} | "
            f"{m['sweeps_mean']:.1f} / {m['sweeps_median']:.0f} | "
            f"{m['rig_time_mean_s']:.0f} / {m['rig_time_median_s']:.0f} |")
    lines += ["", "Reliability of P(nodule) (candidates with P >= 0.05; observed = fraction "
              "matching a true nodule within 5 mm):", "",
              "| method | P bin | n | mean predicted | observed |", "|---|---|---|---|---|"]
    for name, m in summary.items():
        for lo, hi, n, pm, ob in m["reliability"]:
            lines.append(f"| {name} | [{lo:.2f}, {hi:.2f}) | {n} | {pm:.3f} | {ob:.3f} |")
    if "survey" in summary:
        s = summary["survey"]
        lines += ["", "Survey rig time relative to the baselines (mean): " + ", ".join(
            f"{s['rig_time_mean_s'] / m['rig_time_mean_s']:.2f} x {n}"
            for n, m in summary.items() if n != "survey")]
    (out / "survey.md").write_text("\n".join(lines) + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--specimens", type=int, default=100)
    ap.add_argument("--methods", default="survey,raster,gp")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--budget-s", type=float, default=900.0)
    ap.add_argument("--out", default="benchmarks/results")
    ap.add_argument("--figure", default="docs/img/survey_map.png")
    ap.add_argument("--depth", choices=("palpation", "area"), default="palpation",
                    help="a found nodule's depth: the depth phase with palpate's controller "
                         "(default) or the area belief's own (the offset likelihood)")
    args = ap.parse_args(argv)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    lik = load_default_offset_table().to_likelihood(DEPTHS)
    ctrl = survey_depth_controller() if args.depth == "palpation" else None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = []
    t0 = time.perf_counter()
    fig_done = False
    for i in range(args.specimens):
        r, spec = run_specimen(args.seed + i, lik, methods, args.budget_s, ctrl)
        runs.append(r)
        print(json.dumps({"seed": r["seed"], "truth": r["truth"],
                          **{m: {k: r[m][k] for k in ("nodules", "sweeps", "rig_time_s",
                                                      "stopped", "wall_s")} for m in methods}}),
              flush=True)
        if not fig_done and "survey" in methods and len(spec.nodules) >= 2 and \
                r["survey"]["p_map"] is not None:
            figure(r, spec, args.figure)
            fig_done = True
        # the table after every specimen: a run cut short still reports what it measured
        summary = {m: metrics(runs, m) for m in methods}
        (out / "survey.json").write_text(json.dumps(
            {"summary": summary, "runs": [{k: v for k, v in r.items()} for r in runs]},
            default=lambda o: None))
        write_table(summary, args, time.perf_counter() - t0, out, len(runs))
        print(json.dumps({"done": i + 1, "summary": {
            m: {k: v for k, v in s.items() if k != "reliability"}
            for m, s in summary.items()}}), file=sys.stderr, flush=True)


if __name__ == "__main__":
    main()
