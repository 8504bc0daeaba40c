"""``jaxpalp demo``: one autonomous palpation per case (nodule at 2, 4, 6, 8 mm, none).

Sensing samples prominences from the shipped **synthetic** sensor tables
(:mod:`jaxpalp.synthetic`, not measured data); the five episodes run batched through
:func:`jaxpalp.controller.run_episode` (vmap over ``lax.while_loop``), and the per-sweep
table is read back from each episode's history.
"""

from __future__ import annotations

import json
import sys
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .controller import DIRECTION_NAMES, Controller, Thresholds, run_episode, table_sense

#: The demo's cases: depths (mm) and None for no nodule.
CASES: tuple[float | None, ...] = (2.0, 4.0, 6.0, 8.0, None)
#: Where the demo's hidden nodule lies (mm), reported by every sweep over it.
NODULE_XY_MM = (20.0, 60.0)


class Episode(NamedTuple):
    """One demo palpation, as plain Python data."""

    true_depth_mm: float | None
    sweeps: list[dict]
    result: dict


def run_demo(
    seed: int = 0, rule: str = "min_variance", thresholds: Thresholds = Thresholds()
) -> list[Episode]:
    """Run the five demo palpations and return them as plain data.

    Args:
        seed: PRNG seed.
        rule: longitudinal stiffness rule ("min_variance", "eig", "fixed", "random").
        thresholds: Algorithm 1's thresholds.
    """
    from .io import load_synthetic_tables

    grid, tables, _ = load_synthetic_tables()
    lat, lon = tables["lateral"], tables["longitudinal"]
    ctrl = Controller(grid, lat, lon, thresholds=thresholds, rule=rule)
    cells = jnp.asarray(
        [grid.n_depth if d is None else int(np.argmin(np.abs(grid.depths - d))) for d in CASES]
    )

    def episode(key, cell):
        sense = table_sense(lat, lon, cell, *NODULE_XY_MM)
        return run_episode(ctrl, sense, key)

    keys = jax.random.split(jax.random.key(seed), len(CASES))
    states = jax.jit(jax.vmap(episode))(keys, cells)
    results = jax.vmap(ctrl.result)(states)
    out = []
    for i, depth in enumerate(CASES):
        h = jax.tree.map(lambda a, i=i: np.asarray(a[i]), states.history)
        n = int(states.sweeps[i])
        rows = []
        for j in range(n):
            p_d = np.exp(h.log_p_depth[j])
            rows.append(
                {
                    "sweep": j + 1,
                    "direction": DIRECTION_NAMES[int(h.direction[j])],
                    "stiffness_nm_per_rad": float(grid.stiffnesses[int(h.stiffness_index[j])]),
                    "prominence_n": float(h.prominence[j]),
                    "p_nodule": float(jax.nn.sigmoid(h.logit_nodule[j])),
                    "max_p_depth": float(p_d.max()),
                    "info_gain_nats": float(h.info_gain[j]),
                    "valid": bool(h.valid[j]),
                    "p_depth": p_d.tolist(),
                }
            )
        r = jax.tree.map(lambda a, i=i: np.asarray(a[i]), results)
        result = {
            "p_nodule": float(r.p_nodule),
            "detected": bool(r.p_nodule >= ctrl.thresholds.p_nodule),
            "depth_mm": float(r.depth_estimate),
            "max_p_depth": float(r.p_depth.max()),
            "x_mm": None if np.isnan(r.x) else float(r.x),
            "y_mm": None if np.isnan(r.y) else float(r.y),
            "sweeps": int(r.sweeps),
        }
        out.append(Episode(depth, rows, result))
    return out


def format_episode(ep: Episode) -> str:
    """A readable per-sweep table and the final estimate."""
    truth = "no nodule" if ep.true_depth_mm is None else f"nodule at {ep.true_depth_mm:g} mm"
    lines = [
        f"== {truth} ==",
        f"{'sweep':>5} {'direction':<12} {'K Nm/rad':>8} {'F N':>8} {'P(N)':>9} "
        f"{'max P(d)':>8} {'IG nats':>8}",
    ]
    for s in ep.sweeps:
        lines.append(
            f"{s['sweep']:>5} {s['direction']:<12} {s['stiffness_nm_per_rad']:>8.2f} "
            f"{s['prominence_n']:>8.3f} {s['p_nodule']:>9.5f} {s['max_p_depth']:>8.3f} "
            f"{s['info_gain_nats']:>8.3f}" + ("" if s["valid"] else "  (rejected)")
        )
    r = ep.result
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


def plot_episodes(episodes: list[Episode], depths: np.ndarray, path: str) -> None:
    """A Fig. 14-style figure: P(d) after each sweep; IG and stiffness across sweeps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with_nodule = [e for e in episodes if e.true_depth_mm is not None]
    fig, axes = plt.subplots(2, len(with_nodule), figsize=(3.2 * len(with_nodule), 5.6))
    axes = np.atleast_2d(axes)
    for col, ep in enumerate(with_nodule):
        ax = axes[0, col]
        cmap = plt.get_cmap("viridis")
        n = len(ep.sweeps)
        for j, s in enumerate(ep.sweeps):
            ax.plot(depths, s["p_depth"], color=cmap(j / max(n - 1, 1)), label=f"sweep {j + 1}")
        ax.axvline(ep.true_depth_mm, color="k", ls="--", lw=0.8)
        ax.set_title(f"nodule {ep.true_depth_mm:g} mm: est. {ep.result['depth_mm']:.2f} mm")
        ax.set_xlabel("depth d (mm)")
        if col == 0:
            ax.set_ylabel("P(d)")
        ax.legend(fontsize=6)
        ax2 = axes[1, col]
        sweeps = [s["sweep"] for s in ep.sweeps]
        ax2.bar(sweeps, [s["info_gain_nats"] for s in ep.sweeps], color="tab:blue", alpha=0.6)
        ax2.set_xlabel("sweep")
        if col == 0:
            ax2.set_ylabel("IG = KL (nats)")
        ax3 = ax2.twinx()
        ax3.plot(sweeps, [s["stiffness_nm_per_rad"] for s in ep.sweeps], "o-", color="tab:red")
        ax3.set_ylim(0.64, 0.95)
        if col == len(with_nodule) - 1:
            ax3.set_ylabel("stiffness K (Nm/rad)", color="tab:red")
    fig.suptitle("jaxpalp demo (synthetic sensor tables): P(d) after each sweep, IG and K")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _run(args) -> int:
    from .grid import Grid

    th = Thresholds(args.p_nodule_th, args.p_depth_th, args.info_gain_th)
    episodes = run_demo(seed=args.seed, rule=args.rule, thresholds=th)
    if args.json:
        doc = [
            {"true_depth_mm": e.true_depth_mm, "sweeps": e.sweeps, "result": e.result}
            for e in episodes
        ]
        json.dump({"rule": args.rule, "sensor": "synthetic", "episodes": doc}, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(
            f"jaxpalp demo: Algorithm 1 with the '{args.rule}' rule; prominences sampled "
            "from the shipped SYNTHETIC sensor tables (not measured data)\n"
        )
        for e in episodes:
            print(format_episode(e) + "\n")
    if args.plot:
        plot_episodes(episodes, Grid.paper().depths, args.plot)
        if not args.json:
            print(f"figure written to {args.plot}")
    return 0


def register(subparsers) -> None:
    """Add the ``demo`` subcommand."""
    p = subparsers.add_parser(
        "demo", help="one autonomous palpation per case (2, 4, 6, 8 mm, no nodule)"
    )
    p.add_argument("--seed", type=int, default=0, help="PRNG seed (default 0)")
    p.add_argument(
        "--rule", default="min_variance", choices=["min_variance", "eig", "fixed", "random"],
        help="longitudinal stiffness rule (default: the paper's min_variance)",
    )
    p.add_argument("--json", action="store_true", help="print the palpations as JSON")
    p.add_argument("--plot", metavar="PATH", help="write a Fig. 14-style PNG")
    p.add_argument("--p-nodule-th", type=float, default=0.8, help="P_N^th (default 0.8)")
    p.add_argument("--p-depth-th", type=float, default=0.7, help="P_d^th (default 0.7)")
    p.add_argument("--info-gain-th", type=float, default=0.02, help="IG^th nats (0.02)")
    p.set_defaults(func=_run)
