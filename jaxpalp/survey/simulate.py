"""A survey of a simulated specimen at trace level: the :class:`Surveyor` loop with the
simulator as the rig (every sweep a raw trace through the signal pipeline)."""

from __future__ import annotations

import time

import jax

from ..phantom_map import PhantomMap, to_sim_phantom
from ..sim.specimen import simulate_line
from .session import Surveyor


def survey_specimen(specimen: PhantomMap, surveyor: Surveyor, key, *, on_step=None) -> dict:
    """Run ``surveyor`` on a simulated specimen until it stops.

    Args:
        specimen: the specimen's phantom map (its surface from ``simulation``).
        surveyor: a fresh :class:`Surveyor` over the area.
        key: PRNG key; sweep i uses ``fold_in(key, i)``.
        on_step: optional ``on_step(i, step, info_nats)`` after each sweep.

    Returns:
        :meth:`Surveyor.result` plus ``"compute_s"`` (wall time of planning and updates).
    """
    phantom = to_sim_phantom(specimen)
    i = 0
    t_plan = 0.0
    while True:
        t0 = time.perf_counter()
        step = surveyor.next()
        t_plan += time.perf_counter() - t0
        if step.line is None:
            break
        rec = simulate_line(jax.random.fold_in(key, i), phantom, step.line, step.stiffness)
        t0 = time.perf_counter()
        info = surveyor.observe(step, rec)
        t_plan += time.perf_counter() - t0
        if on_step is not None:
            on_step(i, step, info)
        i += 1
    out = surveyor.result()
    out["compute_s"] = round(t_plan, 2)
    return out
