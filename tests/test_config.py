"""The inference settings records (fitting.config): validation names the field, defaults
are the fits' documented ones, and a record passes through a fit unchanged."""

from __future__ import annotations

import optax
import pytest

from fitting.config import (
    FIT_NUTS,
    FIT_SVI,
    POPULATION_SVI,
    TRANSFER_NUTS,
    TRANSFER_SVI,
    NUTSConfig,
    SVIConfig,
)
from fitting.inference import default_optimizer


def test_defaults_are_the_fits_own():
    assert (FIT_SVI.guide, FIT_SVI.max_steps, FIT_SVI.tol) == ("normal", 6000, 2e-4)
    assert (TRANSFER_SVI.guide, TRANSFER_SVI.max_steps, TRANSFER_SVI.tol) == ("mvn", 4000, 1e-3)
    assert POPULATION_SVI.guide == "normal"
    assert (FIT_NUTS.num_chains, FIT_NUTS.num_samples, FIT_NUTS.max_tree_depth) == (4, 1000, 8)
    assert TRANSFER_NUTS.target_accept == 0.9


@pytest.mark.parametrize("kw, match", [
    ({"guide": "flow"}, r"guide: expected one of"),
    ({"max_steps": 0}, r"svi\.max_steps: expected an integer >= 1"),
    ({"chunk": 2.5}, r"svi\.chunk: expected an integer"),
    ({"num_draws": True}, r"svi\.num_draws"),
    ({"tol": -1.0}, r"svi\.tol: expected a finite number >= 0"),
    ({"learning_rate": float("nan")}, r"svi\.learning_rate: expected a finite number > 0"),
    ({"learning_rate": 0.0}, r"svi\.learning_rate"),
])
def test_bad_svi_settings_name_the_field(kw, match):
    with pytest.raises(ValueError, match=match):
        SVIConfig(**kw)
    with pytest.raises(ValueError, match=match):
        FIT_SVI.replace(**kw)


@pytest.mark.parametrize("kw, match", [
    ({"num_warmup": 0}, r"nuts\.num_warmup: expected an integer >= 1"),
    ({"num_samples": "5"}, r"nuts\.num_samples"),
    ({"num_chains": -1}, r"nuts\.num_chains"),
    ({"chain_method": "threads"}, r"nuts\.chain_method: expected one of"),
    ({"target_accept": 1.0}, r"nuts\.target_accept: expected a value in \(0, 1\)"),
    ({"target_accept": 0.0}, r"nuts\.target_accept"),
    ({"max_tree_depth": 0}, r"nuts\.max_tree_depth"),
])
def test_bad_nuts_settings_name_the_field(kw, match):
    with pytest.raises(ValueError, match=match):
        NUTSConfig(**kw)


def test_records_are_hashable_values_and_the_optimiser_is_shared():
    a, b = SVIConfig(max_steps=10), SVIConfig(max_steps=10.0)
    assert a == b and hash(a) == hash(b) and isinstance(b.max_steps, int)
    assert a.opt() is default_optimizer(a.learning_rate)  # one compiled program per rate
    own = optax.sgd(0.1)
    assert SVIConfig(optimizer=own).opt() is own
    assert SVIConfig(optimizer=own).to_dict()["optimizer"] == "custom"
    assert NUTSConfig().to_dict()["num_warmup"] == 500


def test_fits_refuse_a_loose_keyword_or_a_wrong_record():
    import jax

    from fitting import fit_svi
    from fitting.data import from_campaign, synthetic_campaign
    cal = from_campaign(synthetic_campaign(jax.random.PRNGKey(0), n_trials=3))
    with pytest.raises(TypeError, match="max_steps"):
        fit_svi(cal, max_steps=10)
    with pytest.raises(TypeError, match="svi: expected a fitting.config.SVIConfig"):
        fit_svi(cal, svi={"max_steps": 10})
