"""How much one uneven surface sets a trace-level figure: the shipped model on a few
shared surfaces against fresh surfaces.

A trace-level study places every episode's nodule at a random spot of a 100 mm square
(``jaxpalp.studies.episodes.trace_geometry``); on one shared surface (15 mm correlation
length) those spots are a handful of independent patches, and the study's figures may be
that surface's. Here the shipped model runs as ``palpate`` runs it (``--zero``: its default over
the nodule, or the paper's at the sweep's start; eig, +site+width+x; depths uniform in
[2, 8] mm, the simulator's Ecoflex) on ``--surfaces`` shared surfaces of
``--episodes`` episodes each, every surface on the same episode keys, and on fresh surfaces
(each episode its own, ``trace_level(..., fresh_surfaces=True)``: what every trace-level
table of the project uses). The spread of the shared rows against what their episodes
alone would give (the line under the table: normal errors for the RMSE, binomial for the
coverage) says how much a one-surface figure is the surface's.

``--fresh-draws N`` runs the fresh row on N independent episode keys (draw 0: the shared
rows' key; draw i: that key folded with i) and pools them: the coverage of ``palpate``'s
intervals over N times as many episodes, with its binomial standard error, the figure a
single 320-episode table only brackets.

Usage: ``python benchmarks/surface_spread.py [--zero nodule|start] [--surfaces 4]
[--episodes 80] [--fresh-draws 1]`` (writes benchmarks/results/surface_spread.md and
.json, ``_zero_start`` for that zero).
"""

from __future__ import annotations

import argparse
import datetime
import json
import time
from pathlib import Path

import numpy as np
from lab_models import KEYS, SIZES, episode_cells, loop_setup, run_variant, score, variants_of

#: Surface keys of the shared rows (none a campaign's or another table's).
SURFACE_KEY = 9700
ZERO = {"nodule": "over the nodule", "start": "at the sweep's start"}


def main(argv=None) -> int:
    import jax
    from common import machine

    from jaxpalp import sim
    from models import load_default
    from models.site import site_fit_of

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--zero", choices=("nodule", "start"), default="nodule")
    p.add_argument("--surfaces", type=int, default=4)
    p.add_argument("--episodes", type=int, default=80)
    p.add_argument("--fresh-draws", type=int, default=1)
    args = p.parse_args(argv)
    if args.surfaces < 2 or args.episodes < 8 or args.fresh_draws < 1:
        raise SystemExit("--surfaces: expected >= 2; --episodes: expected >= 8; "
                         "--fresh-draws: expected >= 1")
    t0 = time.perf_counter()
    size = dict(SIZES["full"], episodes=args.episodes)
    setup = loop_setup(size, args.zero, {})
    grid = setup["grid"]
    model = load_default(args.zero)
    tables, variants = variants_of(model, site_fit_of(model), grid, bare=False)
    variant = variants["+site+width+x"]
    cells = episode_cells(args.episodes, grid)
    key = jax.random.key(KEYS["episodes"])
    rows = {}
    for s in range(args.surfaces):
        surface = sim.random_surface(jax.random.key(SURFACE_KEY + s))
        one = dict(setup, phantom=setup["phantom"]._replace(surface=surface))
        out, xy = run_variant(one, tables, variant, "eig", cells, key, size["chunk"],
                              fresh_surfaces=False)
        rows[f"shared surface {s}"] = score(out, grid, xy=xy)
        print(f"surface {s}: {rows[f'shared surface {s}']['overall']}", flush=True)
    # the fresh rows: as many episodes as all the shared rows together, per draw
    many = episode_cells(args.episodes * args.surfaces, grid)
    draws = []
    for i in range(args.fresh_draws):
        out, xy = run_variant(setup, tables, variant, "eig", many,
                              key if i == 0 else jax.random.fold_in(key, i), size["chunk"])
        name = "fresh surfaces" + (f", draw {i}" if args.fresh_draws > 1 else "")
        rows[name] = score(out, grid, xy=xy)
        print(f"{name}: {rows[name]['overall']}", flush=True)
        draws.append((out, xy))
    if args.fresh_draws > 1:
        out = jax.tree.map(lambda *a: np.concatenate([np.asarray(x) for x in a]),
                           *[o for o, _ in draws])
        xy = np.concatenate([x for _, x in draws])
        rows["fresh surfaces, pooled"] = score(out, grid, xy=xy)
    meta = {"date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
            "machine": machine(), "zero": args.zero, "surfaces": args.surfaces,
            "episodes": args.episodes, "fresh_draws": args.fresh_draws,
            "seconds": time.perf_counter() - t0,
            "command": f"python benchmarks/surface_spread.py --zero {args.zero} --surfaces "
                       f"{args.surfaces} --episodes {args.episodes}"
                       + (f" --fresh-draws {args.fresh_draws}" if args.fresh_draws > 1
                          else "")}
    out_path = Path(__file__).parent / "results" / (
        "surface_spread" + ("_zero_start" if args.zero == "start" else ""))
    write(rows, meta, out_path)
    print(f"wrote {out_path}.md")
    return 0


def write(rows: dict, meta: dict, out: Path) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1)
                                        + "\n")
    shared = [r["overall"] for k, r in rows.items() if k.startswith("shared")]
    lines = [
        "# How much one surface sets a trace-level figure", "",
        f"{meta['date']}; {meta['machine']}. Command: `{meta['command']}` "
        f"({meta['seconds']:.0f} s). Generated by benchmarks/surface_spread.py (its "
        "docstring has the design).", "",
        f"The shipped model as `palpate` runs it (zero {ZERO[meta['zero']]}, eig, "
        "+site+width+x), the simulator's Ecoflex, depths uniform in [2, 8] mm; "
        f"{meta['episodes']} nodule episodes per shared surface, all on the same episode "
        f"keys; a fresh row: {meta['episodes'] * meta['surfaces']} episodes, each on "
        "its own surface" + (f"; {meta['fresh_draws']} fresh draws on independent keys, and "
                             "all of them pooled" if meta["fresh_draws"] > 1 else "")
        + ".", "",
        "| surfaces | RMSE (mm) | mean error (mm) | 90 % coverage | 50 % coverage |",
        "|---|---|---|---|---|",
    ]
    for name, r in rows.items():
        o = r["overall"]
        lines.append(f"| {name} | {o['rmse_mm']:.3f} | {o['mean_error_mm']:+.3f} | "
                     f"{o['coverage_90']:.3f} | {o['coverage_50']:.3f} |")
    rm = np.asarray([o["rmse_mm"] for o in shared])
    c90 = np.asarray([o["coverage_90"] for o in shared])
    n = shared[0]["n"]
    lines += ["", f"Between the shared surfaces: RMSE sd {rm.std(ddof=1):.3f} mm, 90 % "
              f"coverage sd {c90.std(ddof=1):.3f}; what {n} independent episodes alone would "
              f"give: about {np.mean(rm) / np.sqrt(2 * n):.3f} mm (normal errors) and "
              f"{np.sqrt(0.9 * 0.1 / n):.3f}."]
    if "fresh surfaces, pooled" in rows:
        o = rows["fresh surfaces, pooled"]["overall"]
        se = {q: np.sqrt(o[f"coverage_{q}"] * (1 - o[f"coverage_{q}"]) / o["n"])
              for q in (90, 50)}
        lines += ["", f"Pooled over the fresh draws ({o['n']} detected nodule episodes): 90 % "
                  f"coverage {o['coverage_90']:.3f} +- {se[90]:.3f}, 50 % coverage "
                  f"{o['coverage_50']:.3f} +- {se[50]:.3f} (binomial standard errors)."]
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    raise SystemExit(main())
