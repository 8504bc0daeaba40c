"""Bridge to the core: fitted likelihoods as the ``jaxpalp.MixtureTable`` the controller uses.

- :func:`to_table` evaluates a model's density at every (stiffness, depth) of a grid and
  the no-nodule cell: for a :class:`~models.fitted.FittedModel` the smooth mixture at the
  posterior mean of its coefficients (plug-in), for a :class:`~models.kde.KDEModel` the
  paper's interpolated KDE (exact, as a normal mixture).
- :func:`predictive_table` integrates parameter uncertainty: the posterior predictive
  p(F | d, K) = E_theta[p(F | d, K, theta)] estimated by Monte Carlo over ``n_draws``
  posterior draws evenly spaced across chains, written exactly as one mixture of
  ``n_draws x C`` components with weights w_c(theta_s) / n_draws (no moment matching, so
  skew and tails survive; the controller's cost grows linearly with the component count).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxpalp.grid import DIRECTIONS, Grid
from jaxpalp.sensor import MixtureTable

from .fitted import DirectionFit, FittedModel
from .kde import KDEModel
from .mixture import _jnp_design, row_params


def _grid_points(fit: DirectionFit, grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = fit.spec.depth_range_mm
    d = grid.depths
    if d[0] < lo - 1e-9 or d[-1] > hi + 1e-9:
        raise ValueError(
            f"grid.depths: the model was fitted on depths [{lo}, {hi}] mm and does not "
            f"extrapolate; got {d[0]}..{d[-1]} mm"
        )
    klo, khi = fit.spec.stiffness_range_nm_per_rad
    k = grid.stiffnesses
    if k[0] < klo - 1e-9 or k[-1] > khi + 1e-9:
        raise ValueError(
            f"grid.stiffnesses: expected stiffnesses in [{klo}, {khi}] Nm/rad, got "
            f"{k[0]}..{k[-1]}"
        )
    cells = np.append(d, np.nan)
    dd = np.broadcast_to(cells[None, :], (k.size, cells.size)).ravel()
    kk = np.broadcast_to(k[:, None], (k.size, cells.size)).ravel()
    return dd, kk


_row_params = jax.jit(row_params, static_argnames="spec")


def _params_on_grid(params: dict, fit: DirectionFit, grid: Grid):
    dd, kk = _grid_points(fit, grid)
    x = _jnp_design(dd, kk, fit.spec)
    logits, loc, scale = _row_params({k: jnp.asarray(v) for k, v in params.items()}, x,
                                     spec=fit.spec)
    shape = (grid.n_stiffness, grid.n_depth + 1, fit.spec.n_components)
    w = np.asarray(jnp.exp(logits - jnp.max(logits, axis=-1, keepdims=True)), np.float64)
    w = w / w.sum(axis=-1, keepdims=True)
    return w.reshape(shape), np.asarray(loc).reshape(shape), np.asarray(scale).reshape(shape)


def _check_direction(direction: str) -> None:
    if direction not in DIRECTIONS:
        raise ValueError(f"direction: expected one of {DIRECTIONS}, got {direction!r}")


def to_table(fitted: FittedModel | KDEModel, grid: Grid, direction: str) -> MixtureTable:
    """The sensor table of one direction on ``grid`` for ``jaxpalp.Controller``.

    Args:
        fitted: a :class:`FittedModel` (``fitting.fit_svi`` / ``fit_nuts`` /
            ``fitting.load``) or a :class:`KDEModel` (``models.fit_kde``).
        grid: the controller's grid; any depths within the calibrated range and any
            stiffnesses in the probe's range (for the KDE: calibrated levels only).
        direction: "lateral" or "longitudinal".

    Returns:
        A ``MixtureTable`` of shape (grid.n_stiffness, grid.n_depth + 1, C), the last cell
        "no nodule"; its family is the model's (the KDE route: "normal").
    """
    _check_direction(direction)
    if isinstance(fitted, KDEModel):
        return fitted.fit(direction).table(grid)
    if not isinstance(fitted, FittedModel):
        raise TypeError(f"fitted: expected a FittedModel or KDEModel, got {type(fitted)!r}")
    fit = fitted.fit(direction)
    w, loc, scale = _params_on_grid(fit.point(), fit, grid)
    return MixtureTable(w, loc, scale, family=fit.spec.family)


def predictive_table(
    fitted: FittedModel, grid: Grid, direction: str, n_draws: int = 8
) -> MixtureTable:
    """The posterior-predictive table (module docstring): n_draws x C components per cell.

    Args:
        fitted: a fitted mixture model.
        grid: the controller's grid.
        direction: "lateral" or "longitudinal".
        n_draws: posterior draws to integrate over (>= 1), evenly spaced across chains.
    """
    parts = draw_tables(fitted, grid, direction, n_draws)
    w, loc, scale = (np.concatenate([np.asarray(getattr(t, name)) for t in parts], axis=-1)
                     for name in ("weights", "means", "scales"))
    return MixtureTable(w / len(parts), loc, scale, family=parts[0].family)


def draw_tables(
    fitted: FittedModel, grid: Grid, direction: str, n_draws: int = 8
) -> list[MixtureTable]:
    """One table per posterior draw, ``n_draws`` evenly spaced across chains: what
    :func:`predictive_table` mixes (arguments as its)."""
    _check_direction(direction)
    if not isinstance(fitted, FittedModel):
        raise TypeError(f"fitted: expected a FittedModel, got {type(fitted)!r}")
    if int(n_draws) < 1:
        raise ValueError(f"n_draws: expected an integer >= 1, got {n_draws!r}")
    fit = fitted.fit(direction)
    draws = fit.thinned(int(n_draws))
    s = next(iter(draws.values())).shape[0]
    return [MixtureTable(*_params_on_grid({k: v[i] for k, v in draws.items()}, fit, grid),
                         family=fit.spec.family) for i in range(s)]
