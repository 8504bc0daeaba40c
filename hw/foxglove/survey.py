"""A survey's messages for Foxglove: the P(nodule) map as a ``foxglove.Grid`` and the
scene (swept lines, the nodules found with their 90 % depth interval).

The map is :func:`hw.view.survey.survey_map`'s (the live page's and the MCAP export's:
the logged sweeps replayed through the survey belief); this module only lays it out in
Foxglove's schemas (stage frame, metres, z up, the surface at z = 0).
"""

from __future__ import annotations

import base64

import numpy as np

from jaxpalp.sim.phantom import NODULE_DIAMETER_MM

from ..view.scene import sweep_line
from .messages import STAGE, color, entity, pose, segment, time_of

#: The ``foxglove.Grid`` field that holds P(nodule) (float32, one per cell).
GRID_FIELD = "p_nodule"


def grid_message(the_map: dict, ns: int) -> dict:
    """The ``foxglove.Grid`` of a survey map (:func:`hw.view.survey.survey_map`): one
    float32 field :data:`GRID_FIELD` per cell, rows along y (row-major, y-major, as the
    schema lays them), the grid's corner at the first cell's lower-left edge.

    Raises:
        ValueError: a map whose cell centres are not evenly spaced, or whose ``p`` does not
            have the map's ``shape``.
    """
    x = np.asarray(the_map["x_mm"], np.float64)
    y = np.asarray(the_map["y_mm"], np.float64)
    p = np.asarray(the_map["p"], np.float32)
    if p.shape != tuple(the_map["shape"]) or p.shape != (y.size, x.size):
        raise ValueError(f"map.p: expected shape {tuple(the_map['shape'])} = (len(y_mm), "
                         f"len(x_mm)), got {p.shape}")
    steps = np.concatenate([np.diff(x), np.diff(y)])
    cell = float(steps[0]) if steps.size else 1.0
    if steps.size and not np.allclose(steps, cell, rtol=1e-6, atol=1e-9):
        raise ValueError("map: expected cell centres evenly spaced in x and y")
    data = np.ascontiguousarray(p, "<f4").tobytes()
    return {"timestamp": time_of(ns), "frame_id": STAGE,
            "pose": pose((x[0] - cell / 2) * 1e-3, (y[0] - cell / 2) * 1e-3, 0.0),
            "column_count": int(x.size), "cell_size": {"x": cell * 1e-3, "y": cell * 1e-3},
            "row_stride": 4 * int(x.size), "cell_stride": 4,
            "fields": [{"name": GRID_FIELD, "offset": 0, "type": "FLOAT32"}],
            "data": base64.b64encode(data).decode("ascii")}


def survey_scene(st: dict, ns: int) -> dict:
    """The ``foxglove.SceneUpdate`` of a survey state (:func:`hw.view.survey.survey_state`):
    entities "sweeps" (each commanded line, the last one highlighted) and "nodules" (each
    nodule found: a 16 mm sphere at its depth, opacity P(nodule), its 90 % depth interval
    as a vertical line, a label). Metres."""
    rows = st.get("sweeps", [])
    lines = [segment(*sweep_line(r), color(1.0, 0.8, 0.1) if i == len(rows) - 1
                     else color(0.6, 0.6, 0.6, 0.8), 3.0 if i == len(rows) - 1 else 1.5)
             for i, r in enumerate(rows)]
    spheres, bars, texts = [], [], []
    r_mm = NODULE_DIAMETER_MM / 2.0
    for n in st.get("found", []):
        x, y, d = n["x_mm"], n["y_mm"], n["depth_mm"]
        lo, hi = n["interval_mm"]
        spheres.append({"pose": pose(x * 1e-3, y * 1e-3, -(d + r_mm) * 1e-3),
                        "size": {"x": 2 * r_mm * 1e-3, "y": 2 * r_mm * 1e-3,
                                 "z": 2 * r_mm * 1e-3},
                        "color": color(0.9, 0.3, 0.1, max(0.15, float(n["p_nodule"])))})
        bars.append(segment((x, y, -lo), (x, y, -hi), color(0.1, 0.4, 0.9), 4.0))
        texts.append({"pose": pose(x * 1e-3, y * 1e-3, 0.01), "billboard": True,
                      "font_size": 14.0, "scale_invariant": True, "color": color(1, 1, 1),
                      "text": f"P {n['p_nodule']:.3f}  d {d:.2f} mm [{lo:.2f}, {hi:.2f}]"})
    return {"deletions": [], "entities": [entity(ns, "sweeps", lines=lines),
                                          entity(ns, "nodules", spheres=spheres, lines=bars,
                                                 texts=texts)]}
