"""Pieces of the survey baselines: the GP posterior against the textbook formula, the
raster's lines and the lateral response offset."""

from __future__ import annotations

import numpy as np
from survey_reference import random_lik

from jaxpalp.survey.baselines import _gp_posterior
from jaxpalp.survey.likelihood import response_offset_mm
from jaxpalp.survey.planner import lateral_line


def test_gp_posterior_matches_the_direct_formula():
    rng = np.random.default_rng(0)
    X = rng.uniform(0, 50, (30, 2))
    y = np.sin(X[:, 0] / 7) + 0.1 * rng.standard_normal(30)
    Q = rng.uniform(0, 50, (40, 2))
    ell, s2, n2 = 8.0, 1.3, 0.05

    def k(a, b):
        return s2 * np.exp(-0.5 * ((a[:, None] - b[None]) ** 2).sum(-1) / ell**2)

    Kinv = np.linalg.inv(k(X, X) + n2 * np.eye(30))
    mu_ref = k(Q, X) @ Kinv @ y
    var_ref = s2 - np.einsum("ij,jk,ik->i", k(Q, X), Kinv, k(Q, X))
    mu, sd = _gp_posterior(X, y, Q, ell, s2, n2)
    np.testing.assert_allclose(mu, mu_ref, atol=1e-8)
    np.testing.assert_allclose(sd**2, var_ref, atol=1e-8)
    mu0, sd0 = _gp_posterior(np.zeros((0, 2)), np.zeros(0), Q, ell, s2, n2)
    assert np.all(mu0 == 0) and np.allclose(sd0, np.sqrt(s2))


def test_lateral_line_covers_the_area_and_response_offset():
    ln = lateral_line(30.0, 0.0, 80.0)
    assert ln.direction == "lateral" and ln.offset_mm == 30.0
    assert ln.start_mm <= -14.0 and ln.start_mm + ln.length_mm >= 90.0
    lik = random_lik(np.random.default_rng(1))
    u = response_offset_mm(lik, 0)
    m = np.asarray(lik.z_mean[0, 0]).mean(axis=0)
    assert u == float(np.asarray(lik.offsets_mm)[np.argmax(m)])
