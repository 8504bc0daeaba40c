"""A phantom map's covariates (``jaxpalp.lab.phantom_map``), as the covariate model takes them."""

from __future__ import annotations

from jaxpalp.grid import DIRECTIONS

__all__ = ["covariates_from_map"]


def covariates_from_map(phantom_map, *, speed_mm_s: float | None = None,
                        indentation_mm: dict | None = None,
                        shear_modulus_kpa: float | None = None) -> dict[str, dict]:
    """The covariates of a phantom map (``jaxpalp.lab.phantom_map.PhantomMap`` or a path) by
    direction.

    Thickness: the map's ``thickness_mm``. Nodule diameter: its nodules' (one diameter;
    a map without nodules has none). Modulus: ``shear_modulus_kpa`` if given, else the
    map's ``tissue.shear_modulus_kpa``, else its ``simulation.shear_modulus_kpa``, else
    unknown (None). Speed and indentation are the protocol's, not the phantom's: the
    given ones, else the simulator protocol's defaults (30 mm/s; 25 / 4 mm).

    Raises:
        ValueError: nodules of several diameters, a bad value (named).
    """
    from jaxpalp.lab.phantom_map import PhantomMap, load_map
    from jaxpalp.sim.protocol import default_protocol

    m = phantom_map if isinstance(phantom_map, PhantomMap) else load_map(phantom_map)
    diam = sorted({float(n.diameter_mm) for n in m.nodules})
    if len(diam) > 1:
        raise ValueError(f"phantom.nodules: expected one nodule diameter for the covariate "
                         f"model, got {diam} mm")
    mod = shear_modulus_kpa
    if mod is None:
        mod = m.tissue.get("shear_modulus_kpa", m.simulation.get("shear_modulus_kpa"))
    out = {}
    for d in DIRECTIONS:
        over = {}
        if speed_mm_s is not None:
            over["speed_mm_s"] = float(speed_mm_s)
        if indentation_mm and d in indentation_mm:
            over["indentation_mm"] = float(indentation_mm[d])
        p = default_protocol(d, **over)
        out[d] = {"thickness_mm": float(m.thickness_mm),
                  "nodule_diameter_mm": diam[0] if diam else None,
                  "speed_mm_s": float(p.speed_mm_s), "indentation_mm": float(p.indentation_mm),
                  "shear_modulus_kpa": None if mod is None else float(mod)}
    return out
