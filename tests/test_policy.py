"""Stiffness rules against numpy references: Eq. 2 variance, I(F; d) by dense quadrature."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from reference import mutual_information, predictive_variance, random_table

from jaxpalp import MixtureTable, policy
from jaxpalp import belief as B
from jaxpalp.io import load_synthetic_tables


def _belief(p_d):
    return B.Belief(jnp.asarray(0.0), jnp.asarray(np.log(p_d), jnp.float32))


@pytest.mark.parametrize("family", ["normal", "lognormal", "truncnormal"])
def test_min_variance_matches_dense_moments(family):
    rng = np.random.default_rng(10)
    t = MixtureTable(*random_table(rng, n_stiffness=6, n_depth=9, family=family), family=family)
    for _ in range(3):
        p_d = rng.dirichlet(np.ones(9))
        _, var = policy.predictive_moments(_belief(p_d), t)
        ref = predictive_variance(p_d, t)
        np.testing.assert_allclose(np.asarray(var), ref, rtol=2e-4)
        assert int(policy.min_variance(_belief(p_d), t)) == int(np.argmin(ref))


@pytest.mark.parametrize("family", ["normal", "lognormal", "truncnormal"])
def test_information_gain_within_1e3_nats_of_dense_reference(family):
    rng = np.random.default_rng(11)
    t = MixtureTable(*random_table(rng, n_stiffness=4, n_depth=9, family=family), family=family)
    for _ in range(3):
        p_d = rng.dirichlet(np.ones(9) * rng.uniform(0.2, 2))
        got = np.asarray(policy.expected_information_gain(_belief(p_d), t))
        ref = mutual_information(p_d, t)
        np.testing.assert_allclose(got, ref, atol=1e-3)


def test_information_gain_on_the_synthetic_tables():
    _, tables, _ = load_synthetic_tables()
    t = tables["longitudinal"]
    rng = np.random.default_rng(12)
    eig = jax.jit(policy.expected_information_gain)
    for conc in (0.1, 1.0, 10.0):
        p_d = rng.dirichlet(np.ones(31) * conc)
        got = np.asarray(eig(_belief(p_d), t))
        np.testing.assert_allclose(got, mutual_information(p_d, t), atol=1e-3)
    # a point-mass belief has nothing left to learn; I(F; d) <= H(d) always
    p_d = np.full(31, 1e-12)
    p_d[7] = 1.0
    p_d /= p_d.sum()
    assert float(jnp.max(eig(_belief(p_d), t))) < 1e-3
    flat = np.full(31, 1 / 31)
    assert float(jnp.max(eig(_belief(flat), t))) <= np.log(31) + 1e-4


def test_rules_are_jittable_and_vmappable():
    _, tables, _ = load_synthetic_tables()
    t = tables["longitudinal"]
    rng = np.random.default_rng(13)
    p = rng.dirichlet(np.ones(31), size=8)
    beliefs = B.Belief(jnp.zeros(8), jnp.asarray(np.log(p), jnp.float32))
    nodes = policy.eig_nodes(t)
    batched = jax.jit(jax.vmap(policy.eig_from_nodes, in_axes=(0, None)))(beliefs, nodes)
    loop = np.stack([np.asarray(policy.eig_from_nodes(_belief(pi), nodes)) for pi in p])
    np.testing.assert_allclose(np.asarray(batched), loop, rtol=1e-5, atol=1e-6)
    mv = jax.vmap(policy.min_variance, in_axes=(0, None))(beliefs, t)
    assert mv.shape == (8,)
    assert int(policy.fixed(3)) == 3
    draws = jax.vmap(lambda k: policy.random(k, 15))(jax.random.split(jax.random.key(0), 3000))
    counts = np.bincount(np.asarray(draws), minlength=15)
    assert counts.min() > 120 and counts.max() < 280  # uniform: 200 +- 5.5 sigma
