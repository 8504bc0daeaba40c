"""``jaxpalp demo``: one autonomous palpation per case (nodule at 2, 4, 6, 8 mm, none).

Two sensing levels, both through :func:`jaxpalp.controller.run_episode` (the five
episodes vmapped over ``lax.while_loop``):

- ``trace`` (default): every sweep is a raw simulated sweep (``jaxpalp.sim``: 10 kHz force,
  50 Hz position, 20 Hz tactile) processed by the signal pipeline (``jaxpalp.signal``),
  the probe on a simulated Ecoflex phantom with a hidden nodule;
- ``table``: prominences sampled from the sensor tables themselves (fast).

The controller's sensor tables come from the caller: the CLI (the composition root) gives
the shipped fitted model's tables (``models.default_tables``), or the shipped synthetic
tables of :mod:`jaxpalp.synthetic` when asked (``--tables synthetic``).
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
    grid,
    tables: dict,
    *,
    sensing: str = "trace",
    seed: int = 0,
    rule: str = "min_variance",
    thresholds: Thresholds = Thresholds(),
) -> list[Episode]:
    """Run the five demo palpations and return them as plain data.

    Args:
        grid: the controller's grid.
        tables: {"lateral": MixtureTable, "longitudinal": MixtureTable} on ``grid``.
        sensing: "trace" (raw simulated sweeps) or "table" (sampled prominences).
        seed: PRNG seed.
        rule: longitudinal stiffness rule ("min_variance", "eig", "fixed", "random").
        thresholds: Algorithm 1's thresholds.
    """
    lat, lon = tables["lateral"], tables["longitudinal"]
    ctrl = Controller(grid, lat, lon, thresholds=thresholds, rule=rule, max_sweeps=15)
    cells = np.asarray(
        [grid.n_depth if d is None else grid.depth_index(d) for d in CASES],
        np.int32,
    )
    key = jax.random.key(seed)
    if sensing == "trace":
        from . import sim
        from .evaluation import trace_level

        phantom = sim.ecoflex_phantom(
            surface=sim.random_surface(jax.random.fold_in(key, 99)),
            nodule_depth_mm=[5.0], nodule_x_mm=[0.0], nodule_y_mm=[0.0],
        )
        _, xy, states = trace_level(ctrl, phantom, sim.vlm_probe(grid.k_detect), cells, key,
                                    chunk=len(cells))
    elif sensing == "table":
        def episode(k, cell):
            return run_episode(ctrl, table_sense(lat, lon, cell, *NODULE_XY_MM), k)

        states = jax.jit(jax.vmap(episode))(jax.random.split(key, len(CASES)),
                                            jnp.asarray(cells))
        xy = np.tile(np.asarray(NODULE_XY_MM), (len(CASES), 1))
    else:
        raise ValueError(f"sensing: expected 'trace' or 'table', got {sensing!r}")
    out = []
    for i, depth in enumerate(CASES):
        state = jax.tree.map(lambda a, i=i: a[i], states)
        result = result_dict(ctrl, state)
        result["true_x_mm"], result["true_y_mm"] = (
            (None, None) if depth is None else (float(xy[i, 0]), float(xy[i, 1])))
        out.append(Episode(depth, sweep_rows(ctrl, state), result))
    return out


def format_episode(ep: Episode) -> str:
    """A readable per-sweep table and the final estimate."""
    r = ep.result
    if ep.true_depth_mm is None:
        truth = "no nodule"
    else:
        truth = (f"nodule at {ep.true_depth_mm:g} mm depth, (x, y) = "
                 f"({r['true_x_mm']:.1f}, {r['true_y_mm']:.1f}) mm")
    return format_sweeps(ep.sweeps, r, truth)


def plot_episodes(episodes: list[Episode], depths: np.ndarray, path: str) -> None:
    """A Fig. 14-style figure of the nodule cases."""
    cols = [(e.true_depth_mm, e.sweeps, e.result) for e in episodes if e.true_depth_mm is not None]
    plot_palpations(cols, depths, path, "jaxpalp demo: P(d) after each sweep, IG, K")


def load_tables(which: str):
    """(grid, tables, label) for the demo: the shipped fitted model or the synthetic tables.

    Part of the CLI's composition root: the only place in ``jaxpalp`` that reaches into
    ``models`` (lazily), which ``jaxpalp``'s library code never imports.
    """
    from .grid import Grid
    from .io import load_synthetic_tables

    if which == "fitted":
        import models  # composition root: the CLI wires the packages together

        grid = Grid.paper()
        return grid, models.default_tables(grid), (
            f"the shipped fitted model {models.DEFAULT_MODEL} (fitted on a SIMULATED campaign)")
    if which == "synthetic":
        grid, tables, _ = load_synthetic_tables()
        return grid, tables, "the shipped SYNTHETIC closed-form tables (not measured data)"
    raise ValueError(f"--tables: expected 'fitted' or 'synthetic', got {which!r}")


def _run(args) -> int:
    th = Thresholds(args.p_nodule_th, args.p_depth_th, args.info_gain_th)
    grid, tables, label = load_tables(args.tables)
    episodes = run_demo(grid, tables, sensing=args.sensing, seed=args.seed, rule=args.rule,
                        thresholds=th)
    sensing = ("raw simulated sweeps through the signal pipeline" if args.sensing == "trace"
               else "prominences sampled from the tables")
    if args.json:
        doc = [
            {"true_depth_mm": e.true_depth_mm, "sweeps": e.sweeps, "result": e.result}
            for e in episodes
        ]
        json.dump({"rule": args.rule, "tables": args.tables, "sensing": args.sensing,
                   "episodes": doc}, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(f"jaxpalp demo: Algorithm 1 with the '{args.rule}' rule; likelihoods: {label}; "
              f"sensing: {sensing}\n")
        for e in episodes:
            print(format_episode(e) + "\n")
    if args.plot:
        plot_episodes(episodes, grid.depths, args.plot)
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
    p.add_argument("--sensing", default="trace", choices=["trace", "table"],
                   help="trace: raw simulated sweeps through the signal pipeline (default); "
                   "table: prominences sampled from the sensor tables")
    p.add_argument("--tables", default="fitted", choices=["fitted", "synthetic"],
                   help="the controller's likelihoods: the shipped fitted model (default) or "
                   "the synthetic closed-form tables")
    p.add_argument("--json", action="store_true", help="print the palpations as JSON")
    p.add_argument("--plot", metavar="PATH", help="write a Fig. 14-style PNG")
    p.add_argument("--p-nodule-th", type=float, default=0.8, help="P_N^th (default 0.8)")
    p.add_argument("--p-depth-th", type=float, default=0.7, help="P_d^th (default 0.7)")
    p.add_argument("--info-gain-th", type=float, default=0.02, help="IG^th nats (0.02)")
    p.set_defaults(func=_run)
