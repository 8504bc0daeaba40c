"""Shared helpers of the side-by-side benchmarks: timing and a description of the machine."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import jax

from jaxpalp.io import machine_description


def machine() -> str:
    """A one-line description of this machine (see jaxpalp.io.machine_description)."""
    return machine_description()


def median_time(fn: Callable[[], object], *, repeats: int = 200, warmup: int = 5,
                min_time: float = 0.0) -> float:
    """Median wall time (s) of ``fn()`` over ``repeats`` calls after ``warmup`` calls.

    ``fn`` must block until its result is ready (call ``jax.block_until_ready``).
    """
    for _ in range(warmup):
        fn()
    times = []
    start = time.perf_counter()
    while len(times) < repeats or time.perf_counter() - start < min_time:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def interleaved_medians(fns: dict[str, Callable[[], object]], *, repeats: int = 300,
                        block: int = 10, warmup: int = 5) -> dict[str, float]:
    """Median wall time (s) of each ``fn()``, the functions timed in turns (``block``
    calls of each per round, ``repeats`` calls of each in all), so that a load that
    changes during the run weighs on all of them alike: side-by-side figures on a busy
    machine. Each ``fn`` must block until its result is ready."""
    times = {name: [] for name in fns}
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    for _ in range(-(-repeats // block)):
        for name, fn in fns.items():
            for _ in range(block):
                t0 = time.perf_counter()
                fn()
                times[name].append(time.perf_counter() - t0)
    return {name: statistics.median(t) for name, t in times.items()}


def row(name: str, jaxpalp_s: float, reference_s: float, reference: str, unit: str = "s",
        target: str = "", **extra) -> dict:
    """One result row: both timings, their ratio, and what the reference is."""
    return {
        "name": name,
        "jaxpalp": jaxpalp_s,
        "reference": reference_s,
        "ratio": reference_s / jaxpalp_s if unit == "s" else jaxpalp_s / reference_s,
        "unit": unit,
        "reference_impl": reference,
        "target": target,
        **extra,
    }


def shipped_kde_tables(grid, n_trials: int = 25, seed: int = 0) -> dict:
    """The paper's KDE route next to the shipped model: Gaussian KDEs (``models.fit_kde``,
    Matlab's bandwidth) of ``n_trials`` prominences per calibrated cell (depths 2, 4, 6,
    8 mm and no nodule, every stiffness level of ``grid``, both directions) drawn from the
    shipped model's tables, interpolated in depth on ``grid`` (``models.to_table``).

    Returns:
        {"lateral", "longitudinal"}: normal-kernel ``MixtureTable``s, 2 n_trials
        components per cell.
    """
    import numpy as np

    import models
    from jaxpalp import families

    rng = np.random.default_rng(seed)
    tables = models.default_tables(grid)
    rows = []
    for direction, t in tables.items():
        w, m, s = (np.asarray(a, np.float64) for a in (t.weights, t.means, t.scales))
        fam = families.get(t.family)
        for k, stiffness in enumerate(grid.stiffnesses):
            for depth in (2.0, 4.0, 6.0, 8.0, np.nan):
                cell = grid.n_depth if np.isnan(depth) else grid.depth_index(depth)
                c = rng.choice(w.shape[-1], size=n_trials, p=w[k, cell] / w[k, cell].sum())
                key = jax.random.key(int(rng.integers(2**31)))
                f = np.asarray(fam.sample(key, m[k, cell, c], s[k, cell, c]), np.float64)
                rows += [(direction, float(stiffness), depth, float(x)) for x in f]
    cal = models.validate(*map(np.asarray, zip(*rows, strict=True)), synthetic=True)
    kde = models.fit_kde(cal)
    return {d: models.to_table(kde, grid, d) for d in tables}
