"""``jaxpalp demo``: one autonomous palpation per case (nodule at 2, 4, 6, 8 mm, none).

Two sensing levels, both through :func:`jaxpalp.controller.run_episode` (the five
episodes vmapped over ``lax.while_loop``):

- ``trace`` (default): every sweep is a raw simulated sweep (``jaxpalp.sim``: 10 kHz force,
  50 Hz position, 20 Hz tactile) processed by the signal pipeline (``jaxpalp.signal``),
  the probe on a simulated Ecoflex phantom with a hidden nodule;
- ``table``: prominences sampled from the sensor tables themselves (fast).

The controller's sensor tables come from :func:`jaxpalp.cli.tables.load_tables`: the
shipped fitted model's tables (``models.default_tables``, the default), or the shipped
synthetic tables of :mod:`jaxpalp.synthetic` (``--tables synthetic``).
"""

from __future__ import annotations

from typing import NamedTuple

from .tables import TABLE_SOURCES

HELP = "one autonomous palpation per case (2, 4, 6, 8 mm, no nodule)"

#: The demo's cases: depths (mm) and None for no nodule.
CASES: tuple[float | None, ...] = (2.0, 4.0, 6.0, 8.0, None)
#: Where the demo's hidden nodule lies (mm), reported by every sweep over it.
NODULE_XY_MM = (20.0, 60.0)


class Episode(NamedTuple):
    """One demo palpation, as plain Python data."""

    true_depth_mm: float | None
    sweeps: list[dict]
    result: dict


def _table_states(ctrl, cells, key):
    """The five episodes, sensing prominences sampled from the controller's tables."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxpalp.controller import run_episode, table_sense

    def episode(k, cell):
        return run_episode(ctrl, table_sense(ctrl.lateral, ctrl.longitudinal, cell,
                                             *NODULE_XY_MM), k)

    states = jax.jit(jax.vmap(episode))(jax.random.split(key, len(cells)), jnp.asarray(cells))
    return np.tile(np.asarray(NODULE_XY_MM), (len(cells), 1)), states


def _trace_states(ctrl, cells, key):
    """The five episodes on raw simulated sweeps through the signal pipeline."""
    import jax

    from jaxpalp import sim
    from jaxpalp.studies.episodes import trace_level

    phantom = sim.ecoflex_phantom(
        surface=sim.random_surface(jax.random.fold_in(key, 99)),
        nodule_depth_mm=[5.0], nodule_x_mm=[0.0], nodule_y_mm=[0.0],
    )
    _, xy, states = trace_level(ctrl, phantom, sim.vlm_probe(ctrl.grid.k_detect), cells, key,
                                chunk=len(cells))
    return xy, states


def run_demo(grid, tables: dict, *, sensing: str = "trace", seed: int = 0,
             rule: str = "min_variance", thresholds=None) -> list[Episode]:
    """Run the five demo palpations and return them as plain data.

    Args:
        grid: the controller's grid.
        tables: {"lateral": MixtureTable, "longitudinal": MixtureTable} on ``grid``.
        sensing: "trace" (raw simulated sweeps) or "table" (sampled prominences).
        seed: PRNG seed.
        rule: longitudinal stiffness rule (one of ``jaxpalp.controller.RULES``).
        thresholds: Algorithm 1's ``Thresholds`` (default: the paper's).
    """
    import jax
    import numpy as np

    from jaxpalp.controller import Controller, Thresholds
    from jaxpalp.summary import result_dict, sweep_rows

    states_of = {"trace": _trace_states, "table": _table_states}
    if sensing not in states_of:
        raise ValueError(f"sensing: expected 'trace' or 'table', got {sensing!r}")
    ctrl = Controller(grid, tables["lateral"], tables["longitudinal"],
                      thresholds=Thresholds() if thresholds is None else thresholds,
                      rule=rule, max_sweeps=15)
    cells = np.asarray([grid.n_depth if d is None else grid.depth_index(d) for d in CASES],
                       np.int32)
    xy, states = states_of[sensing](ctrl, cells, jax.random.key(seed))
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
    from jaxpalp.summary import format_sweeps

    r = ep.result
    if ep.true_depth_mm is None:
        truth = "no nodule"
    else:
        truth = (f"nodule at {ep.true_depth_mm:g} mm depth, (x, y) = "
                 f"({r['true_x_mm']:.1f}, {r['true_y_mm']:.1f}) mm")
    return format_sweeps(ep.sweeps, r, truth)


def plot_episodes(episodes: list[Episode], depths, path: str) -> None:
    """A Fig. 14-style figure of the nodule cases (needs the ``plot`` extra)."""
    from .report import plot_palpations

    cols = [(e.true_depth_mm, e.sweeps, e.result) for e in episodes if e.true_depth_mm is not None]
    plot_palpations(cols, depths, path, "jaxpalp demo: P(d) after each sweep, IG, K")


def run(args) -> int:
    """``jaxpalp demo``: print (or ``--json``) the five palpations, ``--plot`` a figure."""
    import json
    import sys

    from jaxpalp.controller import Thresholds

    from .tables import load_tables

    th = Thresholds(args.p_nodule_th, args.p_depth_th, args.info_gain_th)
    grid, tables, label, _ = load_tables(args.tables)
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


def add_arguments(p) -> None:
    """The ``demo`` options."""
    from jaxpalp.controller import RULES

    p.add_argument("--seed", type=int, default=0, help="PRNG seed (default 0)")
    p.add_argument("--rule", default="min_variance", choices=RULES,
                   help="longitudinal stiffness rule (default: the paper's min_variance)")
    p.add_argument("--sensing", default="trace", choices=["trace", "table"],
                   help="trace: raw simulated sweeps through the signal pipeline (default); "
                   "table: prominences sampled from the sensor tables")
    p.add_argument("--tables", default="fitted", choices=TABLE_SOURCES,
                   help="the controller's likelihoods: the shipped fitted model (default) or "
                   "the synthetic closed-form tables")
    p.add_argument("--json", action="store_true", help="print the palpations as JSON")
    p.add_argument("--plot", metavar="PATH", help="write a Fig. 14-style PNG")
    p.add_argument("--p-nodule-th", type=float, default=0.8, help="P_N^th (default 0.8)")
    p.add_argument("--p-depth-th", type=float, default=0.7, help="P_d^th (default 0.7)")
    p.add_argument("--info-gain-th", type=float, default=0.02, help="IG^th nats (0.02)")
