"""Episodes: Algorithm 1 run to its stop inside ``lax.while_loop`` with a pure sensing
function (vmappable over episodes), and the sensing that samples from sensor tables."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jaxtyping import Array, Int, PRNGKeyArray

from ..sensor import MixtureTable
from .base import Controller
from .kernel import init_state, next_action, observe_rows, should_continue
from .state import LATERAL, Action, ControllerState

BLOCK = 5

#: A sensing function: (key, action) -> (prominence (N), x (mm), y (mm)), or with a fourth
#: value, the peak's width (mm, for a controller with a width model); NaN x / y for
#: coordinates the sweep does not measure.
Sense = Callable[[PRNGKeyArray, Action], tuple[Array, Array, Array]]


def take_sweep(ctrl: Controller, state: ControllerState, key: PRNGKeyArray, sense: Sense):
    """One sweep of an episode (Algorithm 1, lines 3-23) without the record: the key split
    into the next one and the sensing's, the action, the sensing, the update. The loop body
    of :func:`run_episode` and of :func:`jaxpalp.batch.run_episodes`.

    Returns:
        (new state with ``state``'s record, next key, the sweep's record row, its index row).
    """
    k_next, k_sense = jax.random.split(key)
    action = next_action(ctrl, state)
    new, row, row_index = observe_rows(ctrl, state, action, *sense(k_sense, action))
    return new, k_next, row, row_index


def run_episode(
    controller: Controller,
    sense: Sense,
    key: PRNGKeyArray,
    state: ControllerState | None = None,
    *,
    sense_sees_state: bool = False,
) -> ControllerState:
    """Run Algorithm 1 to its stop inside ``lax.while_loop``.

    The loop body is the same ``next_action`` / ``observe`` pair the rig loop calls,
    ``BLOCK`` sweeps per iteration, each taken only while Algorithm 1 goes on (line 24),
    so the result is the sweep-by-sweep loop's, bit for bit; the per-sweep record is
    written once per block (a vmapped loop selects its whole carry at every iteration; the
    record is most of it). The state is a loop carry that XLA updates in place, so there is
    no buffer to donate. Pure, so it jits and vmaps over episodes (keys, and whatever
    ``sense`` closes over, such as the hidden nodule depth).

    Args:
        controller: the controller.
        sense: pure sensing function, (key, action) -> (prominence, x, y).
        key: PRNG key of the episode (split between the controller and the sensing).
        state: start state (default: ``controller.init``).
        sense_sees_state: call ``sense(key, action, state)`` instead, for sensing that
            needs the controller's state (a simulated rig placing a longitudinal sweep
            through the estimated nodule position, say); its ``history`` holds the
            sweeps before the current block.

    Returns:
        The final controller state; ``controller.result(state)`` gives the estimate.
    """
    k_ctrl, k_loop = jax.random.split(key)
    state = init_state(controller, k_ctrl) if state is None else state

    n_rows = state.record.shape[0]

    def body(carry):
        # BLOCK sweeps per iteration, the record written once per block: a vmapped loop
        # selects its whole carry at every iteration, and the record is most of it
        st, k = carry
        record, record_index = st.record, st.record_index

        def sweep(inner, _):
            # one sweep if Algorithm 1 goes on (line 24), else nothing; the record row is
            # handed out (index n_rows, dropped, for no sweep)
            small, k = inner
            st = ControllerState(*small, record, record_index)
            go = should_continue(controller, st)
            see = ((lambda kk, a: sense(kk, a, st)) if sense_sees_state else sense)
            new, k_next, row, row_index = take_sweep(controller, st, k, see)
            inner = jax.tree_util.tree_map(lambda a, b: jnp.where(go, a, b),
                                           (tuple(new[:4]), k_next), inner)
            return inner, (jnp.where(go, st.sweeps, n_rows), row, row_index)

        (small, k), (i, rows, row_index) = jax.lax.scan(sweep, (tuple(st[:4]), k),
                                                        length=BLOCK)
        st = ControllerState(*small, record.at[i].set(rows, mode="drop"),
                             record_index.at[i].set(row_index, mode="drop"))
        return st, k

    def cond(carry):
        return should_continue(controller, carry[0])

    final, _ = jax.lax.while_loop(cond, body, (state, k_loop))
    return final


def table_sense(
    lateral: MixtureTable,
    longitudinal: MixtureTable,
    cell: Int[Array, ""],
    x: float = jnp.nan,
    y: float = jnp.nan,
) -> Sense:
    """A sensing function that samples prominences from sensor tables.

    The prominence-level simulation: F ~ p_K(F | cell) of the action's direction, and the
    given true nodule coordinates (mm) reported when the cell holds a nodule.

    Args:
        lateral, longitudinal: tables to sample from (for example the fitted ones).
        cell: the hidden truth: depth index, or ``n_depth`` for no nodule.
        x, y: the nodule's position (mm) returned with every sweep over a nodule.
    """

    same = (lateral.family == longitudinal.family
            and lateral.weights.shape == longitudinal.weights.shape)

    def sense(key, action):
        lat = action.direction == LATERAL
        if same:  # one draw from the direction's table: the same value, half the work
            k = action.stiffness_index
            w, loc, scale = (jnp.where(lat, a[k, cell], b[k, cell])
                             for a, b in ((lateral.weights, longitudinal.weights),
                                          (lateral.means, longitudinal.means),
                                          (lateral.scales, longitudinal.scales)))
            # MixtureTable.sample's draw on the selected cell (the same keys, the same F)
            k_comp, k_draw = jax.random.split(key)
            c = jax.random.categorical(k_comp, jnp.log(w))
            f = lateral.component_family.sample(k_draw, loc[c], scale[c])
        else:
            f_lat = lateral.sample(key, action.stiffness_index, cell)
            f_long = longitudinal.sample(key, action.stiffness_index, cell)
            f = jnp.where(lat, f_lat, f_long)
        has = cell < lateral.n_depth
        return f, jnp.where(has, x, jnp.nan), jnp.where(has, y, jnp.nan)

    return sense
