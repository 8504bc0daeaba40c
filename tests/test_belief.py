"""The belief update (Eq. 2-5) against a float64 numpy re-derivation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from reference import bayes_update

from jaxpalp import belief as B


def _random_case(rng, n_depth=31):
    p_n = rng.uniform(0.02, 0.98)
    p_d = rng.dirichlet(np.ones(n_depth) * rng.uniform(0.2, 3))
    lik = np.exp(rng.normal(0, 2, n_depth + 1))
    return p_n, p_d, lik


def _belief(p_n, p_d):
    logit = np.log(p_n) - np.log1p(-p_n)
    return B.Belief(jnp.asarray(logit, jnp.float32), jnp.asarray(np.log(p_d), jnp.float32))


def test_init():
    b = B.init(31)
    p_n, p_d = B.probabilities(b)
    assert float(p_n) == pytest.approx(0.5)
    np.testing.assert_allclose(np.asarray(p_d), np.full(31, 1 / 31), rtol=1e-6)
    assert float(B.p_nodule(B.init(5, p_nodule=0.2))) == pytest.approx(0.2, rel=1e-6)
    for bad in (0.0, 1.0, -0.1, np.nan):
        with pytest.raises(ValueError, match="p_nodule"):
            B.init(31, p_nodule=bad)
    with pytest.raises(ValueError, match="n_depth"):
        B.init(0)


def test_update_matches_numpy_reference():
    rng = np.random.default_rng(0)
    update = jax.jit(B.update)
    for _ in range(50):
        p_n, p_d, lik = _random_case(rng)
        post, info = update(_belief(p_n, p_d), jnp.asarray(np.log(lik), jnp.float32))
        r_pn, r_pd, r_kln, r_kld, r_ev = bayes_update(p_n, p_d, lik)
        got_pn, got_pd = B.probabilities(post)
        assert bool(info.valid) and bool(info.depth_updated)
        np.testing.assert_allclose(float(got_pn), r_pn, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(np.asarray(got_pd), r_pd, rtol=1e-4, atol=1e-7)
        np.testing.assert_allclose(float(info.kl_nodule), r_kln, rtol=1e-3, atol=1e-6)
        np.testing.assert_allclose(float(info.kl_depth), r_kld, rtol=1e-3, atol=1e-6)
        np.testing.assert_allclose(float(info.log_evidence), np.log(r_ev), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(np.exp(np.asarray(post.log_p_depth)).sum(), 1.0, rtol=1e-5)


def test_depth_estimate_and_entropy():
    rng = np.random.default_rng(1)
    depths = np.linspace(2, 8, 31)
    for _ in range(10):
        p_n, p_d, _ = _random_case(rng)
        b = _belief(p_n, p_d)
        assert float(B.depth_estimate(b, depths)) == pytest.approx(np.sum(p_d * depths), rel=1e-5)
        h_n, h_d = B.entropy(b)
        assert float(h_n) == pytest.approx(-(p_n * np.log(p_n) + (1 - p_n) * np.log(1 - p_n)),
                                           rel=1e-4)
        assert float(h_d) == pytest.approx(-np.sum(p_d * np.log(p_d)), rel=1e-4)


def test_log_odds_keep_the_digits_near_certainty():
    """After a decisive sweep P(N) = 1 - 1e-9: the KL that IG^th compares is still exact."""
    with jax.enable_x64(False):
        b = _belief(0.999, np.full(31, 1 / 31))
        lik = np.ones(32)
        lik[-1] = 1e-6  # the sweep is 1e6 times likelier with a nodule
        post, info = B.update(b, jnp.asarray(np.log(lik), jnp.float32))
    # float64 reference in log-odds: logit' = logit + log(1e6)
    a0 = np.log(0.999 / 0.001)
    a1 = a0 + np.log(1e6)
    assert float(post.logit_nodule) == pytest.approx(a1, rel=1e-6)
    q, p = 1 / (1 + np.exp(-a1)), 0.999
    kl = q * np.log(q / p) + (1 - q) * (np.log1p(-q) - np.log1p(-p))
    assert float(info.kl_nodule) == pytest.approx(kl, rel=1e-3)


@pytest.mark.parametrize(
    "log_lik, valid, depth_updated",
    [
        (np.full(32, -np.inf), False, False),  # outside every density's support
        (np.r_[np.full(31, -np.inf), 0.0], True, False),  # impossible with a nodule
        (np.r_[np.zeros(31), -np.inf], True, True),  # impossible without a nodule
        (np.r_[np.zeros(31), np.nan], False, False),  # NaN prominence
        (np.r_[np.zeros(31), np.inf], False, False),  # degenerate density
        (np.r_[np.full(30, -np.inf), 0.0, 0.0], True, True),  # one depth possible
    ],
)
def test_outside_support_never_nan(log_lik, valid, depth_updated):
    b = B.init(31, 0.7)
    post, info = B.update(b, jnp.asarray(log_lik, jnp.float32))
    assert bool(info.valid) == valid and bool(info.depth_updated) == depth_updated
    for leaf in jax.tree.leaves((post, info.kl_nodule, info.kl_depth)):
        assert not np.any(np.isnan(np.asarray(leaf)))
    if not valid:
        assert float(post.logit_nodule) == float(b.logit_nodule)
        assert float(info.kl_nodule) == 0 and float(info.kl_depth) == 0
        assert float(info.log_evidence) == -np.inf
    if not depth_updated:
        np.testing.assert_array_equal(np.asarray(post.log_p_depth), np.asarray(b.log_p_depth))


def test_no_nan_under_100k_random_and_adversarial_updates():
    """100,000 updates: random, extreme and invalid likelihoods mixed; belief stays valid."""
    n_chains, n_steps, n_cell = 100, 1000, 32
    key = jax.random.key(0)
    k1, k2, k3 = jax.random.split(key, 3)
    normal = 30.0 * jax.random.normal(k1, (n_steps, n_chains, n_cell))
    kind = jax.random.randint(k2, (n_steps, n_chains), 0, 6)
    mask = jax.random.bernoulli(k3, 0.5, (n_steps, n_chains, n_cell))
    adversarial = jnp.stack(
        [
            normal,
            jnp.where(mask, -jnp.inf, normal),
            jnp.full_like(normal, -jnp.inf),
            jnp.where(mask, jnp.nan, normal),
            jnp.where(mask, 1e30, -1e30),
            jnp.where(mask, jnp.inf, normal),
        ]
    )
    log_lik = jnp.take_along_axis(adversarial, kind[None, ..., None], axis=0)[0]

    def step(b, ll):
        post, info = jax.vmap(B.update)(b, ll)
        bad = jnp.any(jnp.isnan(post.logit_nodule)) | jnp.any(jnp.isnan(post.log_p_depth))
        bad |= jnp.any(jnp.isnan(info.kl_nodule) | jnp.isnan(info.kl_depth))
        norm = jnp.max(jnp.abs(jax.scipy.special.logsumexp(post.log_p_depth, -1)))
        return post, (bad, norm)

    b0 = jax.vmap(lambda _: B.init(n_cell - 1))(jnp.arange(n_chains))
    final, (bad, norm) = jax.jit(lambda b, ll: jax.lax.scan(step, b, ll))(b0, log_lik)
    assert not bool(jnp.any(bad))
    assert float(jnp.max(norm)) < 1e-4
    assert bool(jnp.all(jnp.abs(final.logit_nodule) <= B.LOGIT_CLIP))


def test_float32_agrees_with_float64():
    rng = np.random.default_rng(5)
    p_n, p_d, lik = _random_case(rng)
    out32 = B.update(_belief(p_n, p_d), jnp.asarray(np.log(lik), jnp.float32))
    with jax.enable_x64(True):
        b64 = B.Belief(jnp.asarray(np.log(p_n / (1 - p_n))), jnp.asarray(np.log(p_d)))
        out64 = B.update(b64, jnp.asarray(np.log(lik)))
        for a, b in zip(jax.tree.leaves(out32), jax.tree.leaves(out64), strict=True):
            np.testing.assert_allclose(np.asarray(a, np.float64), np.asarray(b), rtol=2e-4,
                                       atol=1e-5)
