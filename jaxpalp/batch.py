"""Many episodes of Algorithm 1 on a fixed number of lanes, each lane refilled as its
episode stops.

``jax.vmap(run_episode)`` runs every episode of a batch for as many loop iterations as
its longest one (a vmapped ``lax.while_loop`` runs while any lane goes on): with the
paper's thresholds the median episode stops after 8 sweeps and the longest at the 30-sweep
cap, so most lanes idle most of the time. :func:`run_episodes` instead keeps ``lanes``
episodes in flight: one sweep of every busy lane per iteration of one
``lax.while_loop``; a lane whose episode stops (Algorithm 1, line 24) writes it out at
the episode's index and starts the next unstarted episode; the loop ends when every
episode is done. Each episode's sweep-by-sweep arithmetic and keys are
:func:`jaxpalp.controller.run_episode`'s (the same ``init_state``, sweep
(:func:`jaxpalp.controller.take_sweep`) and ``should_continue``), so every final state equals
``run_episode``'s bit for bit (see :func:`run_episodes` on XLA's batch sizes); only the
schedule differs.

The per-sweep record rows go straight to the output (one row per busy lane per sweep);
the lanes carry only the small part of the state (belief, scalars, counts, key).

:func:`table_episodes` is the common case, sensing from sensor tables over hidden cells
(:func:`jaxpalp.controller.table_sense`), jitted once per configuration.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jaxtyping import Array, Int, PRNGKeyArray

from .controller import Action, Controller, ControllerState, table_sense, take_sweep
from .controller.kernel import init_state, should_continue
from .sensor import MixtureTable

#: Lanes of :func:`run_episodes` when not given: ``min(n_episodes, DEFAULT_LANES)``.
#: Measured on a 2-core CPU (benchmarks/bench_episodes.py, shipped model, 4,096 episodes
#: over the 32 cells, min-variance): see docs/results.md.
DEFAULT_LANES = 256

#: A per-episode sensing function: (key, action, params of the episode) -> (prominence
#: (N), x (mm), y (mm)).
EpisodeSense = Callable[[PRNGKeyArray, Action, object], tuple[Array, Array, Array]]


def _n_keys(keys) -> int:
    shape = jnp.shape(keys)
    if jax.dtypes.issubdtype(jnp.asarray(keys).dtype, jax.dtypes.prng_key):
        if len(shape) != 1:
            raise ValueError(f"keys: expected a (n_episodes,) array of PRNG keys, got shape "
                             f"{tuple(shape)}")
    elif len(shape) != 2:
        raise ValueError(f"keys: expected a (n_episodes,) array of PRNG keys (or raw "
                         f"(n_episodes, 2) uint32 keys), got shape {tuple(shape)}")
    return int(shape[0])


def _lanes(lanes, n: int) -> int:
    """The lane count: ``lanes``, default ``min(n, DEFAULT_LANES)``; checked."""
    if lanes is None:
        return min(n, DEFAULT_LANES)
    if isinstance(lanes, bool) or int(lanes) != lanes or lanes < 1:
        raise ValueError(f"lanes: expected an int >= 1, got {lanes!r}")
    return int(lanes)


def run_episodes(
    controller: Controller,
    sense: EpisodeSense,
    keys: PRNGKeyArray,
    params=None,
    *,
    lanes: int | None = None,
) -> ControllerState:
    """Run one episode of Algorithm 1 per key on ``lanes`` refilled lanes.

    Episode i is ``run_episode(controller, lambda k, a: sense(k, a, p_i), keys[i])`` with
    ``p_i = tree_map(lambda a: a[i], params)``; the lanes only change when each episode
    runs. Bit for bit, as far as XLA computes an operation the same at both batch sizes:
    its CPU code for some small reductions changes with the number of rows (measured: at
    16 and at 64), so that ``jax.vmap(run_episode)`` itself gives an episode other last
    bits in a batch of 8 than in one of 64; ``lanes`` and the vmapped batch on the same
    side of those sizes give the same bits (tests/test_batch.py, the benchmark's 256 lanes
    against 4,096 episodes). Pure, one ``lax.while_loop``; jit it (or call
    :func:`table_episodes`) for speed.

    Args:
        controller: the controller.
        sense: pure sensing function, (key, action, p) -> (prominence, x, y), ``p`` the
            episode's slice of ``params``.
        keys: (n_episodes,) PRNG keys, one per episode (split between the controller and
            the sensing exactly as :func:`jaxpalp.controller.run_episode` does).
        params: a PyTree whose leaves have a leading axis of n_episodes (the hidden cell,
            the nodule's (x, y) ...), or None (``p`` is then None).
        lanes: episodes in flight; default ``min(n_episodes, DEFAULT_LANES)``. Fewer
            lanes do less idle work at the tail, more lanes amortise each iteration's
            fixed cost; a GPU wants many more than a CPU.

    Returns:
        The final controller states, leading axis n_episodes, in the order of ``keys``.

    Raises:
        ValueError: naming the argument, for ``keys`` that are not a 1-D batch of keys,
            ``params`` leaves whose leading axis is not n_episodes, ``lanes`` < 1.
    """
    n = _n_keys(keys)
    for leaf in jax.tree_util.tree_leaves(params):
        shape = jnp.shape(leaf)
        if not shape or shape[0] != n:
            raise ValueError(f"params: expected leaves with a leading axis of {n} (one per "
                             f"key), got a leaf of shape {tuple(shape)}")
    if n == 0:
        raise ValueError("keys: expected at least one episode, got 0 keys")
    lanes = _lanes(lanes, n)

    def start(key):
        # run_episode's split: the controller's key and the loop's
        k_ctrl, k_loop = jax.random.split(key)
        return tuple(init_state(controller, k_ctrl)[:4]), k_loop

    # the output starts as every episode's initial state: the record rows an episode does
    # not reach keep their initial values, as in run_episode
    out = jax.vmap(lambda k: init_state(controller, jax.random.split(k)[0]))(keys)

    def at(tree, i):
        return jax.tree_util.tree_map(lambda a: a[i], tree)

    def sweep(small, k, i):
        # one sweep of one lane's episode i (Algorithm 1, lines 3-23)
        st = ControllerState(*small, None, None)
        p = at(params, i)
        new, k_next, row, row_index = take_sweep(controller, st, k,
                                                 lambda kk, a: sense(kk, a, p))
        return tuple(new[:4]), k_next, row, row_index, should_continue(controller, new)

    def refill(done, episode, next_episode, small, k):
        # lanes whose episode stopped take the next unstarted ones, in lane order
        rank = jnp.cumsum(done) - 1
        take = jnp.where(done, next_episode + rank, episode)
        fresh = jnp.where(done, take, n) < n
        episode = jnp.where(done, jnp.where(take < n, take, n), episode)
        small_new, k_new = jax.vmap(start)(keys[jnp.minimum(take, n - 1)])
        small, k = jax.tree_util.tree_map(
            lambda a, b: jnp.where(fresh.reshape(fresh.shape + (1,) * (a.ndim - 1)), a, b),
            (small_new, k_new), (small, k))
        return episode, next_episode + jnp.sum(done), small, k

    def body(carry):
        out, episode, next_episode, small, k = carry
        busy = episode < n
        j = small[2][:, 0]  # the sweep's row: the sweeps taken before it
        small, k, rows, row_index, go = jax.vmap(sweep)(small, k, jnp.minimum(episode, n - 1))
        # the sweep's record row at (episode, sweep index); idle lanes write nowhere
        i_out = jnp.where(busy, episode, n)
        record = out.record.at[i_out, j].set(rows, mode="drop")
        record_index = out.record_index.at[i_out, j].set(row_index, mode="drop")
        # a stopped episode's state at its index
        done = busy & ~go
        i_done = jnp.where(done, episode, n)
        small_out = jax.tree_util.tree_map(lambda o, s: o.at[i_done].set(s, mode="drop"),
                                           tuple(out[:4]), small)
        out = ControllerState(*small_out, record, record_index)
        episode, next_episode, small, k = refill(done, episode, next_episode, small, k)
        return out, episode, next_episode, small, k

    def cond(carry):
        return jnp.any(carry[1] < n)

    idle = jnp.full((lanes,), n, jnp.int32)
    small0, k0 = jax.vmap(start)(keys[jnp.zeros((lanes,), jnp.int32)])
    episode, next_episode, small0, k0 = refill(
        jnp.ones((lanes,), bool), idle, jnp.int32(0), small0, k0)
    out, *_ = jax.lax.while_loop(cond, body, (out, episode, next_episode, small0, k0))
    return out


def _table_episodes(controller, lateral, longitudinal, cells, xy, keys, lanes):
    def sense(key, action, p):
        cell, x, y = p
        return table_sense(lateral, longitudinal, cell, x, y)(key, action)

    return run_episodes(controller, sense, keys, (cells, xy[:, 0], xy[:, 1]), lanes=lanes)


_table_episodes_jit = jax.jit(_table_episodes, static_argnames=("lanes",))


def table_episodes(
    controller: Controller,
    lateral: MixtureTable,
    longitudinal: MixtureTable,
    cells: Int[Array, " n_episodes"],
    keys: PRNGKeyArray,
    xy=None,
    *,
    lanes: int | None = None,
) -> ControllerState:
    """Episodes sensing from sensor tables (:func:`jaxpalp.controller.table_sense`) over
    hidden cells, on refilled lanes (:func:`run_episodes`), jitted once per configuration.

    Episode i is ``run_episode(controller, table_sense(lateral, longitudinal, cells[i],
    *xy[i]), keys[i])``, bit for bit: README's batched example
    ``jax.vmap(lambda k, c: run_episode(ctrl, table_sense(lat, lon, c), k))(keys, cells)``
    in one call, without the idle lanes.

    Args:
        controller: the controller.
        lateral, longitudinal: the tables the sweeps sample (the "truth").
        cells: (n_episodes,) hidden truths: depth index, or ``n_depth`` for no nodule.
        keys: (n_episodes,) PRNG keys.
        xy: (n_episodes, 2) nodule positions (mm) reported over a nodule; None: NaN.
        lanes: as for :func:`run_episodes`.

    Raises:
        ValueError: naming the argument, for ``cells`` or ``xy`` whose shapes do not
            match ``keys``, and as :func:`run_episodes`.
    """
    n = _n_keys(keys)
    cells = jnp.asarray(cells, jnp.int32)
    if cells.shape != (n,):
        raise ValueError(f"cells: expected shape ({n},) (one per key), got "
                         f"{tuple(cells.shape)}")
    dtype = lateral.means.dtype
    xy = jnp.full((n, 2), jnp.nan, dtype) if xy is None else jnp.asarray(xy, dtype)
    if xy.shape != (n, 2):
        raise ValueError(f"xy: expected shape ({n}, 2) (one per key), got {tuple(xy.shape)}")
    return _table_episodes_jit(controller, lateral, longitudinal, cells, xy, keys,
                               lanes=_lanes(lanes, max(n, 1)))
