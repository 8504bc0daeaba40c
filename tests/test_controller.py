"""Algorithm 1: the controller against a numpy step-through on scripted sweeps."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from reference import bayes_update_odds, predictive_variance, table_log_prob

from jaxpalp import Controller, Grid, MixtureTable, Thresholds, run_episode, table_sense
from jaxpalp.controller.compiled import next_action_jit, observe_jit
from jaxpalp.io import load_synthetic_tables


@pytest.fixture(scope="module")
def setup():
    grid, tables, _ = load_synthetic_tables()
    return grid, tables["lateral"], tables["longitudinal"]


def numpy_algorithm1(grid, lat, lon, prominences, th=Thresholds(), xy=(12.0, 34.0)):
    """Algorithm 1 in float64 numpy, fed a scripted prominence per sweep."""
    logit, p_d = 0.0, np.full(grid.n_depth, 1 / grid.n_depth)
    ig, x, y, actions = np.inf, np.nan, np.nan, []
    for sweep, f in enumerate(prominences):
        p_n = 1 / (1 + np.exp(-logit))
        if sweep > 0 and not (
            p_n > 1 - th.p_nodule and p_d.max() < th.p_depth and ig > th.info_gain
        ):
            break
        if p_n < th.p_nodule:  # lines 3-4
            direction, k, table = 0, grid.k_detect_index, lat
        else:  # lines 6-9
            direction, table = 1, lon
            k = int(np.argmin(predictive_variance(p_d, lon)))
        actions.append((direction, k))
        lik = np.exp(table_log_prob(table, f)[k])
        logit_post, p_d_post, kl_n, kl_d = bayes_update_odds(logit, p_d, lik)  # lines 14-19
        ig = kl_n if direction == 0 else kl_d
        if 1 / (1 + np.exp(-logit_post)) > th.p_nodule:  # lines 20-21, as the text says
            x, y = xy
        logit, p_d = logit_post, p_d_post  # line 23
    return actions, 1 / (1 + np.exp(-logit)), p_d, x, y


SCRIPTS = {
    "shallow": [1.1, 0.39, 0.40, 0.38, 0.37, 0.39, 0.40, 0.38],
    "deep": [0.9, 0.05, 0.07, 0.08, 0.085, 0.08, 0.082, 0.079, 0.08],
    "mid": [0.8, 0.2, 0.22, 0.19, 0.21, 0.2, 0.2, 0.21, 0.2, 0.2],
    "none": [0.1, 0.1, 0.1],
    "unsure": [0.45, 0.5, 0.3, 0.2, 0.15, 0.1],
}


@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_decisions_match_numpy_step_through(setup, name):
    grid, lat, lon = setup
    script = SCRIPTS[name]
    ref_actions, ref_pn, ref_pd, ref_x, ref_y = numpy_algorithm1(grid, lat, lon, script)
    ctrl = Controller(grid, lat, lon)
    state = ctrl.init()
    actions = []
    for f in script:
        if not bool(ctrl.should_continue(state)):
            break
        a = ctrl.next_action(state)
        actions.append((int(a.direction), int(a.stiffness_index)))
        state = ctrl.observe(state, a, f, x=12.0, y=34.0)
    assert actions == ref_actions
    r = ctrl.result(state)
    assert float(r.p_nodule) == pytest.approx(ref_pn, rel=1e-4, abs=1e-6)
    np.testing.assert_allclose(np.asarray(r.p_depth), ref_pd, rtol=2e-3, atol=1e-6)
    assert float(r.depth_estimate) == pytest.approx(float(np.sum(ref_pd * grid.depths)), rel=1e-4)
    assert int(r.sweeps) == len(ref_actions)
    np.testing.assert_equal([float(r.x), float(r.y)], [ref_x, ref_y])


def test_history_records_every_sweep(setup):
    grid, lat, lon = setup
    ctrl = Controller(grid, lat, lon, max_sweeps=12)
    state = ctrl.init()
    for f in SCRIPTS["mid"][:4]:
        state = ctrl.observe(state, ctrl.next_action(state), f)
    h = state.history
    assert list(np.asarray(h.direction[:5])) == [0, 1, 1, 1, -1]
    np.testing.assert_allclose(np.asarray(h.prominence[:4]), SCRIPTS["mid"][:4], rtol=1e-6)
    assert bool(jnp.all(h.valid[:4])) and not bool(h.valid[4])
    np.testing.assert_allclose(np.asarray(h.log_p_depth[3]), np.asarray(state.belief.log_p_depth))
    assert float(h.info_gain[0]) > 0.5  # the first lateral sweep is decisive


def test_rejected_observation_keeps_belief_and_counts(setup):
    grid, lat, lon = setup
    ctrl = Controller(grid, lat, lon)
    s0 = ctrl.init()
    a = ctrl.next_action(s0)
    s1 = ctrl.observe(s0, a, float("nan"), x=1.0, y=2.0)
    assert int(s1.n_rejected) == 1 and int(s1.sweeps) == 1
    np.testing.assert_array_equal(
        np.asarray(s1.belief.log_p_depth), np.asarray(s0.belief.log_p_depth)
    )
    assert not bool(jnp.any(s1.localised))
    assert bool(ctrl.should_continue(s1))  # IG of +inf is kept: the loop goes on
    s2 = ctrl.observe(s1, a, float("inf"))
    assert int(s2.n_rejected) == 2


def test_position_updated_only_when_posterior_is_confident(setup):
    grid, lat, lon = setup
    ctrl = Controller(grid, lat, lon)
    s = ctrl.init()
    s = ctrl.observe(s, ctrl.next_action(s), 0.1, x=5.0, y=6.0)  # looks like no nodule
    assert np.isnan(float(ctrl.result(s).x))
    s = ctrl.init()
    s = ctrl.observe(s, ctrl.next_action(s), 1.0, x=5.0, y=None)  # nodule, y not measured
    r = ctrl.result(s)
    assert float(r.x) == 5.0 and np.isnan(float(r.y))


@pytest.mark.parametrize("rule", ["min_variance", "eig", "fixed", "random"])
def test_vmap_equals_loop_and_jit_equals_no_jit(setup, rule):
    grid, lat, lon = setup
    ctrl = Controller(grid, lat, lon, rule=rule, max_sweeps=10)
    cells = jnp.array([0, 12, 30, 31])

    def episode(key, cell):
        return run_episode(ctrl, table_sense(lat, lon, cell, 3.0, 4.0), key)

    keys = jax.random.split(jax.random.key(7), 4)
    batched = jax.jit(jax.vmap(episode))(keys, cells)
    single_jit = jax.jit(episode)
    for i in range(4):
        single = single_jit(keys[i], cells[i])
        for b, s in zip(jax.tree.leaves(batched), jax.tree.leaves(single), strict=True):
            if not jnp.issubdtype(b.dtype, jax.dtypes.prng_key):
                np.testing.assert_allclose(np.asarray(b[i]), np.asarray(s), rtol=1e-5, atol=1e-6)
    with jax.disable_jit():  # eager (slow): one episode with a nodule
        eager = episode(keys[1], cells[1])
    single = single_jit(keys[1], cells[1])
    for s, e in zip(jax.tree.leaves(single), jax.tree.leaves(eager), strict=True):
        if not jnp.issubdtype(s.dtype, jax.dtypes.prng_key):
            np.testing.assert_allclose(np.asarray(s), np.asarray(e), rtol=1e-4, atol=1e-5)


def test_run_episode_equals_the_step_by_step_loop(setup):
    grid, lat, lon = setup
    ctrl = Controller(grid, lat, lon, rule="eig")
    sense = table_sense(lat, lon, jnp.asarray(15), 1.0, 2.0)
    key = jax.random.key(3)
    final = jax.jit(lambda k: run_episode(ctrl, sense, k))(key)
    # the same sequence by hand, as the rig loop runs it
    k_ctrl, k = jax.random.split(key)
    state = ctrl.init(k_ctrl)
    while bool(ctrl.should_continue(state)):
        k, k_sense = jax.random.split(k)
        a = ctrl.next_action(state)
        f, x, y = sense(k_sense, a)
        state = ctrl.observe(state, a, f, x, y)
    assert int(state.sweeps) == int(final.sweeps)
    np.testing.assert_allclose(np.asarray(state.belief.log_p_depth),
                               np.asarray(final.belief.log_p_depth), rtol=1e-5, atol=1e-5)


def test_compiles_once_per_controller_not_once_per_sweep(setup):
    grid, lat, lon = setup
    ctrl = Controller(grid, lat, lon, rule="min_variance", max_sweeps=17)
    state = ctrl.init()
    before = (next_action_jit._cache_size(), observe_jit._cache_size())
    for f in SCRIPTS["deep"]:
        a = ctrl.next_action(state)
        state = ctrl.observe(state, a, f, x=1.0, y=2.0)
    after = (next_action_jit._cache_size(), observe_jit._cache_size())
    assert after[0] - before[0] <= 1 and after[1] - before[1] <= 1
    # another controller of the same configuration reuses the compiled functions
    ctrl2 = Controller(grid, lat, lon, rule="min_variance", max_sweeps=17,
                       thresholds=Thresholds(0.9, 0.8, 0.01))
    s2 = ctrl2.observe(ctrl2.init(), ctrl2.next_action(ctrl2.init()), 0.5, x=1.0, y=2.0)
    assert (next_action_jit._cache_size(), observe_jit._cache_size()) == after
    assert int(s2.sweeps) == 1


def test_fixed_rule_keeps_k_detect_and_thresholds_change_the_stop(setup):
    grid, lat, lon = setup
    ctrl = Controller(grid, lat, lon, rule="fixed")
    s = ctrl.init()
    for f in [1.0, 0.2, 0.2, 0.2]:
        a = ctrl.next_action(s)
        assert int(a.stiffness_index) == grid.k_detect_index
        s = ctrl.observe(s, a, f)
    c2 = Controller(grid, lat, lon, rule="fixed", fixed_stiffness=0.8)
    s = c2.observe(c2.init(), c2.next_action(c2.init()), 1.0)
    assert int(c2.next_action(s).stiffness_index) == grid.stiffness_index(0.8)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(rule="greedy"), "rule"),
        (dict(thresholds=Thresholds(p_nodule=0.3)), "thresholds.p_nodule"),
        (dict(thresholds=Thresholds(p_depth=1.5)), "thresholds.p_depth"),
        (dict(thresholds=Thresholds(info_gain=-1.0)), "thresholds.info_gain"),
        (dict(max_sweeps=0), "max_sweeps"),
        (dict(fixed_stiffness=0.99), "stiffness"),
        (dict(fixed_stiffness=0.75), "stiffness"),
        (dict(p_nodule=1.0), "p_nodule"),
    ],
)
def test_bad_configuration(setup, kwargs, field):
    grid, lat, lon = setup
    with pytest.raises(ValueError, match=field):
        Controller(grid, lat, lon, **kwargs)


def test_tables_must_match_the_grid(setup):
    grid, lat, lon = setup
    small = Grid([2.0, 4.0], [0.68, 0.7], k_detect=0.68)
    with pytest.raises(ValueError, match="lateral"):
        Controller(small, lat, lon)
    w = np.ones((15, 32, 1))
    other = MixtureTable(w, np.ones_like(w), np.ones_like(w))
    with pytest.raises(ValueError, match="longitudinal"):
        Controller(grid, lat, MixtureTable(w[:, :10], w[:, :10], w[:, :10]))
    with pytest.raises(ValueError, match="lateral"):
        Controller(grid, "table", other)


def test_step_equals_observe_then_next_action(setup):
    grid, lat, lon = setup
    ctrl = Controller(grid, lat, lon, rule="eig")
    s = ctrl.init()
    a = ctrl.next_action(s)
    for f in SCRIPTS["mid"][:5]:
        s_ref = ctrl.observe(s, a, f, x=1.0)
        s, a_next, go = ctrl.step(s, a, f, x=1.0)
        for u, v in zip(jax.tree.leaves(s), jax.tree.leaves(s_ref), strict=True):
            if not jnp.issubdtype(u.dtype, jax.dtypes.prng_key):
                np.testing.assert_array_equal(np.asarray(u), np.asarray(v))
        assert a_next == ctrl.next_action(s_ref) and bool(go) == bool(ctrl.should_continue(s))
        a = a_next
