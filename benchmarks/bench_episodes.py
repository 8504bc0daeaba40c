"""Batched closed-loop episodes per second at prominence level, on the shipped model.

jaxpalp: README's batched example, ``jax.jit(jax.vmap(lambda k, c: run_episode(ctrl,
table_sense(lat, lon, c), k)))``, 4,096 episodes over all 32 cells (31 depths and no
nodule), best of 3, on the model the demo and the rig use (``models.default_tables``:
truncated normal, 3 components) and on the paper's KDE route next to it
(``common.shipped_kde_tables``: KDEs of 25 prominences per calibrated cell drawn from the
shipped model; 50 normal kernels per cell). Reference: the same Algorithm 1 episode in
plain numpy (bench_decision.NumpyController), one episode after another, on fewer
episodes. Targets (shipped model): >= 20,000 episodes per second with the min-variance
rule and >= 5,000 with the information-gain rule.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np
from bench_decision import NumpyController
from common import row, shipped_kde_tables

import models
from jaxpalp import Controller, Grid, run_episode, table_sense

N_EPISODES = 4096
TARGETS = {("shipped", "min_variance"): ">= 20,000 /s", ("shipped", "eig"): ">= 5,000 /s"}


def _numpy_episodes(ref, grid, lat, lon, cells, rng):
    """Algorithm 1 episodes of ``ref`` (a NumpyController, reset per episode); F drawn
    from the tables (truncation by redraw)."""
    t = {}
    for d, tab in (("lat", lat), ("lon", lon)):
        w, m, s = (np.asarray(a, np.float64) for a in (tab.weights, tab.means, tab.scales))
        t[d] = (tab.family, w / w.sum(-1, keepdims=True), m, s)
    sweeps = []
    for cell in cells:
        ref.p_n, ref.p_d = 0.5, np.full(grid.n_depth, 1 / grid.n_depth)
        ig, n = np.inf, 0
        while n == 0 or (ref.p_n > 0.2 and ref.p_d.max() < 0.7 and ig > 0.02 and n < 30):
            direction, k = ref.next_action()
            family, w, m, s = t["lat" if direction == 0 else "lon"]
            c = rng.choice(w.shape[2], p=w[k, cell])
            f = rng.normal(m[k, cell, c], s[k, cell, c])
            while family == "truncnormal" and f < 0:
                f = rng.normal(m[k, cell, c], s[k, cell, c])
            f = np.exp(f) if family == "lognormal" else f
            ig = ref.observe(direction, k, f)
            n += 1
        sweeps.append(n)
    return np.asarray(sweeps)


def _episodes_per_second(grid, lat, lon, rule, n_episodes, repeats=3):
    ctrl = Controller(grid, lat, lon, rule=rule)
    batched = jax.jit(jax.vmap(lambda k, c: run_episode(ctrl, table_sense(lat, lon, c), k)))
    keys = jax.random.split(jax.random.key(0), n_episodes)
    cells = jnp.arange(n_episodes) % (grid.n_depth + 1)
    t0 = time.perf_counter()
    out = jax.block_until_ready(batched(keys, cells))  # compile and a first run
    first = time.perf_counter() - t0
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(batched(keys, cells))
        best = min(best, time.perf_counter() - t0)
    return n_episodes / best, first, out


def run(n_episodes: int = N_EPISODES, n_reference: int = 64) -> list[dict]:
    grid = Grid.paper()
    routes = {"shipped": models.default_tables(grid), "kde": shipped_kde_tables(grid)}
    rows = []
    for route, tables in routes.items():
        lat, lon = tables["lateral"], tables["longitudinal"]
        for rule in ("min_variance", "eig"):
            rate, first, out = _episodes_per_second(grid, lat, lon, rule, n_episodes)
            ref_cells = np.arange(n_reference) % (grid.n_depth + 1)
            ref = NumpyController(lat, lon, rule, grid.k_detect_index)  # its tables, once
            t0 = time.perf_counter()
            ref_sweeps = _numpy_episodes(ref, grid, lat, lon, ref_cells,
                                         np.random.default_rng(0))
            t_np = (time.perf_counter() - t0) / n_reference
            name = f"episodes/s ({rule})" if route == "shipped" else f"episodes/s (kde, {rule})"
            rows.append(row(
                name, rate, 1 / t_np, "numpy episode loop", unit="1/s",
                target=TARGETS.get((route, rule), ""), n_episodes=n_episodes,
                compile_and_first_run_s=first,
                median_sweeps=float(np.median(out.sweeps)),
                max_sweeps=int(np.max(out.sweeps)),
                reference_median_sweeps=float(np.median(ref_sweeps)),
            ))
    return rows


if __name__ == "__main__":
    t_start = time.perf_counter()
    for r in run():
        print(f"{r['name']:<28} jaxpalp {r['jaxpalp']:9.0f} /s   numpy {r['reference']:7.0f} /s"
              f"   ratio {r['ratio']:6.1f}x   median sweeps {r['median_sweeps']:.0f} vs "
              f"{r['reference_median_sweeps']:.0f} (max {r['max_sweeps']})   compile+first "
              f"{r['compile_and_first_run_s']:.1f} s   ({r['target']})")
    print(f"total {time.perf_counter() - t_start:.0f} s")
