"""Detection on weak nodules (issue 19): I(F; N) against a dense numpy/scipy quadrature,
the "info" lateral rule's choice, the ambiguity waiver's second lateral sweep, the defaults,
the fingerprint and bad inputs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from reference import dense_cell_pdfs, random_table

from jaxpalp import MixtureTable, policy
from jaxpalp import belief as B
from jaxpalp.controller import LATERAL, Controller, run_episode, table_sense
from jaxpalp.grid import Grid


def presence_information_dense(p_n, p_d, table, n=8001):
    """I(F_K; N) per stiffness by a dense float64 trapezoid over F (nats): the nodule class
    is the mixture sum_d P(d) p_K(F|d), the other the table's no-nodule cell."""
    w, m, s = (np.asarray(a, np.float64) for a in (table.weights, table.means, table.scales))
    out = []
    for k in range(w.shape[0]):
        f, pdf = dense_cell_pdfs(table.family, w[k], m[k], s[k], n)
        p_nod, p_none = pdf[:, :-1] @ p_d, pdf[:, -1]
        p = p_n * p_nod + (1 - p_n) * p_none
        with np.errstate(divide="ignore", invalid="ignore"):
            t_nod = np.where(p_nod > 0, p_nod * np.log(p_nod / p), 0.0)
            t_none = np.where(p_none > 0, p_none * np.log(p_none / p), 0.0)
        out.append(np.trapezoid(p_n * t_nod + (1 - p_n) * t_none, f))
    return np.array(out)


def _belief(p_n, p_d):
    return B.Belief(jnp.asarray(np.log(p_n / (1 - p_n)), jnp.float32),
                    jnp.asarray(np.log(p_d), jnp.float32))


@pytest.mark.parametrize("family", ["normal", "lognormal", "truncnormal"])
def test_presence_information_matches_dense_quadrature(family):
    rng = np.random.default_rng(19)
    t = MixtureTable(*random_table(rng, n_stiffness=4, n_depth=7, family=family), family=family)
    quad = policy.eig_quadrature(t, presence=True)
    info = jax.jit(policy.presence_information)
    for _ in range(3):
        p_n = rng.uniform(0.05, 0.95)
        p_d = rng.dirichlet(np.ones(7) * rng.uniform(0.2, 2))
        got = np.asarray(info(_belief(p_n, p_d), quad))
        ref = presence_information_dense(p_n, p_d, t)
        np.testing.assert_allclose(got, ref, atol=2e-3)
        assert np.all(got <= np.log(2) + 1e-6)
        top = np.sort(ref)[-2:]
        if top[1] - top[0] > 5e-3:  # a clear maximum: the rule's choice is numpy's argmax
            assert int(policy.max_presence_information(_belief(p_n, p_d), quad)) == \
                int(np.argmax(ref))
    # a decided presence has nothing left to learn
    sure = np.asarray(info(_belief(1 - 1e-7, np.full(7, 1 / 7)), quad))
    assert sure.max() < 1e-4


# -- a weak lateral table: nodule and no-nodule densities overlapping ----------------------

DEPTHS = np.arange(1.0, 9.0)
KS = (0.65, 0.68, 0.71, 0.74)
#: mean prominence shift of a nodule over none in lateral sweeps, per level (N; sd 0.03):
#: weak at K_detect (0.68), stronger at 0.74
SHIFT = np.array([0.005, 0.012, 0.018, 0.03])


def _weak_setup():
    grid = Grid(DEPTHS, KS, k_detect=0.68)
    s, d = len(KS), len(DEPTHS)
    lat_m = np.full((s, d + 1, 1), 0.10)
    lat_m[:, :d, 0] += SHIFT[:, None]
    lateral = MixtureTable(np.ones((s, d + 1, 1)), lat_m, np.full((s, d + 1, 1), 0.03))
    lon_m = np.zeros((s, d + 1, 1))
    lon_m[:, :d, 0] = 0.3 - 0.03 * DEPTHS
    longitudinal = MixtureTable(np.ones((s, d + 1, 1)), lon_m, np.full((s, d + 1, 1), 0.02))
    return grid, lateral, longitudinal


def test_info_rule_chooses_the_dense_argmax_and_waits_for_ambiguity():
    grid, lateral, longitudinal = _weak_setup()
    ctrl = Controller(grid, lateral, longitudinal, lateral_rule="info")
    rng = np.random.default_rng(3)
    for _ in range(3):
        p_n = rng.uniform(0.2, 0.79)
        p_d = rng.dirichlet(np.ones(len(DEPTHS)))
        st0 = ctrl.init()
        st = st0._replace(belief=_belief(p_n, p_d)._replace(log_p_site=st0.belief.log_p_site))
        a = ctrl.next_action(st)
        ref = presence_information_dense(p_n, p_d, lateral)
        assert int(a.direction) == LATERAL and int(a.stiffness_index) == int(np.argmax(ref))
        assert int(a.stiffness_index) == 3  # the strongest shift, not K_detect
    # the paper's rule sweeps at K_detect whatever the belief
    assert int(Controller(grid, lateral, longitudinal).next_action(st).stiffness_index) == 1


@jax.jit
def _run(ctrl, lateral, longitudinal, cells, keys):
    return jax.vmap(lambda c, k: run_episode(ctrl, table_sense(lateral, longitudinal, c), k))(
        cells, keys)


#: every depth cell and no nodule, 40 episodes each (one shape: one compilation per rule)
CELLS = np.repeat(np.arange(len(DEPTHS) + 1), 40)


def _episodes(ctrl, lateral, longitudinal, seed):
    keys = jax.random.split(jax.random.key(seed), len(CELLS))
    return _run(ctrl, lateral, longitudinal, jnp.asarray(CELLS), keys)


def test_weak_table_second_sweep_improves_detection():
    grid, lateral, longitudinal = _weak_setup()
    d, cells = len(DEPTHS), CELLS
    out = {}
    for name, kw in {"paper": {}, "both": {"lateral_rule": "info", "ambiguous_sweeps": 3},
                     "ambiguous": {"ambiguous_sweeps": 3}}.items():
        ctrl = Controller(grid, lateral, longitudinal, **kw)
        st = _episodes(ctrl, lateral, longitudinal, seed=5)
        p_n = np.asarray(jax.nn.sigmoid(st.belief.logit_nodule))
        h = st.history
        out[name] = dict(
            detected=p_n >= ctrl.thresholds.p_nodule, sweeps=np.asarray(st.sweeps),
            n_lateral=np.asarray(jnp.sum(h.direction == LATERAL, -1)),
            first_k=np.asarray(h.stiffness_index[:, 0]), p_n=p_n)
    has = cells < d
    paper, both, amb = out["paper"], out["both"], out["ambiguous"]
    # where the paper's rule stopped after one lateral sweep with P(N) undecided, the
    # waiver took another lateral sweep
    stopped = (paper["sweeps"] == 1) & (paper["p_n"] > 0.2) & (paper["p_n"] < 0.8)
    assert stopped.sum() > 50
    assert np.all(amb["n_lateral"][stopped] >= 2)
    assert np.all(both["n_lateral"][stopped] >= 2)
    assert np.all(paper["first_k"] == 1) and np.all(both["first_k"] == 3)
    # measured (seed 5): detection 0.019 / 0.19 / 0.80, no false positive
    det = {k: v["detected"][has].mean() for k, v in out.items()}
    fp = {k: v["detected"][~has].mean() for k, v in out.items()}
    assert det["paper"] < 0.3 and det["ambiguous"] > det["paper"] + 0.15
    assert det["both"] > det["ambiguous"] + 0.2
    assert fp["both"] <= 0.05 and fp["ambiguous"] <= 0.05


def test_defaults_are_the_paper_rule_bit_for_bit():
    grid, lateral, longitudinal = _weak_setup()
    base = Controller(grid, lateral, longitudinal)
    explicit = Controller(grid, lateral, longitudinal, lateral_rule="fixed", ambiguous_sweeps=0)
    assert base.lateral_quad is None and base.init().counts.shape == (4,)
    a = _episodes(base, lateral, longitudinal, 1)
    b = _episodes(explicit, lateral, longitudinal, 1)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # where K_detect is the most informative level, "info" takes the fixed rule's sweeps
    # exactly (with the waiver on both: the configurations compiled above)
    keep = np.asarray(lateral.means).copy()
    keep[[0, 2, 3], :-1] = keep[[0, 2, 3], -1:]  # other levels carry no information
    lat = MixtureTable(lateral.weights, keep, lateral.scales)
    p = _episodes(Controller(grid, lat, longitudinal, ambiguous_sweeps=3), lat, longitudinal, 2)
    q = _episodes(Controller(grid, lat, longitudinal, lateral_rule="info", ambiguous_sweeps=3),
                  lat, longitudinal, 2)
    np.testing.assert_array_equal(np.asarray(p.record), np.asarray(q.record))
    np.testing.assert_array_equal(np.asarray(p.record_index), np.asarray(q.record_index))


def test_bad_inputs_are_named():
    grid, lateral, longitudinal = _weak_setup()
    with pytest.raises(ValueError, match="lateral_rule: expected one of"):
        Controller(grid, lateral, longitudinal, lateral_rule="eig")
    for bad in (-1, 1.5, True, "2"):
        with pytest.raises(ValueError, match="ambiguous_sweeps: expected an integer >= 0"):
            Controller(grid, lateral, longitudinal, ambiguous_sweeps=bad)


def test_fingerprint_holds_the_detection_options():
    from hw.runlog import jsonable
    from hw.session_state import check_fingerprint, controller_fingerprint

    grid, lateral, longitudinal = _weak_setup()
    paper = Controller(grid, lateral, longitudinal)
    info = Controller(grid, lateral, longitudinal, lateral_rule="info", ambiguous_sweeps=2)
    fp = jsonable(controller_fingerprint(info))
    assert fp["lateral_rule"] == "info" and fp["ambiguous_sweeps"] == 2
    check_fingerprint(fp, info)
    with pytest.raises(ValueError, match="controller.lateral_rule: expected 'info'"):
        check_fingerprint(fp, paper)
    # a log from before the options was run under the paper's rules
    old = {k: v for k, v in jsonable(controller_fingerprint(paper)).items()
           if k not in ("lateral_rule", "ambiguous_sweeps", "lateral_eig_points")}
    check_fingerprint(old, paper)
    with pytest.raises(ValueError, match="controller.lateral_rule"):
        check_fingerprint(old, info)


def test_palpate_parses_the_detection_flags():
    import argparse

    from jaxpalp.cli.palpate import add_arguments

    p = argparse.ArgumentParser()
    add_arguments(p)
    a = p.parse_args(["--log", "x", "--lateral-rule", "fixed", "--ambiguous-sweeps", "2"])
    assert (a.lateral_rule, a.ambiguous_sweeps) == ("fixed", 2)
    d = p.parse_args(["--log", "x"])  # palpate's defaults: the information rule, one waiver
    assert (d.lateral_rule, d.ambiguous_sweeps) == ("info", 1)
    paper = p.parse_args(["--log", "x", "--lateral-rule", "fixed", "--ambiguous-sweeps", "0"])
    assert (paper.lateral_rule, paper.ambiguous_sweeps) == ("fixed", 0)
    with pytest.raises(SystemExit):
        p.parse_args(["--log", "x", "--ambiguous-sweeps", "-1"])
