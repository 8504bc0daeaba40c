"""Specimens for a survey: phantom maps of an area with zero to several nodules, and
sweeps along any line over them.

A specimen is an ordinary phantom map (schema ``jaxpalp.phantom``, see
:mod:`jaxpalp.lab.phantom_map`): an area to examine (``area_mm`` = x0, x1, y0, y1), the
phantom around it with a margin wide enough for the probe's palm and the sweeps'
lead-in, nodules whose whole sphere lies inside the area, at least
``min_separation_mm`` apart centre to centre, and the simulator's surface relief from
``simulation.surface_seed``. The simulator already holds any number of nodules in one
phantom (the layer's thickness is shielded by the nearest one,
:func:`jaxpalp.sim.phantom.layer_thickness_mm`), so a sweep that crosses two nodules or
passes beside one is simulated as such.

A :class:`jaxpalp.survey.line.Line` is one sweep of a survey (a direction, the fixed
coordinate of its tip edge, where along its axis it starts, its length);
:func:`simulate_line` runs it at trace level and :func:`survey_specimen` runs a whole
survey (:class:`jaxpalp.survey.Surveyor`) on a simulated specimen.
"""

from __future__ import annotations

import math
import time

import jax
import numpy as np

from ..survey.line import Line
from ..survey.session import Surveyor
from .phantom_map import Nodule, PhantomMap, from_dict, to_sim_phantom

#: The paper's nodule: a 16 mm sphere.
SPECIMEN_NODULE_DIAMETER_MM = 16.0
#: Phantom margin around the area (mm): x below / above, y below / above. A lateral
#: sweep's palm reaches about 35 mm behind its tip edge and its joint 51 mm; sweeps run
#: past the area's ends by their lead-in.
SPECIMEN_MARGIN_MM = (70.0, 40.0, 40.0, 40.0)


def random_specimen(
    seed: int,
    *,
    area_mm: tuple[float, float, float, float] = (0.0, 100.0, 0.0, 80.0),
    n_nodules: int | None = None,
    p_empty: float = 0.25,
    max_nodules: int = 4,
    depth_range_mm: tuple[float, float] = (2.0, 8.0),
    min_separation_mm: float = 25.0,
    diameter_mm: float = SPECIMEN_NODULE_DIAMETER_MM,
    surface_rms_mm: float = 0.12,
    name: str = "",
) -> PhantomMap:
    """A random specimen: nodules anywhere in the area, a fresh surface relief.

    Args:
        seed: seeds the nodules and (``simulation.surface_seed``) the surface.
        area_mm: (x0, x1, y0, y1) of the area (mm); every nodule's whole sphere lies in it.
        n_nodules: how many nodules; None draws 0 with probability ``p_empty`` and else
            1 .. ``max_nodules`` uniformly.
        p_empty, max_nodules: the count's distribution when ``n_nodules`` is None.
        depth_range_mm: depths (mm, surface to the sphere's top) drawn uniformly in it.
        min_separation_mm: the least distance between nodule centres (mm).
        diameter_mm: the nodules' diameter (mm).
        surface_rms_mm: the surface relief's RMS height (mm).
        name: the map's name (default ``specimen-{seed}``).

    Returns:
        A validated :class:`PhantomMap` (its ``empty_sites`` and ``sweep_lines`` empty).

    Raises:
        ValueError: naming the argument, for an area too small for the nodules or a
            count that cannot be placed ``min_separation_mm`` apart.
    """
    x0, x1, y0, y1 = (float(v) for v in area_mm)
    r = diameter_mm / 2.0
    if not (x1 - x0 >= diameter_mm and y1 - y0 >= diameter_mm):
        raise ValueError(f"random_specimen.area_mm: expected an area of at least "
                         f"{diameter_mm} x {diameter_mm} mm, got {area_mm}")
    rng = np.random.default_rng(seed)
    if n_nodules is None:
        n_nodules = 0 if rng.random() < p_empty else int(rng.integers(1, max_nodules + 1))
    if not (isinstance(n_nodules, int | np.integer) and n_nodules >= 0):
        raise ValueError(f"random_specimen.n_nodules: expected an int >= 0, got {n_nodules!r}")
    for _attempt in range(200):
        xy: list[tuple[float, float]] = []
        for _ in range(200 * max(n_nodules, 1)):
            if len(xy) == n_nodules:
                break
            p = (rng.uniform(x0 + r, x1 - r), rng.uniform(y0 + r, y1 - r))
            if all(math.hypot(p[0] - q[0], p[1] - q[1]) >= min_separation_mm for q in xy):
                xy.append(p)
        if len(xy) == n_nodules:
            break
    else:
        raise ValueError(f"random_specimen.n_nodules: could not place {n_nodules} nodules "
                         f"{min_separation_mm} mm apart in the area {area_mm}")
    depths = rng.uniform(*depth_range_mm, size=n_nodules)
    mx0, mx1, my0, my1 = SPECIMEN_MARGIN_MM
    doc = {
        "schema": "jaxpalp.phantom", "schema_version": 1,
        "name": name or f"specimen-{seed}",
        "tissue": {"id": "sim-ecoflex-00-10",
                   "description": "simulated Ecoflex 00-10 specimen, 16 mm acrylic spheres"},
        "origin_mm": [x0 - mx0, y0 - my0],
        "size_mm": [x1 - x0 + mx0 + mx1, y1 - y0 + my0 + my1],
        "thickness_mm": 25.0,
        "nodules": [{"x_mm": round(float(p[0]), 3), "y_mm": round(float(p[1]), 3),
                     "depth_mm": round(float(d), 3), "diameter_mm": diameter_mm,
                     "label": f"n{i}"} for i, (p, d) in enumerate(zip(xy, depths,
                                                                       strict=True))],
        "simulation": {"surface_seed": int(seed) % (2**31), "surface_rms_mm": surface_rms_mm},
    }
    return from_dict(doc, "specimen")


def check_separation(nodules: tuple[Nodule, ...], min_separation_mm: float,
                     where: str = "phantom.nodules") -> None:
    """Raise ``ValueError`` naming the pair if two nodules are closer than the survey's
    separation (the belief's cells assume nodules at least that far apart)."""
    for i, a in enumerate(nodules):
        for j, b in enumerate(nodules[:i]):
            dist = math.hypot(a.x_mm - b.x_mm, a.y_mm - b.y_mm)
            if dist < min_separation_mm:
                raise ValueError(f"{where}[{i}]: lies {dist:.1f} mm from {where}[{j}]; "
                                 f"expected nodules at least {min_separation_mm} mm apart")


def simulate_line(key, phantom, line: Line, stiffness: float, *, probe=None,
                  tissue_id: str = "sim-ecoflex-00-10", **protocol_overrides):
    """One sweep along ``line`` at trace level (``jaxpalp.sim.simulate_sweep``).

    Args:
        key: PRNG key.
        phantom: the simulator's phantom (``jaxpalp.lab.phantom_map.to_sim_phantom``).
        line: the sweep line.
        stiffness: joint stiffness (Nm/rad).
        probe: the probe (default ``vlm_probe(stiffness=stiffness)``).
        tissue_id: the recording's tissue id.
        **protocol_overrides: ``Protocol`` fields beyond the direction's defaults and the
            line's length.

    Returns:
        The ``SweepRecording``.
    """
    from ..sim.probe import vlm_probe
    from ..sim.protocol import default_protocol
    from ..sim.sweep import simulate_sweep

    line.check()
    proto = default_protocol(line.direction, length_mm=float(line.length_mm),
                             **protocol_overrides)
    pr = vlm_probe(stiffness=stiffness) if probe is None else probe._replace(
        stiffness=np.float32(stiffness))
    return simulate_sweep(key, phantom, pr, proto, line.start_xy, tissue_id=tissue_id)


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
        rec = simulate_line(jax.random.fold_in(key, i), phantom, step.line, step.stiffness,
                            zero_along_mm=step.zero_along_mm)
        t0 = time.perf_counter()
        info = surveyor.observe(step, rec)
        t_plan += time.perf_counter() - t0
        if on_step is not None:
            on_step(i, step, info)
        i += 1
    out = surveyor.result()
    out["compute_s"] = round(t_plan, 2)
    return out
