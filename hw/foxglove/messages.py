"""The pieces of Foxglove's own schemas (``foxglove.Time``, ``Pose``, ``Color``, a
``SceneEntity``) that the published messages are built of, in the stage frame (metres,
z up, the phantom's surface at z = 0)."""

from __future__ import annotations

#: The frame every message is in.
STAGE = "stage"


def time_of(ns: int) -> dict:
    """``foxglove.Time`` of a time in ns."""
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def pose(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> dict:
    """``foxglove.Pose`` at (x, y, z) m, unrotated."""
    return {"position": {"x": x, "y": y, "z": z},
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def color(r, g, b, a=1.0) -> dict:
    """``foxglove.Color`` (each channel in [0, 1])."""
    return {"r": r, "g": g, "b": b, "a": a}


def entity(ns: int, eid: str, **prims) -> dict:
    """A ``foxglove.SceneEntity`` with id ``eid`` at time ``ns``: the primitive lists given
    (``lines=``, ``spheres=`` ...), the others empty."""
    e = {"timestamp": time_of(ns), "frame_id": STAGE, "id": eid,
         "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False, "metadata": [],
         "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [],
         "triangles": [], "texts": [], "models": []}
    e.update(prims)
    return e


def segment(a_mm, b_mm, rgba: dict, thickness: float) -> dict:
    """A ``foxglove.LinePrimitive`` from ``a_mm`` to ``b_mm`` ((x, y, z) in mm)."""
    return {"type": 0, "pose": pose(), "thickness": thickness, "scale_invariant": True,
            "points": [{"x": p[0] * 1e-3, "y": p[1] * 1e-3, "z": p[2] * 1e-3}
                       for p in (a_mm, b_mm)],
            "color": rgba, "colors": [], "indices": []}
