"""The survey's depth phase on lines through a nodule's centre and beside it: does the
position error of a found centre bias the depth? Each of ``--nodules`` simulated
specimens with one nodule (fresh surface relief, depth uniform in 2-8 mm) gets the depth
phase (``jaxpalp.survey.depth.NoduleDepth`` without its localisation line, palpate's
controller) on the longitudinal line at each y offset of ``--offsets`` from the true
centre, at trace level, and on the line through the centre with at least each of
``--min-sweeps`` depth sweeps (do more repeats of the line help?). Writes
``benchmarks/results/survey_depth_offset.md`` (depth RMSE, bias, 90 % coverage, sweeps).

    python benchmarks/survey_depth_offset.py [--nodules 30] [--offsets 0,1.5,3]
                                             [--min-sweeps 4,6]
"""

from __future__ import annotations

import argparse
import datetime
import os
import time
from pathlib import Path

import jax
import numpy as np

from jaxpalp.cli.tables import survey_depth_controller
from jaxpalp.io import machine_description
from jaxpalp.lab.phantom_map import to_sim_phantom
from jaxpalp.lab.specimen import random_specimen, simulate_line
from jaxpalp.survey.depth import NoduleDepth
from models.offset import load_default_offset_table

DEPTHS = np.round(np.arange(2.0, 8.0001, 0.2), 1)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nodules", type=int, default=30)
    ap.add_argument("--offsets", default="0,1.5,3")
    ap.add_argument("--min-sweeps", default="")
    ap.add_argument("--seed", type=int, default=500)
    ap.add_argument("--out", default="benchmarks/results")
    args = ap.parse_args(argv)
    offsets = [float(v) for v in args.offsets.split(",")]
    conds = [(o, 1) for o in offsets] + [(0.0, int(m)) for m in args.min_sweeps.split(",") if m]
    lik = load_default_offset_table().to_likelihood(DEPTHS)
    ctrl = survey_depth_controller()
    rows = {c: [] for c in conds}
    t0 = time.perf_counter()
    for i in range(args.nodules):
        spec = random_specimen(args.seed + i, n_nodules=1)
        nd = spec.nodules[0]
        phantom = to_sim_phantom(spec)
        key = jax.random.key(args.seed + i)
        for o, m in conds:
            j = offsets.index(o) if o in offsets else len(offsets)  # one noise per line
            ph = NoduleDepth(ctrl, lik, nd.x_mm, nd.y_mm + o, localise=False, min_sweeps=m)
            n = 0
            while (st := ph.next()) is not None:
                n += 1
                rec = simulate_line(jax.random.fold_in(jax.random.fold_in(key, j), n),
                                    phantom, st.line, st.stiffness,
                                    zero_along_mm=st.zero_along_mm)
                ph.observe(st, rec)
            e = ph.estimate()
            lo, hi = e["depth_interval_90_mm"]
            rows[(o, m)].append((e["depth_mm"] - nd.depth_mm, lo <= nd.depth_mm <= hi,
                            e["depth_sweeps"], ph.ruled_out))
    wall = time.perf_counter() - t0
    lines = [
        "# The survey's depth phase beside the nodule's centre",
        "",
        f"- date: {datetime.date.today().isoformat()}",
        f"- machine: {machine_description()}",
        f"- command: `python benchmarks/survey_depth_offset.py --nodules {args.nodules} "
        f"--offsets {args.offsets}"
        + (f" --min-sweeps {args.min_sweeps}" if args.min_sweeps else "")
        + f" --seed {args.seed}`",
        f"- {args.nodules} specimens with one nodule (depth uniform in 2-8 mm, fresh surface "
        f"relief), the depth phase (palpate's controller, no localisation line) on the "
        f"longitudinal line at each y offset from the true centre, trace level; wall time "
        f"{wall / 60:.1f} min, load average at the end {os.getloadavg()[0]:.1f}",
        "",
        "| y offset of the line (mm) | depth sweeps at least | depth RMSE (mm) | "
        "depth bias (mm) | 90 % coverage | depth sweeps (mean) | ruled out |",
        "|---|---|---|---|---|---|---|",
    ]
    for o, m in conds:
        a = np.asarray(rows[(o, m)], float)
        rmse = np.sqrt(np.mean(a[:, 0] ** 2))
        lines.append(f"| {o:g} | {m} | {rmse:.3f} | {a[:, 0].mean():+.3f} "
                     f"| {a[:, 1].mean():.3f} | {a[:, 2].mean():.1f} | {int(a[:, 3].sum())} |")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "survey_depth_offset.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
