"""Shared helpers of the side-by-side benchmarks: timing and a description of the machine."""

from __future__ import annotations

import os
import platform
import statistics
import time
from collections.abc import Callable


def machine() -> str:
    """A one-line description of this machine (CPU model, cores, memory, JAX backend)."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    mem = ""
    try:
        pages, size = os.sysconf("SC_PHYS_PAGES"), os.sysconf("SC_PAGE_SIZE")
        mem = f", {pages * size / 2**30:.0f} GiB"
    except (ValueError, OSError):
        pass
    import jax

    dev = jax.devices()[0]
    return f"{cpu}, {os.cpu_count()} cores{mem}, jax {jax.__version__} on {dev.platform}"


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
