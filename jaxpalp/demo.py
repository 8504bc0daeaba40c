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

from .controller import Controller, Thresholds, run_episode, table_sense
from .report import format_sweeps, plot_palpations, result_dict, sweep_rows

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
    out = []
    for i, depth in enumerate(CASES):
        state = jax.tree.map(lambda a, i=i: a[i], states)
        out.append(Episode(depth, sweep_rows(ctrl, state), result_dict(ctrl, state)))
    return out


def format_episode(ep: Episode) -> str:
    """A readable per-sweep table and the final estimate."""
    truth = "no nodule" if ep.true_depth_mm is None else f"nodule at {ep.true_depth_mm:g} mm"
    return format_sweeps(ep.sweeps, ep.result, truth)


def plot_episodes(episodes: list[Episode], depths: np.ndarray, path: str) -> None:
    """A Fig. 14-style figure of the nodule cases."""
    cols = [(e.true_depth_mm, e.sweeps, e.result) for e in episodes if e.true_depth_mm is not None]
    plot_palpations(
        cols, depths, path, "jaxpalp demo (synthetic sensor tables): P(d) after each sweep, IG, K"
    )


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
