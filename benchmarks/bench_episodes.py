"""Batched closed-loop episodes per second at prominence level, on the shipped model.

jaxpalp, two runners side by side on the same episodes: README's batched example,
``jax.jit(jax.vmap(lambda k, c: run_episode(ctrl, table_sense(lat, lon, c), k)))``, and
the lane-refilled runner, ``jaxpalp.table_episodes(ctrl, lat, lon, cells, keys)``
(:mod:`jaxpalp.batch`: ``DEFAULT_LANES`` lanes, each refilled as its episode stops; the
same final states, checked), 4,096 episodes over all 32 cells (31 depths and no nodule),
best of 5 (the two runners' calls in turns), on the model the demo and the rig use
(``models.default_tables``: truncated normal, 3 components) and on the paper's KDE route
next to it (``common.shipped_kde_tables``: KDEs of 25 prominences per calibrated cell
drawn from the shipped model; 50 normal kernels per cell). Reference: the same
Algorithm 1 episode in plain numpy (bench_decision.NumpyController), one episode after
another, on fewer episodes. Targets (shipped model): >= 20,000 episodes per second with
the min-variance rule and >= 5,000 with the information-gain rule. Process CPU time
(user + system) of the best call is reported beside each wall time: on a loaded machine
the wall time follows the load. ``python benchmarks/bench_episodes.py --lanes 64,256``
measures the lane-refilled runner at each lane count instead.
"""

from __future__ import annotations

import resource
import time

import jax
import jax.numpy as jnp
import numpy as np
from bench_decision import NumpyController
from common import row, shipped_kde_tables

import models
from jaxpalp import Controller, Grid, run_episode, table_episodes, table_sense
from jaxpalp.batch import DEFAULT_LANES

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


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _timed(fns: dict, repeats: int) -> dict:
    """{name: (best wall time, the CPU time of that call, first call incl. compile, output)}
    of each ``fn()``, the warm calls in turns (one of each per round) so that a load that
    changes during the run weighs on each alike."""
    out = {}
    for name, fn in fns.items():
        t0 = time.perf_counter()
        states = jax.block_until_ready(fn())  # compile and a first run
        out[name] = [np.inf, np.inf, time.perf_counter() - t0, states]
    for _ in range(repeats):
        for name, fn in fns.items():
            t0, c0 = time.perf_counter(), _cpu_s()
            states = jax.block_until_ready(fn())
            dt = time.perf_counter() - t0
            if dt < out[name][0]:
                out[name][:2] = dt, _cpu_s() - c0
            out[name][3] = states
    return out


def _episodes_per_second(grid, lat, lon, rule, n_episodes, repeats=5, lanes=None):
    """{"vmap", "lanes"}: (episodes / s, episodes per CPU second, first call s, states)."""
    ctrl = Controller(grid, lat, lon, rule=rule)
    batched = jax.jit(jax.vmap(lambda k, c: run_episode(ctrl, table_sense(lat, lon, c), k)))
    keys = jax.random.split(jax.random.key(0), n_episodes)
    cells = jnp.arange(n_episodes) % (grid.n_depth + 1)
    timed = _timed({"vmap": lambda: batched(keys, cells),
                    "lanes": lambda: table_episodes(ctrl, lat, lon, cells, keys, lanes=lanes)},
                   repeats)
    return {name: (n_episodes / best, n_episodes / cpu, first, states)
            for name, (best, cpu, first, states) in timed.items()}


def _same(a, b) -> bool:
    """Whether two batches of final states are equal, bit for bit (keys as their data)."""
    def data(x):
        return jax.random.key_data(x) if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key) else x
    return all(bool(jnp.array_equal(data(x), data(y), equal_nan=True))
               for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))


def run(n_episodes: int = N_EPISODES, n_reference: int = 64) -> list[dict]:
    grid = Grid.paper()
    routes = {"shipped": models.default_tables(grid), "kde": shipped_kde_tables(grid)}
    lanes = min(n_episodes, DEFAULT_LANES)
    rows = []
    for route, tables in routes.items():
        lat, lon = tables["lateral"], tables["longitudinal"]
        for rule in ("min_variance", "eig"):
            rates = _episodes_per_second(grid, lat, lon, rule, n_episodes, lanes=lanes)
            ref_cells = np.arange(n_reference) % (grid.n_depth + 1)
            ref = NumpyController(lat, lon, rule, grid.k_detect_index)  # its tables, once
            t0 = time.perf_counter()
            ref_sweeps = _numpy_episodes(ref, grid, lat, lon, ref_cells,
                                         np.random.default_rng(0))
            t_np = (time.perf_counter() - t0) / n_reference
            tag = rule if route == "shipped" else f"kde, {rule}"
            rate, cpu_rate, first, out = rates["vmap"]
            l_rate, l_cpu_rate, l_first, l_out = rates["lanes"]
            common = dict(n_episodes=n_episodes, median_sweeps=float(np.median(out.sweeps)),
                          max_sweeps=int(np.max(out.sweeps)),
                          reference_median_sweeps=float(np.median(ref_sweeps)))
            rows.append(row(
                f"episodes/s ({tag})", rate, 1 / t_np, "numpy episode loop", unit="1/s",
                target=TARGETS.get((route, rule), ""), compile_and_first_run_s=first,
                episodes_per_cpu_s=cpu_rate, **common))
            rows.append(row(
                f"episodes/s (lanes, {tag})", l_rate, 1 / t_np, "numpy episode loop",
                unit="1/s", target=TARGETS.get((route, rule), ""), lanes=lanes,
                compile_and_first_run_s=l_first, episodes_per_cpu_s=l_cpu_rate,
                vmap_episodes_per_s=rate, vmap_episodes_per_cpu_s=cpu_rate,
                lanes_over_vmap=l_rate / rate, lanes_over_vmap_cpu=l_cpu_rate / cpu_rate,
                same_states_as_vmap=_same(out, l_out), **common))
    return rows


def lane_sweep(lane_counts, n_episodes: int = N_EPISODES, repeats: int = 5) -> list[dict]:
    """Episodes per second of the lane-refilled runner against its lane count (shipped
    model, both rules, the counts' calls in turns): how ``DEFAULT_LANES`` was chosen."""
    grid = Grid.paper()
    tables = models.default_tables(grid)
    lat, lon = tables["lateral"], tables["longitudinal"]
    keys = jax.random.split(jax.random.key(0), n_episodes)
    cells = jnp.arange(n_episodes) % (grid.n_depth + 1)
    rows = []
    for rule in ("min_variance", "eig"):
        ctrl = Controller(grid, lat, lon, rule=rule)
        timed = _timed({n: (lambda n=n, c=ctrl: table_episodes(c, lat, lon, cells, keys, lanes=n))
                        for n in lane_counts}, repeats)
        rows += [{"rule": rule, "lanes": n, "episodes_per_s": n_episodes / best,
                  "episodes_per_cpu_s": n_episodes / cpu}
                 for n, (best, cpu, _, _) in timed.items()]
    return rows


if __name__ == "__main__":
    import sys

    t_start = time.perf_counter()
    if len(sys.argv) == 3 and sys.argv[1] == "--lanes":  # the lane-count sweep
        for r in lane_sweep([int(v) for v in sys.argv[2].split(",")]):
            print(f"{r['rule']:<12} lanes {r['lanes']:5d}: {r['episodes_per_s']:9.0f} /s, "
                  f"{r['episodes_per_cpu_s']:9.0f} per CPU s")
        sys.exit(0)
    for r in run():
        print(f"{r['name']:<34} jaxpalp {r['jaxpalp']:9.0f} /s ({r['episodes_per_cpu_s']:7.0f} "
              f"per CPU s)   numpy {r['reference']:7.0f} /s   ratio {r['ratio']:6.1f}x   median "
              f"sweeps {r['median_sweeps']:.0f} vs {r['reference_median_sweeps']:.0f} (max "
              f"{r['max_sweeps']})   compile+first {r['compile_and_first_run_s']:.1f} s   "
              f"({r['target']})" + (f"   lanes/vmap {r['lanes_over_vmap']:.2f}x wall, "
                                    f"{r['lanes_over_vmap_cpu']:.2f}x CPU, same states "
                                    f"{r['same_states_as_vmap']}" if "lanes" in r else ""))
    print(f"total {time.perf_counter() - t_start:.0f} s")
