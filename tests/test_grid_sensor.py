"""Grid and MixtureTable against scipy.stats on random tables."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from reference import component_moments, random_table, table_log_prob

from jaxpalp import Grid, MixtureTable
from jaxpalp.grid import DIRECTIONS, PAPER_STIFFNESSES, check_direction


def test_paper_grid():
    g = Grid.paper()
    assert g.depths.shape == (31,)
    np.testing.assert_allclose(g.depths, np.arange(2.0, 8.0001, 0.2), atol=1e-12)
    assert g.stiffnesses.shape == (15,)
    np.testing.assert_allclose(g.stiffnesses, PAPER_STIFFNESSES)
    assert g.k_detect == 0.68 and g.stiffnesses[g.k_detect_index] == 0.68
    assert hash(g) == hash(Grid.paper()) and g == Grid.paper()
    with pytest.raises(ValueError):
        g.depths[0] = 1.0  # read-only


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(depths=[2, 4, 3], stiffnesses=[0.7, 0.8], k_detect=0.7), "depths"),
        (dict(depths=[2, np.nan], stiffnesses=[0.7, 0.8], k_detect=0.7), "depths"),
        (dict(depths=[], stiffnesses=[0.7, 0.8], k_detect=0.7), "depths"),
        (dict(depths=[2, 4], stiffnesses=[0.8, 0.7], k_detect=0.7), "stiffnesses"),
        (dict(depths=[2, 4], stiffnesses=[0.5, 0.7], k_detect=0.7), "stiffnesses"),
        (dict(depths=[2, 4], stiffnesses=[0.7, 0.8], k_detect=0.75), "k_detect"),
        (dict(depths=[-1, 4], stiffnesses=[0.7, 0.8], k_detect=0.7), "depths"),
    ],
)
def test_grid_rejects_bad_input(kwargs, field):
    with pytest.raises(ValueError, match=f"Grid.{field}"):
        Grid(**kwargs)


def test_depth_index_matches_a_brute_force_nearest_search():
    grid = Grid.paper()
    rng = np.random.default_rng(3)
    for d in rng.uniform(0.0, 10.0, 200):
        assert grid.depth_index(d) == int(np.argmin([abs(g - d) for g in grid.depths.tolist()]))
    assert grid.depth_index(4.6, exact=True) == 13
    with pytest.raises(ValueError, match="depth_mm: expected one of the grid's depths"):
        grid.depth_index(4.65, exact=True)
    with pytest.raises(ValueError, match="depth_mm: expected a finite depth"):
        grid.depth_index(float("nan"))


def test_check_direction_names_the_field():
    assert [check_direction(d) for d in DIRECTIONS] == ["lateral", "longitudinal"]
    with pytest.raises(ValueError, match=r"sweep\.direction: expected one of"):
        check_direction("diagonal", "sweep.direction")
    with pytest.raises(ValueError, match="direction: expected one of"):
        check_direction(["lateral"])


def test_grid_can_be_widened_explicitly():
    g = Grid([1.0, 2.0], [0.5, 1.0], k_detect=0.5, stiffness_range=(0.4, 1.1))
    assert g.n_stiffness == 2 and g.stiffness_index(1.0) == 1
    with pytest.raises(ValueError, match="stiffness"):
        g.stiffness_index(0.7)
    with pytest.raises(ValueError, match="stiffness"):
        Grid.paper().check_stiffness(0.99)


@pytest.mark.parametrize("family", ["normal", "lognormal", "truncnormal"])
def test_log_prob_matches_scipy(family):
    rng = np.random.default_rng(1)
    w, m, s = random_table(rng, family=family)
    t = MixtureTable(w, m, s, family=family)
    for f in rng.uniform(0.01, 1.2, 5):
        got = np.asarray(t.log_prob(f))
        want = table_log_prob(t, f)
        np.testing.assert_allclose(got, want, rtol=2e-5, atol=2e-5)
        k = int(rng.integers(0, t.n_stiffness))
        np.testing.assert_allclose(np.asarray(t.log_prob_at(f, k)), want[k], rtol=2e-5, atol=2e-5)
    assert t.log_prob(jnp.ones((3, 2))).shape == (3, 2, t.n_stiffness, t.n_depth + 1)


@pytest.mark.parametrize("family", ["normal", "lognormal", "truncnormal"])
def test_moments_and_sampling(family):
    rng = np.random.default_rng(2)
    w, m, s = random_table(rng, n_stiffness=2, n_depth=2, family=family)
    t = MixtureTable(w, m, s, family=family)
    # moments against scipy's per-component moments
    cm, cv = component_moments(family, m, s)
    mean = (w * cm).sum(-1)
    var = (w * (cv + (cm - mean[..., None]) ** 2)).sum(-1)
    np.testing.assert_allclose(np.asarray(t.mean()), mean, rtol=1e-4)
    np.testing.assert_allclose(np.asarray(t.variance()), var, rtol=1e-4)
    # Monte-Carlo draws agree with the moments (5 sigma of the estimator)
    n = 40000
    keys = jax.random.split(jax.random.key(0), n)
    draws = np.asarray(jax.vmap(lambda k: t.sample(k, 1, 2))(keys))
    se = np.sqrt(var[1, 2] / n)
    assert abs(draws.mean() - mean[1, 2]) < 5 * se
    assert abs(draws.var() / var[1, 2] - 1) < 0.05
    if family != "normal":
        assert draws.min() >= 0


def _arrays():
    rng = np.random.default_rng(3)
    return random_table(rng, n_stiffness=3, n_depth=4, n_components=2)


@pytest.mark.parametrize(
    "mutate, field",
    [
        (lambda w, m, s: (w[..., :1], m, s), "means"),
        (lambda w, m, s: (w[0], m[0], s[0]), "weights"),
        (lambda w, m, s: (w, np.where(m > 0.5, np.nan, m), s), "means"),
        (lambda w, m, s: (w, m, -s), "scales"),
        (lambda w, m, s: (w * 2, m, s), "weights"),
        (lambda w, m, s: (np.concatenate([-w[..., :1], w[..., 1:] + 2 * w[..., :1]], -1), m, s),
         "weights"),
    ],
)
def test_table_rejects_bad_input(mutate, field):
    w, m, s = mutate(*_arrays())
    with pytest.raises(ValueError, match=f"MixtureTable.{field}"):
        MixtureTable(w, m, s)


def test_table_rejects_unknown_family():
    with pytest.raises(ValueError, match="MixtureTable.family"):
        MixtureTable(*_arrays(), family="cauchy")


def test_table_is_a_pytree_with_static_family():
    t = MixtureTable(*_arrays(), family="lognormal")
    leaves, treedef = jax.tree.flatten(t)
    assert len(leaves) == 3
    t2 = jax.tree.unflatten(treedef, leaves)
    assert t2.family == "lognormal"
    f = jax.jit(lambda tab, x: tab.log_prob(x))
    np.testing.assert_allclose(f(t, 0.3), t.log_prob(0.3), rtol=1e-6)
