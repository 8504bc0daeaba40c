"""Closed-loop evaluation of a (transferred) likelihood model on a held-out campaign."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

from jaxpalp.controller import Controller, Thresholds
from jaxpalp.grid import DIRECTIONS, Grid
from models.fitted import FittedModel
from models.table import predictive_table

__all__ = ["PREDICTIVE_DRAWS", "closed_loop", "controller_grid"]

#: Posterior draws the evaluation's predictive tables integrate for a transferred model
#: (8 draws represent a few-shot posterior coarsely: 32 lowered the closed-loop depth RMSE
#: by 3-7 % on four simulated targets).
PREDICTIVE_DRAWS = 32


def controller_grid(ds: xr.Dataset, k_detect: float | None = None) -> Grid:
    """The paper's depth grid on the campaign's stiffness levels (K_detect: the level
    nearest the paper's 0.68 Nm/rad unless given)."""
    base = Grid.paper()
    ks = ds["stiffness"].values.astype(float)
    kd = base.k_detect if k_detect is None else float(k_detect)
    kd = float(ks[np.argmin(np.abs(ks - kd))])
    return Grid(base.depths, ks, k_detect=kd)


def closed_loop(
    model: FittedModel,
    held_out: xr.Dataset,
    key: jax.Array,
    *,
    n_episodes: int = 200,
    rule: str = "min_variance",
    n_draws: int = PREDICTIVE_DRAWS,
    thresholds: Thresholds = Thresholds(),
    grid: Grid | None = None,
    lateral_rule: str = "fixed",
    ambiguous_sweeps: int = 0,
) -> dict:
    """Closed-loop palpation of a held-out campaign with ``model``'s predictive tables.

    ``n_episodes`` episodes per case (a nodule at 2, 4, 6, 8 mm, and none), each sweep
    resampling a held-out trial (``jaxpalp.studies.episodes.campaign_sense``, batched by
    ``run_batched``, scored by ``summarise``: the depth RMSE is over the detected
    episodes, detection is P(N) >= ``thresholds.p_nodule``). The tables are
    ``models.predictive_table(model, grid, direction, n_draws)``, so the remaining
    parameter uncertainty of a transfer is integrated. ``lateral_rule`` and
    ``ambiguous_sweeps`` are the controller's (:class:`jaxpalp.Controller`; the defaults
    are the paper's fixed K_detect and stopping rule).

    Returns:
        dict: rmse_mm, max_abs_error_mm, detection_rate, false_positive_rate,
        median_sweeps, and ``summary`` (``summarise``'s per-case dict).
    """
    from jaxpalp.studies.episodes import campaign_episode, protocol_cells, run_batched
    from jaxpalp.studies.metrics import summarise

    from ..policy_study import CASE_DEPTHS_MM, condition_lookup, held_out_prominences

    grid = controller_grid(held_out) if grid is None else grid
    prom = jnp.asarray(held_out_prominences(held_out, grid))
    tables = {d: predictive_table(model, grid, d, n_draws) for d in DIRECTIONS}
    ctrl = Controller(grid, tables["lateral"], tables["longitudinal"], thresholds=thresholds,
                      rule=rule, lateral_rule=lateral_rule, ambiguous_sweeps=ambiguous_sweeps)
    look = jnp.asarray(condition_lookup(grid, CASE_DEPTHS_MM))
    cells = protocol_cells(grid, CASE_DEPTHS_MM, int(n_episodes))
    out, _ = run_batched(ctrl, cells, key, chunk=4096,
                         episode=(campaign_episode, (prom, look)))
    summary = summarise(out, grid.depths, thresholds.p_nodule)
    o = summary["overall"]
    return {
        "rmse_mm": o["depth_rmse_mm"],
        "max_abs_error_mm": o["depth_max_abs_error_mm"],
        "detection_rate": o["detection_rate"],
        "false_positive_rate": o["false_positive_rate"],
        "median_sweeps": o["sweeps_median_all"],
        "summary": summary,
    }

