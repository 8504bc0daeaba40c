"""The survey's planner: each next sweep's line (direction, position, extent) and
stiffness by expected information about the map per second of rig time.

For every cell, every direction and stiffness and every offset of the likelihood's grid,
the information a sweep at that offset would give about the cell's state (no nodule, or
a nodule at depth d) is computed at once (:func:`cell_information`), as the chain rule
splits it:

    I(z; N, d) = I(z; N) + P(N) I(z; d | N)

I(z; N) between the background and the cell's predictive given a nodule (both as
Gaussians in z = log(F + eps), the latter moment-matched over P(d), Eq. 2) by
Gauss-Hermite quadrature on each component; I(z; d | N) as the Gaussian channel's
0.5 log(Var_z / E_d[s_d^2]).
(The delta term and the near windows of the likelihood are left out of the planning
score.) A candidate line's information is the sum over the cells its valid profile
covers of their information at their offsets from it (cells and lines lie on one lattice,
so the offsets are grid points: a gather and a cumulative sum); divided by the line's rig
time (:class:`RigTime`: moving from where the probe is, lifting, zero detection and the
sweep's own duration) it ranks every (direction, stiffness, position, extent) at once in
one jitted array program (:func:`plan`). Decided cells (:func:`decided`) give nothing.

The paper's Algorithm 1 is the case of one known region: with one cell, the lateral
sweep through it carries its presence information and the longitudinal ones its depth
information.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.nn import log_sigmoid
from jaxtyping import Array, Bool, Float, Int

from ..belief import Belief
from .belief import AreaGrid
from .likelihood import OffsetLikelihood
from .line import Line

#: Gauss-Hermite nodes and weights (probabilists', normalised) of I(z; N).
GH_NODES = 10
GH_X, GH_W = np.polynomial.hermite_e.hermegauss(GH_NODES)
GH_W = GH_W / GH_W.sum()
#: Valid profile lost at a sweep's start and end (mm): the guards, the block means and the
#: window half-width (lead-in 8 + 6 mm, lead-out 4 + 6 mm).
LEAD_IN_MM = 14.0
LEAD_OUT_MM = 10.0
#: Sweep lengths are whole multiples of this (mm): 0.06 mm is one simulator row at
#: 30 mm/s; 6 mm keeps the set of lengths small.
LENGTH_STEP_MM = 6.0
#: The shortest sweep (mm): the offset model's calibration length. A shorter sweep leaves
#: the ALS baseline too little background to bridge a peak (its prominence drops), so a
#: short segment is swept as a line of this length centred on it.
MIN_LENGTH_MM = 108.0


def sweep_length_mm(observed_mm):
    """The sweep length (mm) whose valid profile covers ``observed_mm`` of its axis: the
    lead-in and lead-out added, rounded up to ``LENGTH_STEP_MM``, at least
    ``MIN_LENGTH_MM`` (numpy or jax arrays)."""
    xp = jnp if isinstance(observed_mm, jax.Array) else np
    raw = LENGTH_STEP_MM * xp.ceil((observed_mm + LEAD_IN_MM + LEAD_OUT_MM) / LENGTH_STEP_MM)
    return xp.maximum(raw, MIN_LENGTH_MM)


class RigTime(NamedTuple):
    """Rig time of one sweep (s): lift, move to its start, zero detection, the sweep.

    Attributes:
        move_speed_mm_s: travel speed between sweeps (mm/s).
        lift_s: lifting off and setting down around a move (s).
        zero_s: the autonomous zero-indentation detection (s).
        speed_mm_s: sweep speed (mm/s), 30 in the paper.
        fixed_s: (2,) approach + indentation + hold of a lateral and a longitudinal sweep
            (s): 0.6 + 4.6 + 1.0 and 0.6 + 0.6 + 1.0 (the simulator's protocols).
    """

    move_speed_mm_s: float = 20.0
    lift_s: float = 1.0
    zero_s: float = 2.0
    speed_mm_s: float = 30.0
    fixed_s: tuple[float, float] = (6.2, 2.2)

    def sweep_s(self, direction: int, length_mm):
        """The sweep itself (s)."""
        return self.fixed_s[direction] + length_mm / self.speed_mm_s

    def total_s(self, direction: int, length_mm, move_mm):
        """Lift, move ``move_mm``, zero detection and the sweep (s)."""
        return self.lift_s + move_mm / self.move_speed_mm_s + self.zero_s + self.sweep_s(
            direction, length_mm)


class Thresholds(NamedTuple):
    """When a cell is decided (Algorithm 1's thresholds, read per cell).

    Attributes:
        p_nodule: P_N^th: a cell above it holds a found nodule.
        p_depth: P_d^th: a found nodule's depth is decided when P(|d - d_est| <=
            ``depth_tolerance_mm``) reaches it.
        depth_tolerance_mm: see ``p_depth``.
        empty_bayes_factor: a cell is decided empty when the evidence has cut its prior
            odds of a nodule by this factor (P_N^th / (1 - P_N^th) = 4 in the paper's one
            region, where the prior is 1/2).
        exclusion_mm: cells this close to a found nodule hold no second one (nodules lie
            at least 25 mm apart).
        ig: IG^th (nats): a line whose expected information is below it is not worth its
            time; when no line reaches it the survey is decided.
    """

    p_nodule: float = 0.8
    p_depth: float = 0.7
    depth_tolerance_mm: float = 0.5
    empty_bayes_factor: float = 10.0
    exclusion_mm: float = 20.0
    ig: float = 0.05


DEFAULT_RIG_TIME = RigTime()
DEFAULT_THRESHOLDS = Thresholds()


class Candidates(NamedTuple):
    """The candidate lines (static numpy): per direction, tip-edge offsets on the cell
    lattice and along-axis segments of the cells a line observes.

    Attributes:
        offset_index: {d: (n_j,) int} lattice index of the line's fixed coordinate
            (offset = area start + cell_mm x index; may be negative or past the area).
        seg_lo, seg_hi: {d: (n_s,) int} first and last observed cell index along the axis.
    """

    offset_index: dict
    seg_lo: dict
    seg_hi: dict


def candidates(grid: AreaGrid, lik_reach_mm, *, segment_mm: float = 30.0,
               segment_step_mm: float = 10.0, lateral_range_mm=(-10.0, 30.0),
               longitudinal_range_mm=(-10.0, 10.0)) -> Candidates:
    """Candidate lines over an area: lateral tip edges from x0 + lateral_range[0] to
    x1 + lateral_range[1], longitudinal from y0 + ... to y1 + ..., every cell; observed
    segments along the axis: the whole area and ``segment_mm`` pieces every
    ``segment_step_mm``."""
    ny, nx = grid.shape
    c = grid.cell_mm
    out = ({}, {}, {})
    for d, n_along, n_across, rng in (("lateral", ny, nx, lateral_range_mm),
                                      ("longitudinal", nx, ny, longitudinal_range_mm)):
        j = np.arange(int(math.floor(rng[0] / c)), n_across + int(math.ceil(rng[1] / c)))
        seg = max(1, int(round(segment_mm / c)))
        step = max(1, int(round(segment_step_mm / c)))
        lo = [0] + list(range(0, max(n_along - seg, 0) + 1, step))
        hi = [n_along - 1] + [min(s + seg, n_along - 1) for s in lo[1:]]
        out[0][d], out[1][d], out[2][d] = j, np.asarray(lo), np.asarray(hi)
    return Candidates(*out)


def line_of(grid: AreaGrid, direction: str, j: int, lo: int, hi: int) -> Line:
    """The :class:`Line` whose valid profile covers cells ``lo`` .. ``hi`` along its axis
    at lattice offset ``j``."""
    x0, _, y0, _ = grid.area_mm
    c = grid.cell_mm
    if direction == "lateral":
        off, a, b = x0 + c * j, y0 + c * lo, y0 + c * hi
    else:
        off, a, b = y0 + c * j, x0 + c * lo, x0 + c * hi
    length = float(sweep_length_mm(np.float64(b - a)))
    extra = length - (b - a + LEAD_IN_MM + LEAD_OUT_MM)
    if direction == "lateral":
        start = a - LEAD_IN_MM - extra / 2
    else:
        start = b + LEAD_IN_MM + extra / 2
    return Line(direction, float(off), float(start), float(length))


def lateral_line(x_tip: float, y0: float, y1: float) -> Line:
    """A lateral line whose valid profile covers y0 .. y1 at tip edge x (mm)."""
    length = float(sweep_length_mm(np.float64(y1 - y0)))
    extra = length - (y1 - y0 + LEAD_IN_MM + LEAD_OUT_MM)
    return Line("lateral", float(x_tip), float(y0 - LEAD_IN_MM - extra / 2), float(length))


class PlanTables(NamedTuple):
    """What :func:`cell_information` needs of the likelihood."""

    bg_mean: Float[Array, "2 n_k"]
    bg_sd: Float[Array, "2 n_k"]
    mean: Float[Array, "2 n_k n_d n_u"]
    second: Float[Array, "2 n_k n_d n_u"]
    log_var: Float[Array, "2 n_k n_d n_u"]
    in_reach: Bool[Array, "2 n_u"]


def plan_tables(lik: OffsetLikelihood) -> PlanTables:
    """Quadrature nodes and moments of the likelihood for the planner."""
    g = lik.offsets_mm
    u_eff = jnp.stack([g, jnp.abs(g)])
    in_reach = (u_eff >= lik.reach_mm[:, :1]) & (u_eff <= lik.reach_mm[:, 1:])
    # longitudinal tables are read at |u|: mirror them onto the signed grid
    idx = jnp.clip(jnp.searchsorted(g, jnp.abs(g)), 0, g.shape[0] - 1)
    mean = jnp.stack([lik.z_mean[0], lik.z_mean[1][..., idx]])
    sd = jnp.stack([lik.z_sd[0], lik.z_sd[1][..., idx]])
    return PlanTables(lik.bg_mean, lik.bg_sd, mean, mean**2 + sd**2,
                      jnp.log(sd**2), in_reach)


def _log_normal(z, mean, var):
    return -0.5 * (z - mean) ** 2 / var - 0.5 * jnp.log(2 * jnp.pi * var)


def cell_information(belief: Belief, tables: PlanTables, active: Bool[Array, " c"]
                     ) -> Float[Array, "2 n_k n_u c"]:
    """Expected information (nats) about each cell's state from one sweep at each
    (direction, stiffness, offset), 0 for inactive cells and offsets out of reach.

    I(z; N) = (1 - p) E_bg[log bg / mix] + p E_g[log g / mix], each expectation by
    Gauss-Hermite quadrature on its own component (``GH_NODES`` nodes).
    """
    pd = jnp.exp(belief.log_p_depth)  # (c, n_d)
    m = jnp.einsum("cd,akdu->akuc", pd, tables.mean)
    s2 = jnp.einsum("cd,akdu->akuc", pd, tables.second) - m**2
    e_log_var = jnp.einsum("cd,akdu->akuc", pd, tables.log_var)
    var = jnp.maximum(s2, jnp.exp(e_log_var))
    i_depth = 0.5 * jnp.maximum(jnp.log(var) - e_log_var, 0.0)
    x = jnp.asarray(GH_X, m.dtype)
    w = jnp.asarray(GH_W, m.dtype)
    lo = belief.logit_nodule[None, None, None, :, None]
    lp, lq = log_sigmoid(lo), log_sigmoid(-lo)
    bm = tables.bg_mean[:, :, None, None, None]
    bv = (tables.bg_sd**2)[:, :, None, None, None]
    mm, vv = m[..., None], var[..., None]

    def kl_term(z, log_own):
        mix = jnp.logaddexp(lq + _log_normal(z, bm, bv), lp + _log_normal(z, mm, vv))
        return jnp.sum(w * (log_own - mix), axis=-1)

    z_bg = bm + jnp.sqrt(bv) * x
    z_g = mm + jnp.sqrt(vv) * x
    i_presence = (jax.nn.sigmoid(-lo[..., 0]) * kl_term(z_bg, _log_normal(z_bg, bm, bv))
                  + jax.nn.sigmoid(lo[..., 0]) * kl_term(z_g, _log_normal(z_g, mm, vv)))
    info = jnp.maximum(i_presence, 0.0) + jax.nn.sigmoid(belief.logit_nodule) * i_depth
    ok = tables.in_reach[:, None, :, None] & active[None, None, None, :]
    return jnp.where(ok, info, 0.0)


class Plan(NamedTuple):
    """The chosen sweep and what it is expected to give.

    Attributes:
        direction: 0 lateral, 1 longitudinal.  k_index: stiffness level.
        j: lattice offset index.  lo, hi: observed cells along the axis.
        information: expected information (nats).  seconds: its rig time (s).
        rate: information per second.
    """

    direction: Int[Array, ""]
    k_index: Int[Array, ""]
    j: Int[Array, ""]
    lo: Int[Array, ""]
    hi: Int[Array, ""]
    information: Float[Array, ""]
    seconds: Float[Array, ""]
    rate: Float[Array, ""]


def _direction_scores(info_akuc, ny, nx, j_idx, lo, hi, u0_index, direction):
    """(k, n_j, n_s) information of every (stiffness, offset, segment) of a direction."""
    n_k, n_u = info_akuc.shape[0], info_akuc.shape[1]
    grid = info_akuc.reshape(n_k, n_u, ny, nx)
    if direction == 0:  # lateral: u = x_line - cx = cell (j - ix)
        across = jnp.arange(nx)
        u_idx = u0_index + j_idx[:, None] - across[None, :]  # (n_j, nx)
        ok = (u_idx >= 0) & (u_idx < n_u)
        g = grid[:, jnp.clip(u_idx, 0, n_u - 1), :, across[None, :]]  # (n_j, nx, k, ny)
        g = jnp.moveaxis(g, 2, 0)  # (k, n_j, nx, ny)
        g = jnp.where(ok[None, :, :, None], g, 0.0)
        line = jnp.sum(g, axis=2)  # (k, n_j, ny)
    else:  # longitudinal: u = y_line - cy
        across = jnp.arange(ny)
        u_idx = u0_index + j_idx[:, None] - across[None, :]  # (n_j, ny)
        ok = (u_idx >= 0) & (u_idx < n_u)
        g = grid[:, jnp.clip(u_idx, 0, n_u - 1), across[None, :], :]  # (k, n_j, ny, nx)
        g = jnp.where(ok[None, :, :, None], g, 0.0)
        line = jnp.sum(g, axis=2)  # (k, n_j, nx)
    cs = jnp.concatenate([jnp.zeros(line.shape[:-1] + (1,), line.dtype),
                          jnp.cumsum(line, axis=-1)], axis=-1)
    return cs[..., hi + 1] - cs[..., lo]


def plan(belief: Belief, tables: PlanTables, active: Bool[Array, " c"], *, grid_shape,
         cell_mm: float, u0_index: int, offset_index, seg_lo, seg_hi, area_origin_mm,
         probe_xy_mm, rig: RigTime, repeats=None) -> Plan:
    """The best next sweep by information per second (jit it with the static metadata:
    ``grid_shape``, ``cell_mm``, ``u0_index``, the candidates and ``rig``).

    ``repeats``: optional ((n_j,), (n_j,)) counts of earlier sweeps along each candidate
    offset of each direction; a repeat's information counts 1 / (1 + n) for n the
    (discounted) count given, as its update
    (:class:`jaxpalp.survey.belief.SweepEvidence` ``weight``)."""
    ny, nx = grid_shape
    info = cell_information(belief, tables, active)  # (2, k, u, c)
    best = []
    x0, y0 = area_origin_mm[0], area_origin_mm[1]
    for d in (0, 1):
        name = ("lateral", "longitudinal")[d]
        j = jnp.asarray(offset_index[name])
        lo = jnp.asarray(seg_lo[name])
        hi = jnp.asarray(seg_hi[name])
        s = _direction_scores(info[d], ny, nx, j, lo, hi, u0_index, d)  # (k, n_j, n_s)
        if repeats is not None:
            s = s / (1.0 + repeats[d])[None, :, None]
        obs_len = cell_mm * (hi - lo).astype(s.dtype)
        length = sweep_length_mm(obs_len)
        extra = length - (obs_len + LEAD_IN_MM + LEAD_OUT_MM)
        off = (x0 if d == 0 else y0) + cell_mm * j.astype(s.dtype)
        if d == 0:
            sx = jnp.broadcast_to(off[:, None], (j.shape[0], lo.shape[0]))
            sy = jnp.broadcast_to(y0 + cell_mm * lo - LEAD_IN_MM - extra / 2, sx.shape)
        else:
            sy = jnp.broadcast_to(off[:, None], (j.shape[0], lo.shape[0]))
            sx = jnp.broadcast_to(x0 + cell_mm * hi + LEAD_IN_MM + extra / 2, sy.shape)
        move = jnp.hypot(sx - probe_xy_mm[0], sy - probe_xy_mm[1])
        secs = rig.total_s(d, length[None, :], move)  # (n_j, n_s)
        rate = s / secs[None]
        flat = jnp.argmax(rate)
        k_i, j_i, s_i = jnp.unravel_index(flat, rate.shape)
        best.append((rate[k_i, j_i, s_i], s[k_i, j_i, s_i], secs[j_i, s_i], k_i, j[j_i],
                     lo[s_i], hi[s_i]))
    pick = best[0][0] < best[1][0]
    sel = [jnp.where(pick, b, a) for a, b in zip(best[0], best[1], strict=True)]
    return Plan(direction=pick.astype(jnp.int32), k_index=sel[3].astype(jnp.int32),
                j=sel[4].astype(jnp.int32), lo=sel[5].astype(jnp.int32),
                hi=sel[6].astype(jnp.int32), information=sel[1], seconds=sel[2], rate=sel[0])


def decided(belief: Belief, grid: AreaGrid, depths, prior_logit: float, th: Thresholds,
            *, depth_phase: bool = False) -> tuple[np.ndarray, list]:
    """(decided (c,) bool, found nodules): empty cells, found nodules whose depth is
    decided, and the cells within ``th.exclusion_mm`` of a found nodule (only a found
    nodule's own cell waits for its depth; with ``depth_phase`` it does not: a depth
    phase measures it, :mod:`jaxpalp.survey.depth`)."""
    from .belief import nodules

    lo = np.asarray(belief.logit_nodule, np.float64)
    dec = lo <= prior_logit - math.log(th.empty_bayes_factor)
    found = nodules(belief, grid, depths, report_p=th.p_nodule, cluster_mm=th.exclusion_mm)
    depths = np.asarray(depths, np.float64)
    for n in found:
        near = (grid.cx_mm - grid.cx_mm[n.cell]) ** 2 + (grid.cy_mm - grid.cy_mm[n.cell]) ** 2 \
            <= th.exclusion_mm**2
        dec |= near
        if depth_phase:
            continue
        pd = np.exp(np.asarray(belief.log_p_depth[n.cell], np.float64))
        ok = pd[np.abs(depths - n.depth_mm) <= th.depth_tolerance_mm + 1e-9].sum() >= th.p_depth
        dec[n.cell] = bool(ok)
    return dec, found
