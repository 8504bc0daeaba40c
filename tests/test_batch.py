"""Refilled lanes (jaxpalp.batch): every episode's final state is jax.vmap(run_episode)'s,
bit for bit where the lanes and the episodes are batches of one size class of XLA's CPU
code (its code for small reductions, and so their last bits, changes with the batch size,
at 16 and at 64 rows: vmap(run_episode)'s own results included); to the last bits across
classes. Bad inputs name the argument."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxpalp import Controller, run_episode, run_episodes, table_episodes, table_sense
from jaxpalp import site as S


def _leaves(states):
    """Every leaf, PRNG keys as their data, as numpy."""
    return [np.asarray(jax.random.key_data(a) if jax.dtypes.issubdtype(a.dtype,
                                                                       jax.dtypes.prng_key)
                       else a) for a in jax.tree_util.tree_leaves(states)]


def _assert_same(a, b):
    la, lb = _leaves(a), _leaves(b)
    assert len(la) == len(lb)
    for x, y in zip(la, lb, strict=True):
        assert x.shape == y.shape and x.dtype == y.dtype
        np.testing.assert_array_equal(x, y)  # NaN == NaN here; bit for bit otherwise


def _rejecting(ctrl):
    """Table sensing, every sweep's prominence replaced by NaN (rejected) with P = 0.15."""

    def sense(key, action, p):
        cell, x, y = p
        k_sense, k_reject = jax.random.split(key)
        f, xo, yo = table_sense(ctrl.lateral, ctrl.longitudinal, cell, x, y)(k_sense, action)
        return jnp.where(jax.random.uniform(k_reject) < 0.15, jnp.nan, f), xo, yo

    return sense


@pytest.fixture(scope="module")
def episodes(ctrl):
    rng = np.random.default_rng(17)
    n = 37  # not a multiple of the lanes
    keys = jax.random.split(jax.random.key(int(rng.integers(2**31))), n)
    cells = jnp.asarray(rng.integers(0, ctrl.grid.n_depth + 1, n), jnp.int32)
    xy = jnp.asarray(rng.uniform(-10, 10, (n, 2)), jnp.float32)
    return keys, cells, xy


def _controllers(ctrl):
    g, lat, lon = ctrl.grid, ctrl.lateral, ctrl.longitudinal
    rng = np.random.default_rng(3)
    site = S.site_effect(lon, rng.uniform(0.03, 0.1, g.n_depth + 1),
                         rng.uniform(0.01, 0.03, (g.n_stiffness, g.n_depth + 1)), n_site=9)
    return {"min_variance": ctrl,
            "eig": Controller(g, lat, lon, rule="eig", max_sweeps=12),
            "site": Controller(g, lat, lon, site=site, max_sweeps=12)}


@pytest.mark.parametrize("name", ["min_variance", "eig", "site"])
def test_refilled_lanes_give_run_episodes_states_bit_for_bit(ctrl, episodes, name):
    c = _controllers(ctrl)[name]
    keys, cells, xy = episodes
    sense = _rejecting(c)
    ref = jax.jit(jax.vmap(lambda k, p: run_episode(c, lambda kk, a: sense(kk, a, p), k)))(
        keys, (cells, xy[:, 0], xy[:, 1]))
    assert int(jnp.sum(ref.n_rejected)) > 0  # the rejections are exercised
    assert int(jnp.max(ref.sweeps)) > int(jnp.min(ref.sweeps))  # so are the refills
    run = jax.jit(lambda k, p: run_episodes(c, sense, k, p, lanes=16))
    _assert_same(run(keys, (cells, xy[:, 0], xy[:, 1])), ref)


def test_table_episodes_is_readmes_batched_example(ctrl, episodes):
    keys, cells, _ = episodes
    lat, lon = ctrl.lateral, ctrl.longitudinal
    ref = jax.jit(jax.vmap(lambda k, c: run_episode(ctrl, table_sense(lat, lon, c), k)))(
        keys, cells)
    _assert_same(table_episodes(ctrl, lat, lon, cells, keys, lanes=24), ref)
    # one lane, the episodes one after another: another batch-size class of XLA's code,
    # the same sweeps to the last bits
    out = table_episodes(ctrl, lat, lon, cells, keys, lanes=1)
    np.testing.assert_array_equal(np.asarray(out.counts), np.asarray(ref.counts))
    np.testing.assert_array_equal(np.asarray(out.record_index), np.asarray(ref.record_index))
    np.testing.assert_allclose(np.asarray(out.record), np.asarray(ref.record), rtol=1e-5,
                               atol=1e-5)


def test_bad_inputs_name_the_argument(ctrl, episodes):
    keys, cells, xy = episodes
    lat, lon = ctrl.lateral, ctrl.longitudinal

    def sense(k, a, p):
        return table_sense(lat, lon, p)(k, a)

    with pytest.raises(ValueError, match="params"):
        run_episodes(ctrl, sense, keys, cells[:-1])
    with pytest.raises(ValueError, match="lanes"):
        run_episodes(ctrl, sense, keys, cells, lanes=0)
    with pytest.raises(ValueError, match="keys"):
        run_episodes(ctrl, sense, keys.reshape(1, -1), cells)
    with pytest.raises(ValueError, match="keys"):
        run_episodes(ctrl, sense, keys[:0], cells[:0])
    with pytest.raises(ValueError, match="cells"):
        table_episodes(ctrl, lat, lon, cells[:3], keys)
    with pytest.raises(ValueError, match="xy"):
        table_episodes(ctrl, lat, lon, cells, keys, xy=xy[:, :1])
    with pytest.raises(ValueError, match="lanes"):
        table_episodes(ctrl, lat, lon, cells, keys, lanes=2.5)


def test_a_controllers_own_programs_give_the_shared_programs_results(ctrl):
    """step / observe / next_action through the instance's own compiled programs (tables
    closed over) against the shared programs that take the controller as an argument."""
    from jaxpalp.controller import compiled as C

    c = Controller(ctrl.grid, ctrl.lateral, ctrl.longitudinal)  # a fresh instance
    rng = np.random.default_rng(8)
    fs = rng.uniform(0.05, 0.6, 20).astype(np.float32)
    fs[[3, 11]] = np.nan  # rejected sweeps too
    s = c.init(jax.random.key(2))
    a = c.next_action(s)
    s_ref, a_ref = s, a
    for i, f in enumerate(fs):
        xy = (float(i), -1.0) if i % 2 else (None, None)
        s, a, go = c.step(s, a, f, *xy, donate=bool(i % 3))
        s_ref, a_ref, go_ref = C.step_jit(c, s_ref, a_ref, f, *(jnp.nan if v is None else v
                                                                  for v in xy))
        _assert_same((s, a, go), (s_ref, a_ref, go_ref))
        # observe and next_action: the shared programs' results before and after the
        # instance takes its own programs (C.OWN_AFTER calls)
        o = c.observe(s, a, f, *xy)
        _assert_same(o, C.observe_jit(c, s, a, f, *(jnp.nan if v is None else v for v in xy)))
        _assert_same(c.next_action(o), C.next_action_jit(c, o))
    assert {"step", "donating_step", "observe", "next_action"} <= set(c._programs)
    # a controller whose leaves are tracers takes the shared programs
    _assert_same(jax.jit(lambda cc, st: cc.next_action(st))(c, s), c.next_action(s))


def test_evaluation_on_refilled_lanes_gives_the_vmapped_outcomes(ctrl):
    """fitting.policy_study's prominence level (refilled lanes) against run_batched's vmapped
    episodes of the same configuration, keys and held-out campaign (NaN trials rejected)."""
    from fitting import policy_study as E
    from jaxpalp.studies.episodes import campaign_episode, run_batched

    rng = np.random.default_rng(11)
    prominence = rng.uniform(0.02, 0.6, (2, ctrl.grid.n_stiffness, 5, 6)).astype(np.float32)
    prominence[rng.uniform(size=prominence.shape) < 0.1] = np.nan
    cfg = E.EvalConfig(episodes_per_case=6)
    key = jax.random.key(5)
    tables = {"lateral": ctrl.lateral, "longitudinal": ctrl.longitudinal}
    c, out = E.run_configuration(ctrl.grid, tables, "min_variance", prominence, cfg, key)
    look = jnp.asarray(E.condition_lookup(ctrl.grid, E.CASE_DEPTHS_MM))
    cells = E.protocol_cells(ctrl.grid, E.CASE_DEPTHS_MM, cfg.episodes_per_case)
    ref, _ = run_batched(c, cells, key, chunk=E._chunk(c),
                         episode=(campaign_episode, (jnp.asarray(prominence), look)))
    assert int(ref.n_rejected.sum()) > 0
    for a, b in zip(out, ref, strict=True):
        np.testing.assert_array_equal(a, b)
