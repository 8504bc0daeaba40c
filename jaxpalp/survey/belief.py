"""The belief over an area: P(nodule) and P(d | nodule) at every candidate centre.

The occupancy-grid idea of robot mapping on the paper's belief: the area is cut into
square cells (``cell_mm``, a few mm); each cell holds the paper's belief
(:class:`jaxpalp.belief.Belief`: P(nodule centred in it) as log-odds and P(d) on the
depth grid), and a sweep updates every cell within its reach by Eq. 3 with the cell's
own likelihood (:func:`jaxpalp.survey.likelihood.cell_log_lik` of its window
observation at the line's offset from it), cells out of reach not at all. The update is
:func:`jaxpalp.belief.update` itself, vmapped over the cells: nothing of Eq. 3 is
written twice. Nodules at least a diameter apart keep the cells independent enough to
factorise; the test oracle is the brute-force joint posterior on a small area.

A found nodule is a cluster of cells (:func:`nodules`): cells whose P(nodule) passes
``report_p`` within ``cluster_mm`` of the cluster's most probable cell (the highest
log-odds, so the ranking survives where P(nodule) rounds to 1), its position the
P-weighted mean of the cluster's cells, its depth and 90 % interval from that cell's
P(d), its P(nodule) that cell's.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .. import belief as core_belief
from ..grid import credible_interval
from .likelihood import OffsetLikelihood, cell_log_lik


class AreaGrid(NamedTuple):
    """The cells of an area (static numpy metadata).

    Attributes:
        area_mm: (x0, x1, y0, y1) of the area (mm).
        cell_mm: cell size (mm).
        cx_mm, cy_mm: (n_cells,) cell centres (mm), row-major over (ny, nx).
        shape: (ny, nx).
    """

    area_mm: tuple[float, float, float, float]
    cell_mm: float
    cx_mm: np.ndarray
    cy_mm: np.ndarray
    shape: tuple[int, int]


def area_grid(area_mm, cell_mm: float = 2.0) -> AreaGrid:
    """Cells of ``cell_mm`` covering the area (x0, x1, y0, y1) (mm), centres on a lattice
    from (x0, y0).

    Raises:
        ValueError: naming the argument, for a non-finite or empty area or cell size <= 0.
    """
    a = tuple(float(v) for v in area_mm)
    if len(a) != 4 or not all(np.isfinite(a)) or a[1] <= a[0] or a[3] <= a[2]:
        raise ValueError(f"area_mm: expected (x0, x1, y0, y1) with x0 < x1, y0 < y1, got "
                         f"{area_mm!r}")
    if not (np.isfinite(cell_mm) and cell_mm > 0):
        raise ValueError(f"cell_mm: expected a cell size > 0 mm, got {cell_mm!r}")
    nx = int(np.floor((a[1] - a[0]) / cell_mm + 1e-9)) + 1
    ny = int(np.floor((a[3] - a[2]) / cell_mm + 1e-9)) + 1
    xs = a[0] + cell_mm * np.arange(nx)
    ys = a[2] + cell_mm * np.arange(ny)
    cx, cy = np.meshgrid(xs, ys)
    return AreaGrid(a, float(cell_mm), cx.ravel(), cy.ravel(), (ny, nx))


def init(grid: AreaGrid, n_depth: int, expected_nodules: float = 2.0, dtype=None
         ) -> core_belief.Belief:
    """The prior: every cell P(nodule) = expected_nodules / n_cells, a flat P(d).

    Returns:
        A batched :class:`jaxpalp.belief.Belief` (leading axis: the cells).

    Raises:
        ValueError: for an expected count that gives no probability in (0, 1).
    """
    n = grid.cx_mm.size
    p = float(expected_nodules) / n
    if not 0.0 < p < 1.0:
        raise ValueError(f"expected_nodules: expected a count in (0, {n}) for {n} cells, got "
                         f"{expected_nodules!r}")
    one = core_belief.init(n_depth, p, dtype)
    return jax.tree.map(lambda a: jnp.broadcast_to(a, (n,) + a.shape), one)


class SweepEvidence(NamedTuple):
    """One sweep's window observations at every cell, and where they count.

    Attributes:
        direction: 0 lateral, 1 longitudinal.
        k_index: index into the likelihood's stiffness levels.
        u_mm: (n_cells,) the line's offset from each cell (mm).
        f_n, delta_mm: (n_cells,) window observations.
        covered: (n_cells,) the sweep's valid profile covers the cell's window.
        weight: the power of the sweep's likelihood (1: an independent sweep; 1 / (1 + n)
            for a line that repeats n earlier ones, whose surface relief it shares;
            ``jaxpalp.survey.session.REPEAT_DISCOUNT``).
    """

    direction: Int[Array, ""]
    k_index: Int[Array, ""]
    u_mm: Float[Array, " c"]
    f_n: Float[Array, " c"]
    delta_mm: Float[Array, " c"]
    covered: Bool[Array, " c"]
    weight: Float[Array, ""] = 1.0


def evidence_log_lik(lik: OffsetLikelihood, ev: SweepEvidence):
    """(log_lik (c, n_d + 1): the depths then no nodule, used (c,)) of one sweep."""
    ll_d, ll_none, reach = cell_log_lik(lik, ev.direction, ev.k_index, ev.u_mm, ev.f_n,
                                        ev.delta_mm)
    ll = jnp.concatenate([ll_d, ll_none[:, None]], axis=1) * ev.weight
    return ll, reach & ev.covered


@jax.jit
def update(belief: core_belief.Belief, lik: OffsetLikelihood, ev: SweepEvidence
           ) -> tuple[core_belief.Belief, Float[Array, ""]]:
    """Eq. 3 at every cell the sweep reaches (jitted).

    Returns:
        (posterior, information): the summed KL(posterior || prior) over the cells (nats,
        Eq. 4 over presence and depth).
    """
    log_lik, used = evidence_log_lik(lik, ev)
    post, info = jax.vmap(core_belief.update)(belief, log_lik)
    keep = used & info.valid
    new = jax.tree.map(lambda a, b: jnp.where(keep.reshape((-1,) + (1,) * (a.ndim - 1)), a, b),
                       post, belief)
    kl = jnp.where(keep, info.kl_nodule + jax.nn.sigmoid(new.logit_nodule) * info.kl_depth, 0.0)
    return new, jnp.sum(kl)


def line_coordinates(grid: AreaGrid, direction: str, offset_mm: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(u, s): each cell's offset from a line (its fixed coordinate minus the cell's) and
    its position along the line's axis (mm)."""
    if direction == "lateral":
        return offset_mm - grid.cx_mm, grid.cy_mm
    return offset_mm - grid.cy_mm, grid.cx_mm


class FoundNodule(NamedTuple):
    """A nodule the belief reports (mm; P(nodule) of its most probable cell)."""

    x_mm: float
    y_mm: float
    depth_mm: float
    depth_interval_90_mm: tuple[float, float]
    p_nodule: float
    logit: float
    cell: int


def depth_interval(p_depth: np.ndarray, depths: np.ndarray, mass: float = 0.9
                   ) -> tuple[float, float]:
    """The central ``mass`` credible interval (mm) of one depth distribution on the grid,
    read as a continuous density between the grid depths
    (:func:`jaxpalp.grid.credible_interval`, the interval every evaluation scores)."""
    lo, hi = credible_interval(np.asarray(p_depth, np.float64)[None], depths, mass)
    return float(lo[0]), float(hi[0])


def nodules(belief: core_belief.Belief, grid: AreaGrid, depths, *, report_p: float = 0.5,
            cluster_mm: float = 12.0) -> list[FoundNodule]:
    """The nodules of a belief, most probable first (see the module docstring)."""
    lo = np.asarray(belief.logit_nodule, np.float64)
    p = 1.0 / (1.0 + np.exp(-lo))
    depths = np.asarray(depths, np.float64)
    taken = np.zeros(lo.size, bool)
    out = []
    for c in np.argsort(-lo):
        if p[c] < report_p:
            break
        if taken[c]:
            continue
        d2 = (grid.cx_mm - grid.cx_mm[c]) ** 2 + (grid.cy_mm - grid.cy_mm[c]) ** 2
        near = d2 <= cluster_mm**2
        members = near & ~taken & (p >= report_p)
        taken |= near
        w = p * members
        pd = np.exp(np.asarray(belief.log_p_depth[c], np.float64))
        out.append(FoundNodule(
            x_mm=float(np.sum(w * grid.cx_mm) / w.sum()),
            y_mm=float(np.sum(w * grid.cy_mm) / w.sum()),
            depth_mm=float(np.sum(pd * depths) / pd.sum()),
            depth_interval_90_mm=depth_interval(pd, depths),
            p_nodule=float(p[c]), logit=float(lo[c]), cell=int(c)))
    return out
