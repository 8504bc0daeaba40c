"""Survey planning and belief update: time per decision and per update on a 100 x 80 mm
area (2 mm cells, the shipped offset model), jaxpalp beside a numpy float64 reference of
the same computation (tests/survey_reference.py), in one run. Writes
``benchmarks/results/survey_timing.md``.

    python benchmarks/bench_survey.py
"""

from __future__ import annotations

import datetime
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from survey_reference import cell_information, line_scores  # noqa: E402

from jaxpalp.io import machine_description  # noqa: E402
from jaxpalp.survey import Surveyor  # noqa: E402
from jaxpalp.survey import belief as area  # noqa: E402
from jaxpalp.survey.planner import line_of  # noqa: E402
from models.offset import load_default_offset_table  # noqa: E402

DEPTHS = np.round(np.arange(2.0, 8.0001, 0.2), 1)


def numpy_decision(s: Surveyor, active, probe):
    """The planner's decision in numpy float64: information, line scores, rig time."""
    info = cell_information(s.belief.logit_nodule, s.belief.log_p_depth, s.lik, active)
    u0 = int(round(-float(s.lik.offsets_mm[0]) / s.grid.cell_mm))
    scores = line_scores(info, s.grid.shape, u0, s.cands)
    best = (-1.0, None)
    for a, name in enumerate(("lateral", "longitudinal")):
        for jj, j in enumerate(s.cands.offset_index[name]):
            for si, (lo, hi) in enumerate(zip(s.cands.seg_lo[name], s.cands.seg_hi[name],
                                              strict=True)):
                ln = line_of(s.grid, name, int(j), int(lo), int(hi))
                secs = s.rig.total_s(a, ln.length_mm, float(np.hypot(
                    *(np.asarray(ln.start_xy) - probe))))
                r = scores[name][:, jj, si].max() / secs
                if r > best[0]:
                    best = (r, (name, int(j), int(lo), int(hi)))
    return best


def main():
    lik = load_default_offset_table().to_likelihood(DEPTHS)
    s = Surveyor(lik, (0.0, 100.0, 0.0, 80.0))
    rng = np.random.default_rng(0)
    n = s.grid.cx_mm.size
    b = s.belief._replace(
        logit_nodule=jnp.asarray(rng.normal(-6, 2, n), jnp.float32),
        log_p_depth=jnp.asarray(np.log(rng.dirichlet(np.ones(DEPTHS.size), n)), jnp.float32))
    s.belief = b
    active = rng.random(n) < 0.9
    probe = np.array([0.0, -40.0])

    def decide():
        return jax.block_until_ready(s._plan(s.belief, s.tables, jnp.asarray(active),
                                             probe_xy_mm=jnp.asarray(probe),
                                             repeats=s._repeat_counts()))

    u, _ = area.line_coordinates(s.grid, "lateral", 30.0)
    ev = area.SweepEvidence(jnp.asarray(0), jnp.asarray(1), jnp.asarray(u, jnp.float32),
                            jnp.asarray(rng.uniform(0, 0.6, n), jnp.float32),
                            jnp.asarray(rng.uniform(-6, 6, n), jnp.float32),
                            jnp.asarray(rng.random(n) < 0.9))

    def update():
        return jax.block_until_ready(area.update(s.belief, lik, ev))

    decide(), update()
    load = os.getloadavg()[0]
    times = {"decision": [], "update": [], "numpy decision": []}
    for _ in range(5):
        for name, fn in (("decision", decide), ("update", update)):
            for _ in range(4):
                t0 = time.perf_counter()
                fn()
                times[name].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        numpy_decision(s, active, probe)
        times["numpy decision"].append(time.perf_counter() - t0)
    med = {k: float(np.median(v)) for k, v in times.items()}
    n_lines = sum(s.cands.offset_index[d].size * s.cands.seg_lo[d].size
                  for d in ("lateral", "longitudinal")) * int(lik.stiffnesses.shape[0])
    lines = [
        "# Survey planning and update timing",
        "",
        f"- date: {datetime.date.today().isoformat()}",
        f"- machine: {machine_description()}",
        "- command: `python benchmarks/bench_survey.py`",
        f"- load average when the timing started: {load:.1f} (the machine is shared)",
        f"- area 100 x 80 mm, {n} cells of 2 mm, {DEPTHS.size} depths, {n_lines} candidate "
        "(line, stiffness) pairs",
        "",
        "| step | jaxpalp (s, median) | numpy float64 reference (s, median) | target |",
        "|---|---|---|---|",
        f"| planning decision | {med['decision']:.3f} | {med['numpy decision']:.3f} | <= 1 s |",
        f"| belief update of a sweep | {med['update'] * 1e3:.1f} ms | - | <= 50 ms |",
    ]
    out = Path(__file__).resolve().parent / "results" / "survey_timing.md"
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
