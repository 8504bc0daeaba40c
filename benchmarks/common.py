"""Shared helpers of the side-by-side benchmarks: timing and a description of the machine."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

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
