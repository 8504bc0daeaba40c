"""Algorithm 1 as pure functions of a controller and a state (jitted by their callers).

Each takes the :class:`jaxpalp.controller.Controller` (a PyTree: its tables are leaves, its
rules static) as its first argument: :func:`init_state` (line 1), :func:`next_action`
(lines 3-9), :func:`observe` (lines 14-23), :func:`should_continue` (line 24),
:func:`result` (line 25) and :func:`step` (observe, then the next action and the stop).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, PRNGKeyArray

from .. import belief as belief_lib
from .. import policy
from .. import site as site_lib
from .. import width as width_lib
from ..belief import Belief
from .likelihood import sweep_log_lik
from .state import (
    _AMBIGUOUS,
    _LOCALISED,
    _R_DEPTH,
    _X,
    _Y,
    LATERAL,
    LONGITUDINAL,
    Action,
    ControllerState,
    Result,
)


def init_state(ctrl, key: PRNGKeyArray) -> ControllerState:
    dtype = ctrl.lateral.means.dtype
    b = belief_lib.init(ctrl.grid.n_depth, ctrl.p_nodule, dtype,
                        None if ctrl.site is None else ctrl.site.log_prior)
    if ctrl.width is not None:
        s, lam = width_lib.init_stats(ctrl.width, ctrl.grid.n_depth + 1, ctrl.site.n_site,
                                      dtype)
        b = b._replace(width_sum=s, width_precision=lam)
    h = ctrl.max_sweeps
    return ControllerState(
        belief=b,
        scalars=jnp.asarray([jnp.inf, 0.0, 0.0], dtype),
        # a fifth column (sweeps the ambiguity waiver has taken) only where it is used
        counts=jnp.zeros((5 if ctrl.ambiguous_sweeps else 4,), jnp.int32),
        key=key,
        record=jnp.zeros((h, _R_DEPTH + ctrl.grid.n_depth), dtype),
        record_index=jnp.tile(jnp.asarray([-1, -1, 0], jnp.int32), (h, 1)),
    )


def longitudinal_index(ctrl, state: ControllerState) -> Array:
    """The stiffness index of the next longitudinal sweep by the controller's rule
    (Algorithm 1, line 7)."""
    if ctrl.rule == "min_variance":
        return policy.min_variance_from_cells(state.belief, *ctrl.moments)
    if ctrl.rule == "eig":
        return policy.max_information_gain(state.belief, ctrl.eig)
    if ctrl.rule == "fixed":
        return policy.fixed(ctrl.fixed_index)
    return policy.random(jax.random.fold_in(state.key, state.sweeps), ctrl.grid.n_stiffness)


def _lateral_index(ctrl, state: ControllerState) -> Array:
    if ctrl.lateral_rule == "info":
        return policy.max_presence_information(state.belief, ctrl.lateral_quad)
    return jnp.asarray(ctrl.grid.k_detect_index, jnp.int32)


def next_action(ctrl, state: ControllerState) -> Action:
    lateral = belief_lib.p_nodule(state.belief) < ctrl.thresholds.p_nodule
    if ctrl.lateral_rule == "info":
        # one rule's score per decision on the rig (under vmap both run, as a select)
        k = jax.lax.cond(lateral,
                         lambda: _lateral_index(ctrl, state).astype(jnp.int32),
                         lambda: longitudinal_index(ctrl, state).astype(jnp.int32))
    else:
        k = jnp.where(lateral, _lateral_index(ctrl, state), longitudinal_index(ctrl, state))
    direction = jnp.where(lateral, LATERAL, LONGITUDINAL)
    return Action(direction.astype(jnp.int32), k.astype(jnp.int32))


def _sweep_log_lik(ctrl, f, direction, k) -> Array:
    """log p_K(F | cell) of the sweep's direction (both tables when their families differ)."""
    if ctrl.lik is not None:
        return sweep_log_lik(ctrl.lik, ctrl.lateral.family, f, direction, k)
    return jnp.where(direction == LATERAL, ctrl.lateral.log_prob_at(f, k),
                     ctrl.longitudinal.log_prob_at(f, k))


def observe_rows(ctrl, state: ControllerState, action: Action, prominence, x, y,
                 width=jnp.nan):
    """Algorithm 1, lines 14-23, without the record: (new state with the old record, the
    sweep's record row, its index row). ``width``: the sweep's peak width (mm), used by a
    controller with a width model on longitudinal sweeps (NaN: not measured)."""
    dtype = state.belief.log_p_depth.dtype
    f = jnp.asarray(prominence, dtype)
    k = action.stiffness_index
    lateral = action.direction == LATERAL
    # Eq. 3 on the joint (cell, site effect): a lateral sweep's likelihood does not depend
    # on the longitudinal line's site effect (constant over the nodes, which it leaves as
    # they were); without a site model there is one node and this is Eq. 3 as printed.
    if ctrl.site is None:
        log_lik = _sweep_log_lik(ctrl, f, action.direction, k)[:, None]
    else:
        log_lik = jnp.where(lateral, _sweep_log_lik(ctrl, f, LATERAL, k)[:, None],
                            site_lib.log_lik(ctrl.site, f, k))
    if ctrl.width is not None:  # the peak width, with F, on the joint grid (jaxpalp.width)
        b = state.belief
        w = jnp.asarray(width, dtype)
        has_w = (~lateral) & jnp.isfinite(w) & (w > 0)
        lp_w, resid = width_lib.log_lik(ctrl.width, b.width_sum, b.width_precision,
                                        jnp.where(has_w, w, 1.0), k, ctrl.site.nodes)
        lp_w = width_lib.no_nodule_row(lp_w, b.log_p_depth, b.log_p_site)
        log_lik = log_lik + jnp.where(has_w, lp_w, 0.0)
    if ctrl.site is None:  # one site node: update_site would return it unchanged
        post, info = belief_lib.update(state.belief, log_lik[:, 0])
    else:
        post, info = belief_lib.update_site(state.belief, log_lik)
    if ctrl.width is not None:
        s, lam = width_lib.update_stats(ctrl.width, b.width_sum, b.width_precision,
                                        resid, k, has_w & info.valid)
        post = post._replace(width_sum=s, width_precision=lam)
    ig = jnp.where(lateral, info.kl_nodule, info.kl_depth)
    # lines 20-21: position from this sweep when the posterior P(N|F) exceeds P_N^th
    confident = info.valid & (belief_lib.p_nodule(post) > ctrl.thresholds.p_nodule)
    x = jnp.asarray(x, dtype)
    if ctrl.x_offset is not None:  # the longitudinal peak's offset, under the posterior P(d)
        shift = jnp.sum(jnp.exp(post.log_p_depth) * ctrl.x_offset[k])
        x = jnp.where(lateral, x, x - shift)
    xy_new = jnp.stack([x, jnp.asarray(y, dtype)])
    take = confident & jnp.isfinite(xy_new)
    xy = jnp.where(take, xy_new, state.scalars[_X:_Y + 1])
    row = jnp.concatenate([
        jnp.stack([post.logit_nodule, jnp.where(jnp.isfinite(f), f, 0.0), ig]).astype(dtype),
        post.log_p_depth,
    ])
    row_index = jnp.stack([action.direction, k, info.valid]).astype(jnp.int32)
    ig_kept = jnp.where(info.valid, ig, state.info_gain)
    added = [jnp.stack([1, (~info.valid).astype(jnp.int32)]), take.astype(jnp.int32)]
    if ctrl.ambiguous_sweeps:  # a sweep after which the IG criterion alone would stop
        waived = (ig_kept <= ctrl.thresholds.info_gain) & _ambiguous(ctrl, post)
        added.append(waived.astype(jnp.int32)[None])
    counts = state.counts + jnp.concatenate(added).astype(jnp.int32)
    counts = counts.at[_LOCALISED].set(jnp.minimum(counts[_LOCALISED], 1))
    new = ControllerState(
        belief=post,
        scalars=jnp.concatenate([ig_kept[None], xy]).astype(dtype),
        counts=counts,
        key=state.key,
        record=state.record,
        record_index=state.record_index,
    )
    return new, row, row_index


def observe(ctrl, state: ControllerState, action: Action, prominence, x, y,
            width=jnp.nan) -> ControllerState:
    new, row, row_index = observe_rows(ctrl, state, action, prominence, x, y, width)
    i = state.sweeps
    return new._replace(record=state.record.at[i].set(row, mode="drop"),
                        record_index=state.record_index.at[i].set(row_index, mode="drop"))


def _ambiguous(ctrl, b: Belief) -> Array:
    """Whether P(N) is in (1 - P_N^th, P_N^th): neither detected nor ruled out."""
    p_n = belief_lib.p_nodule(b)
    return (p_n > 1.0 - ctrl.thresholds.p_nodule) & (p_n < ctrl.thresholds.p_nodule)


def should_continue(ctrl, state: ControllerState) -> Array:
    th = ctrl.thresholds
    p_n = belief_lib.p_nodule(state.belief)
    max_pd = jnp.max(jnp.exp(state.belief.log_p_depth))
    informative = state.info_gain > th.info_gain
    if ctrl.ambiguous_sweeps:  # up to A sweeps past the IG criterion while P(N) is ambiguous
        informative = informative | (_ambiguous(ctrl, state.belief)
                                     & (state.counts[_AMBIGUOUS] <= ctrl.ambiguous_sweeps))
    go_on = (p_n > 1.0 - th.p_nodule) & (max_pd < th.p_depth) & informative
    return ((state.sweeps == 0) | go_on) & (state.sweeps < ctrl.max_sweeps)


def result(ctrl, state: ControllerState) -> Result:
    p_n, p_d = belief_lib.probabilities(state.belief)
    depths = jnp.asarray(ctrl.grid.depths, p_d.dtype)
    return Result(
        p_nodule=p_n,
        p_depth=p_d,
        depth_estimate=belief_lib.depth_estimate(state.belief, depths),
        x=jnp.where(state.localised[0], state.x, jnp.nan),
        y=jnp.where(state.localised[1], state.y, jnp.nan),
        sweeps=state.sweeps,
    )


def step(ctrl, state, action, prominence, x, y, width=jnp.nan):
    new = observe(ctrl, state, action, prominence, x, y, width)
    return new, next_action(ctrl, new), should_continue(ctrl, new)
