"""The 3D scene of a session, as plain data: the swept lines and the nodule estimate.

Shared by the ROS 2 export (``visualization_msgs/MarkerArray``, :mod:`hw.ros2.export`)
and the Foxglove server (``foxglove.SceneUpdate``, :mod:`hw.foxglove`). Stage frame,
millimetres, z up: the phantom's surface is z = 0, the nodule's top is ``depth_mm`` below
it (the depth d of the paper, surface to the top of the 16 mm sphere), so its centre is at
z = -(d + 8 mm).
"""

from __future__ import annotations

from jaxpalp.sim.phantom import NODULE_DIAMETER_MM


def estimate(sweeps: list[dict]) -> dict | None:
    """The nodule estimate after the last sweep whose belief is logged.

    Args:
        sweeps: :func:`hw.view.state.session_state`'s ``sweeps`` rows (in order).

    Returns:
        None before any belief; else {sequence, p_nodule, max_p_depth, depth_mm,
        interval_mm (90 %), x_mm, y_mm (the latest sweep that measured each, None before
        one did), centre_mm (x, y, z of the sphere's centre, or None without x and y),
        radius_mm}.
    """
    rows = [r for r in sweeps if r.get("p_nodule") is not None]
    if not rows:
        return None
    last = rows[-1]
    seen = [r for r in sweeps if r["sequence"] <= last["sequence"]]
    x = next((r["x_n_mm"] for r in reversed(seen) if r.get("x_n_mm") is not None), None)
    y = next((r["y_n_mm"] for r in reversed(seen) if r.get("y_n_mm") is not None), None)
    r_mm = NODULE_DIAMETER_MM / 2.0
    depth = last.get("depth_mm")
    centre = None
    if x is not None and y is not None and depth is not None:
        centre = (float(x), float(y), -(float(depth) + r_mm))
    return {"sequence": last["sequence"], "p_nodule": last["p_nodule"],
            "max_p_depth": last["max_p_depth"], "depth_mm": depth,
            "interval_mm": last.get("interval_mm"), "x_mm": x, "y_mm": y,
            "centre_mm": centre, "radius_mm": r_mm}


def sweep_line(row: dict) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """A sweep's commanded line (start, end) of the reported point, on the surface (mm)."""
    x0, y0 = row["start_mm"]
    x1, y1 = row["end_mm"]
    return (float(x0), float(y0), 0.0), (float(x1), float(y1), 0.0)
