"""Turning controller histories into plain records, tables and Fig. 14-style plots.

Used by the demo, the evaluation report and the rig runner's summaries, so that a
palpation is described the same way everywhere.
"""

from __future__ import annotations

import numpy as np

from .controller import DIRECTION_NAMES, Controller, ControllerState


def _sigmoid(a):
    return 1.0 / (1.0 + np.exp(-np.asarray(a, np.float64)))


def sweep_rows(ctrl: Controller, state: ControllerState) -> list[dict]:
    """One dict per sweep of an (unbatched) state's history.

    Keys: sweep, direction, stiffness_nm_per_rad, prominence_n, p_nodule, max_p_depth,
    info_gain_nats, valid, p_depth (list).
    """
    h = state.history
    n = min(int(state.sweeps), int(h.direction.shape[0]))
    rows = []
    for j in range(n):
        p_d = np.exp(np.asarray(h.log_p_depth[j], np.float64))
        rows.append(
            {
                "sweep": j + 1,
                "direction": DIRECTION_NAMES[int(h.direction[j])],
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
    """The final estimate of an (unbatched) state as plain data (NaN -> None)."""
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


def format_sweeps(rows: list[dict], result: dict, title: str) -> str:
    """A readable per-sweep table and the final estimate."""
    lines = [
        f"== {title} ==",
        f"{'sweep':>5} {'direction':<12} {'K Nm/rad':>8} {'F N':>8} {'P(N)':>9} "
        f"{'max P(d)':>8} {'IG nats':>8}",
    ]
    for s in rows:
        lines.append(
            f"{s['sweep']:>5} {s['direction']:<12} {s['stiffness_nm_per_rad']:>8.2f} "
            f"{s['prominence_n']:>8.3f} {s['p_nodule']:>9.5f} {s['max_p_depth']:>8.3f} "
            f"{s['info_gain_nats']:>8.3f}" + ("" if s["valid"] else "  (rejected)")
        )
    r = result
    if r["detected"]:
        where = ""
        if r["x_mm"] is not None and r["y_mm"] is not None:
            where = f" at (x, y) = ({r['x_mm']:.1f}, {r['y_mm']:.1f}) mm"
        lines.append(
            f"-> nodule detected (P(N) = {r['p_nodule']:.5f}){where}, depth "
            f"{r['depth_mm']:.2f} mm (max P(d) = {r['max_p_depth']:.2f}), {r['sweeps']} sweeps"
        )
    else:
        lines.append(f"-> no nodule (P(N) = {r['p_nodule']:.5f}), {r['sweeps']} sweeps")
    return "\n".join(lines)


def plot_palpations(
    palpations: list[tuple[float, list[dict], dict]],
    depths: np.ndarray,
    path: str,
    title: str,
) -> None:
    """A Fig. 14-style figure: P(d) after each sweep (top); IG and stiffness (bottom).

    Args:
        palpations: (true depth mm, sweep rows, result) per column.
        depths: the depth grid (mm).
        path: PNG path.
        title: the figure's title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n_col = len(palpations)
    fig, axes = plt.subplots(2, n_col, figsize=(3.2 * n_col, 5.6), squeeze=False)
    cmap = plt.get_cmap("viridis")
    for col, (depth, rows, result) in enumerate(palpations):
        ax = axes[0, col]
        n = len(rows)
        for j, s in enumerate(rows):
            ax.plot(depths, s["p_depth"], color=cmap(j / max(n - 1, 1)), label=f"sweep {j + 1}")
        ax.axvline(depth, color="k", ls="--", lw=0.8)
        ax.set_title(f"nodule {depth:g} mm: est. {result['depth_mm']:.2f} mm", fontsize=9)
        ax.set_xlabel("depth d (mm)")
        if col == 0:
            ax.set_ylabel("P(d)")
        ax.legend(fontsize=6)
        ax2 = axes[1, col]
        sweeps = [s["sweep"] for s in rows]
        ax2.bar(sweeps, [s["info_gain_nats"] for s in rows], color="tab:blue", alpha=0.6)
        ax2.set_xlabel("sweep")
        if col == 0:
            ax2.set_ylabel("IG = KL (nats)")
        ax3 = ax2.twinx()
        ax3.plot(sweeps, [s["stiffness_nm_per_rad"] for s in rows], "o-", color="tab:red")
        ax3.set_ylim(0.64, 0.95)
        if col == n_col - 1:
            ax3.set_ylabel("stiffness K (Nm/rad)", color="tab:red")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
