"""A controller's history as plain records and text: one description of a palpation.

Pure numpy on an (unbatched) :class:`~jaxpalp.controller.ControllerState`, no plotting and
no files. The demo, the evaluation report and the rig runner all describe a palpation with
these functions, so a sweep reads the same everywhere:

- :func:`sweep_rows`: one dict per sweep (direction, stiffness Nm/rad, prominence N,
  P(N), max P(d), information gain nats, valid, P(d));
- :func:`result_dict`: the final estimate (Eq. 5 depth in mm, (x, y) in mm, P(N));
- :func:`sweep_header` / :func:`format_sweep_row`: the per-sweep text table, optionally
  with the rig's measured columns (x_n, y_n in mm, compute latency in ms);
- :func:`format_result` and :func:`format_sweeps`: the estimate's line, the whole table.
"""

from __future__ import annotations

import math

import numpy as np

from .controller import Controller, ControllerState
from .grid import DIRECTIONS

#: The rig's extra columns of the sweep table: (title, width); see :func:`format_sweep_row`.
MEASURED_COLUMNS = (("x_n mm", 7), ("y_n mm", 7), ("ms", 6))


def _sigmoid(a):
    return 1.0 / (1.0 + np.exp(-np.asarray(a, np.float64)))


def sweep_rows(ctrl: Controller, state: ControllerState) -> list[dict]:
    """One dict per sweep of an (unbatched) state's history.

    Keys: sweep, direction, stiffness_nm_per_rad, prominence_n, p_nodule, max_p_depth,
    info_gain_nats, valid, p_depth (list, P(d) over the grid's depths after the sweep).
    """
    h = state.history
    n = min(int(state.sweeps), int(h.direction.shape[0]))
    rows = []
    for j in range(n):
        p_d = np.exp(np.asarray(h.log_p_depth[j], np.float64))
        rows.append(
            {
                "sweep": j + 1,
                "direction": DIRECTIONS[int(h.direction[j])],
                "stiffness_nm_per_rad": float(ctrl.grid.stiffnesses[int(h.stiffness_index[j])]),
                "prominence_n": float(h.prominence[j]),
                "p_nodule": float(_sigmoid(h.logit_nodule[j])),
                "max_p_depth": float(p_d.max()),
                "info_gain_nats": float(h.info_gain[j]),
                "valid": bool(h.valid[j]),
                "p_depth": p_d.tolist(),
            }
        )
    return rows


def result_dict(ctrl: Controller, state: ControllerState) -> dict:
    """The final estimate of an (unbatched) state as plain data (NaN -> None).

    Keys: p_nodule, detected (P(N) >= P_N^th), depth_mm (Eq. 5), max_p_depth, x_mm, y_mm
    (None before localisation), sweeps.
    """
    r = ctrl.result(state)
    x, y = float(r.x), float(r.y)
    return {
        "p_nodule": float(r.p_nodule),
        "detected": bool(float(r.p_nodule) >= ctrl.thresholds.p_nodule),
        "depth_mm": float(r.depth_estimate),
        "max_p_depth": float(np.max(np.asarray(r.p_depth))),
        "x_mm": None if np.isnan(x) else x,
        "y_mm": None if np.isnan(y) else y,
        "sweeps": int(r.sweeps),
    }


def sweep_header(measured: bool = False) -> str:
    """The column titles of :func:`format_sweep_row` (same ``measured`` flag)."""
    line = (f"{'sweep':>5} {'direction':<12} {'K Nm/rad':>8} {'F N':>8} {'P(N)':>9} "
            f"{'max P(d)':>8} {'IG nats':>8}")
    if measured:
        line += "".join(f" {title:>{width}}" for title, width in MEASURED_COLUMNS)
    return line


def _mm(v) -> str:
    return f"{v:7.1f}" if v is not None and math.isfinite(v) else f"{'-':>7}"


def format_sweep_row(row: dict, measured: bool = False) -> str:
    """One sweep's line of the text table.

    Args:
        row: a :func:`sweep_rows` dict.
        measured: add the rig's columns: the measured ``x_n_mm`` and ``y_n_mm`` (mm, "-"
            where None or NaN) and the compute latency ``compute_s`` (shown in ms), keys
            the row must then hold (``hw.runner`` adds them).

    Returns:
        The line; a rejected observation ends with "  (rejected)".
    """
    line = (f"{row['sweep']:>5} {row['direction']:<12} {row['stiffness_nm_per_rad']:>8.2f} "
            f"{row['prominence_n']:>8.3f} {row['p_nodule']:>9.5f} {row['max_p_depth']:>8.3f} "
            f"{row['info_gain_nats']:>8.3f}")
    if measured:
        line += f" {_mm(row['x_n_mm'])} {_mm(row['y_n_mm'])} {1e3 * row['compute_s']:>6.1f}"
    return line + ("" if row["valid"] else "  (rejected)")


def format_result(result: dict) -> str:
    """The final estimate's line ("-> nodule detected ..." or "-> no nodule ...")."""
    r = result
    if r["detected"]:
        where = ""
        if r["x_mm"] is not None and r["y_mm"] is not None:
            where = f" at (x, y) = ({r['x_mm']:.1f}, {r['y_mm']:.1f}) mm"
        return (f"-> nodule detected (P(N) = {r['p_nodule']:.5f}){where}, depth "
                f"{r['depth_mm']:.2f} mm (max P(d) = {r['max_p_depth']:.2f}), {r['sweeps']} sweeps")
    return f"-> no nodule (P(N) = {r['p_nodule']:.5f}), {r['sweeps']} sweeps"


def format_sweeps(rows: list[dict], result: dict, title: str) -> str:
    """A readable per-sweep table under ``== title ==`` and the final estimate's line."""
    lines = [f"== {title} ==", sweep_header()]
    lines += [format_sweep_row(s) for s in rows]
    lines.append(format_result(result))
    return "\n".join(lines)
