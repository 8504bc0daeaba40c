"""Batched closed-loop episodes per second at prominence level.

jaxpalp: ``run_episode`` vmapped over N episodes (the paper's five cases), sensing by
sampling the sensor tables, one compiled call, sharded over the local devices. Reference:
the same Algorithm 1 episode in plain numpy (bench_decision.NumpyController), one episode
after another, on fewer episodes. Target: >= 10,000 episodes per second on 2 cores.
"""

from __future__ import annotations

import time

import jax
import numpy as np
from bench_decision import NumpyController
from common import row

from jaxpalp import Controller
from jaxpalp.evaluation import prominence_level, protocol_cells
from jaxpalp.io import load_synthetic_tables


def _numpy_episodes(grid, lat, lon, cells, rule, rng):
    w = {d: np.asarray(t.weights, np.float64) for d, t in (("lat", lat), ("lon", lon))}
    w = {d: a / a.sum(-1, keepdims=True) for d, a in w.items()}
    m = {d: np.asarray(t.means, np.float64) for d, t in (("lat", lat), ("lon", lon))}
    s = {d: np.asarray(t.scales, np.float64) for d, t in (("lat", lat), ("lon", lon))}
    sweeps = []
    for cell in cells:
        ref = NumpyController(lat, lon, rule, grid.k_detect_index)
        ig, n = np.inf, 0
        while n == 0 or (ref.p_n > 0.2 and ref.p_d.max() < 0.7 and ig > 0.02 and n < 30):
            direction, k = ref.next_action()
            d = "lat" if direction == 0 else "lon"
            c = rng.choice(w[d].shape[2], p=w[d][k, cell])
            f = rng.normal(m[d][k, cell, c], s[d][k, cell, c])
            ig = ref.observe(direction, k, f)
            n += 1
        sweeps.append(n)
    return np.asarray(sweeps)


def run(n_episodes: int = 20_000, n_reference: int = 300) -> list[dict]:
    grid, tables, _ = load_synthetic_tables()
    lat, lon = tables["lateral"], tables["longitudinal"]
    rows = []
    for rule in ("min_variance", "eig"):
        n = n_episodes if rule == "min_variance" else n_episodes // 10
        ctrl = Controller(grid, lat, lon, rule=rule)
        cells = protocol_cells(grid, n_per_case=n // 5)
        key = jax.random.key(0)
        prominence_level(ctrl, lat, lon, cells, key, chunk=len(cells))  # compile
        t0 = time.perf_counter()
        out = prominence_level(ctrl, lat, lon, cells, key, chunk=len(cells))
        t_jax = (time.perf_counter() - t0) / len(cells)
        ref_cells = protocol_cells(grid, n_per_case=n_reference // 5)
        t0 = time.perf_counter()
        ref_sweeps = _numpy_episodes(grid, lat, lon, ref_cells, rule, np.random.default_rng(0))
        t_np = (time.perf_counter() - t0) / len(ref_cells)
        rows.append(row(
            f"episodes/s ({rule})", 1 / t_jax, 1 / t_np, "numpy episode loop", unit="1/s",
            target=">= 10,000 /s" if rule == "min_variance" else "",
            median_sweeps=float(np.median(out.sweeps)),
            reference_median_sweeps=float(np.median(ref_sweeps)),
        ))
    return rows


if __name__ == "__main__":
    for r in run():
        print(f"{r['name']:<26} jaxpalp {r['jaxpalp']:10.0f} /s   numpy {r['reference']:8.0f} /s"
              f"   ratio {r['ratio']:6.1f}x   median sweeps {r['median_sweeps']:.0f} vs "
              f"{r['reference_median_sweeps']:.0f}   ({r['target']})")
