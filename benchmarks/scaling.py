"""How cost grows with the work: three curves, one figure (``docs/img/scaling.png``).

1. **Episodes per second against batch size** (1 to 10^5): README's batched example with
   the shipped fitted model (``models.default_tables``), ``jax.jit(jax.vmap(episode))``
   over B episodes, a nodule 4 mm deep, min-variance and information-gain rules; best of
   ``--repeats`` warm calls (compile excluded, printed apart). A batch whose predicted
   time (the previous batch's rate) exceeds ``--cap-s`` is not run, and the output says
   so: on a 2-core CPU the information-gain rule stops well short of 10^5.
2. **Campaign time against sweeps**: ``jaxpalp.sim.campaign`` with features on 1 to 25
   trials per cell (150 to 3,750 sweeps), batches of 375 (a campaign smaller than a
   batch pays for the whole padded batch), warm: a campaign whose last batch has a new
   length runs once untimed first (the features compile per batch length).
3. **SVI time against calibration size**: ``fitting.fit_svi`` on synthetic-table
   campaigns (``fitting.data.synthetic_campaign``) of 3 to 100 trials per cell (450 to
   15,000 prominences), compile included (each size compiles), with its step count
   (the fit stops on an ELBO plateau, so steps vary with the data).

Writes ``benchmarks/results/scaling.json`` and the figure (the ``plot`` extra) and prints
the markdown table of docs/results.md's "Scaling" section.

Usage: ``.venv/bin/python benchmarks/scaling.py [--cap-s 60] [--only episodes,campaign,svi]``
(``--only ""``: redraw the figure and the table from the JSON file).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

BATCHES = (1, 10, 100, 1_000, 10_000, 100_000)
CAMPAIGN_TRIALS = (1, 2, 5, 10, 25)
SVI_TRIALS = (3, 5, 25, 100)  # a density needs >= 3 trials a cell


def readme_episodes(rule: str):
    """README's batched example with the shipped model: (controller, the jitted vmapped
    episode function ``(keys, cells) -> states``, the 4 mm cell)."""
    import jax

    import models
    from jaxpalp import Controller, Grid, run_episode, table_sense

    grid = Grid.paper()
    tables = models.default_tables(grid)
    lat, lon = tables["lateral"], tables["longitudinal"]
    ctrl = Controller(grid, lat, lon, rule=rule)

    def episode(key, c):
        return run_episode(ctrl, table_sense(lat, lon, c), key)

    return ctrl, jax.jit(jax.vmap(episode)), grid.depth_index(4.0)


def episode_rate(ctrl, batched, cell: int, batch: int, repeats: int,
                 max_repeat_s: float = float("inf")) -> dict:
    """Episodes per second of ``batched`` on ``batch`` episodes: best of ``repeats`` warm
    calls (one when the first call took over ``max_repeat_s``), the first call apart."""
    import jax
    import jax.numpy as jnp

    keys = jax.random.split(jax.random.key(0), batch)
    cells = jnp.full(batch, cell)
    t0 = time.perf_counter()
    jax.block_until_ready(batched(keys, cells))
    first = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeats if first < max_repeat_s else 1):
        t0 = time.perf_counter()
        st = jax.block_until_ready(batched(keys, cells))
        best = min(best, time.perf_counter() - t0)
    sweeps = np.asarray(jax.vmap(ctrl.result)(st).sweeps)
    return {"batch": batch, "episodes_per_s": batch / best, "warm_s": best,
            "first_call_s": first, "median_sweeps": float(np.median(sweeps)),
            "max_sweeps": int(sweeps.max()),
            "device": str(jax.devices()[0])}


def episodes(cap_s: float, repeats: int, rules=("min_variance", "eig")) -> list[dict]:
    """Episodes per second of README's batched example against the batch size."""
    rows = []
    for rule in rules:
        ctrl, batched, cell = readme_episodes(rule)
        rate = None
        for b in BATCHES:
            if rate is not None and b / rate > cap_s:
                rows.append({"rule": rule, "batch": b, "skipped": True,
                             "predicted_s": b / rate})
                print(f"episodes {rule:12s} batch {b:>7,}: not run (predicted "
                      f"{b / rate:.0f} s > cap {cap_s:.0f} s)", flush=True)
                continue
            r = {"rule": rule, **episode_rate(ctrl, batched, cell, b, repeats, cap_s / 4)}
            rate = r["episodes_per_s"]
            rows.append(r)
            print(f"episodes {rule:12s} batch {b:>7,}: {rate:10,.0f} /s (warm "
                  f"{r['warm_s']:.3f} s, first call {r['first_call_s']:.1f} s)", flush=True)
    return rows


def campaign_time() -> list[dict]:
    """Warm wall time of the simulated campaign with features against its sweeps."""
    import jax

    from jaxpalp.sim import campaign

    key = jax.random.key(0)
    rows, warm = [], set()
    for n_t in CAMPAIGN_TRIALS:
        # the features compile per batch length: run a campaign with a new last-batch
        # length once untimed first (the simulator pads to 375, the features do not)
        length = (15 * 5 * n_t) % 375 or 375
        if length not in warm:
            t0 = time.perf_counter()
            campaign(key, n_trials=n_t, progress=False, batch_size=375)
            print(f"campaign {n_t} trials, first run (compile): {time.perf_counter() - t0:.1f} s",
                  flush=True)
            warm.add(length)
        t0 = time.perf_counter()
        ds = campaign(key, n_trials=n_t, progress=False, batch_size=375).dataset
        dt = time.perf_counter() - t0
        n = int(ds.prominence.size)
        rows.append({"trials": n_t, "sweeps": n, "seconds": dt, "per_sweep_ms": 1e3 * dt / n})
        print(f"campaign {n:>5} sweeps: {dt:6.1f} s ({1e3 * dt / n:.1f} ms a sweep)",
              flush=True)
    return rows


def svi_time() -> list[dict]:
    """SVI fit time (compile included) against the calibration's size."""
    import jax

    from fitting import fit_svi
    from fitting.data import from_campaign, synthetic_campaign

    rows = []
    for n_t in SVI_TRIALS:
        cal = from_campaign(synthetic_campaign(jax.random.key(0), n_trials=n_t))
        t0 = time.perf_counter()
        m = fit_svi(cal, progress=False)
        dt = time.perf_counter() - t0
        steps = {d: v["steps"] for d, v in m.meta["fit_info"].items()}
        rows.append({"trials": n_t, "rows": len(cal), "seconds": dt, "steps": steps})
        print(f"SVI {len(cal):>6} rows: {dt:6.1f} s (steps {steps})", flush=True)
    return rows


def plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    for rule in ("min_variance", "eig"):
        r = [x for x in res.get("episodes", []) if x["rule"] == rule and not x.get("skipped")]
        if r:
            ax[0].loglog([x["batch"] for x in r], [x["episodes_per_s"] for x in r], "o-",
                         label={"min_variance": "min-variance", "eig": "information gain"}[rule])
    ax[0].set(xlabel="batch size (episodes)", ylabel="episodes / s",
              title="episodes, shipped model (warm)")
    ax[0].legend()
    if res.get("campaign"):
        r = res["campaign"]
        ax[1].plot([x["sweeps"] for x in r], [x["seconds"] for x in r], "o-")
    ax[1].set(xlabel="sweeps", ylabel="s", title="simulated campaign with features (warm)")
    if res.get("svi"):
        r = res["svi"]
        ax[2].plot([x["rows"] for x in r], [x["seconds"] for x in r], "o-")
    ax[2].set(xlabel="calibration prominences", ylabel="s",
              title="SVI fit, both directions (compile incl.)")
    for a in ax:
        a.grid(True, which="both", alpha=0.3)
    ax[1].set_ylim(bottom=0)
    ax[2].set_ylim(bottom=0)
    fig.suptitle(f"{res.get('machine', '')} (a shared machine: see the load in "
                 "benchmarks/results/scaling.json)", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def markdown(res: dict) -> str:
    lines = []
    by = {(x["rule"], x["batch"]): x for x in res.get("episodes", [])}

    def cell(rule, b):
        x = by.get((rule, b))
        if x is None:
            return ""
        if x.get("skipped"):
            return f"not run (~{x['predicted_s']:.0f} s predicted)"
        return f"{x['episodes_per_s']:,.0f}"

    if by:
        lines += ["| batch | min-variance episodes / s | information gain episodes / s |",
                  "| --- | --- | --- |"]
        lines += [f"| {b:,} | {cell('min_variance', b)} | {cell('eig', b)} |" for b in BATCHES]
    if res.get("campaign"):
        lines += ["", "| sweeps | campaign s (warm) | ms a sweep |", "| --- | --- | --- |"]
        lines += [f"| {x['sweeps']:,} | {x['seconds']:.1f} | {x['per_sweep_ms']:.1f} |"
                  for x in res["campaign"]]
    if res.get("svi"):
        lines += ["", "| calibration prominences | SVI s (compile incl.) | steps (lat / long) |",
                  "| --- | --- | --- |"]
        lines += [f"| {x['rows']:,} | {x['seconds']:.1f} | "
                  f"{x['steps'].get('lateral')} / {x['steps'].get('longitudinal')} |"
                  for x in res["svi"]]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cap-s", type=float, default=60.0,
                    help="skip a batch predicted to take longer than this (s)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--only", default="episodes,campaign,svi")
    ap.add_argument("--out", default=str(HERE / "results" / "scaling.json"))
    ap.add_argument("--figure", default=str(HERE.parent / "docs" / "img" / "scaling.png"))
    args = ap.parse_args(argv)
    from common import machine

    parts = [p for p in ("episodes", "campaign", "svi") if p in args.only.split(",")]
    out = Path(args.out)
    # a part run alone replaces that part of an earlier run's file (each part says when
    # and under what load it was measured)
    res = json.loads(out.read_text()) if out.exists() else {}
    res["machine"] = machine()
    run = {"episodes": lambda: episodes(args.cap_s, args.repeats), "campaign": campaign_time,
           "svi": svi_time}
    for part in parts:
        load0, t0 = os.getloadavg()[0], time.perf_counter()
        res[part] = run[part]()
        res.setdefault("measured", {})[part] = {
            "date": time.strftime("%Y-%m-%d %H:%M"), "wall_s": time.perf_counter() - t0,
            "load_average_1min": [load0, os.getloadavg()[0]]}
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(res, indent=1) + "\n")
    plot(res, Path(args.figure))
    print(markdown(res))
    for part, m in res.get("measured", {}).items():
        print(f"{part}: {m['date']}, {m['wall_s']:.0f} s, load average "
              f"{m['load_average_1min'][0]:.1f} -> {m['load_average_1min'][1]:.1f}")
    print(f"written {args.out}, {args.figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
