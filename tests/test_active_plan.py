"""The active few-shot plan (issue 19): its information estimate against exact numerical
integration, the greedy's first pick against brute force, both directions covered, the
per-node tables against the zero-shot model, the plan file and its CLI path (plan ->
calibrate on the simulated rig -> the new calibration), and the bad inputs.

Kept small: hand-made node tables of 3 nodes for the information checks, the shipped
covariate model with a few nodes and two levels for the rest.
"""

from __future__ import annotations

import argparse
import json

import jax
import numpy as np
import pytest
import xarray as xr
from scipy import integrate, stats

from fitting import transfer as T
from fitting.transfer.active import GAIN_FLOOR, NodeTables
from jaxpalp.lab.calibration_design import plan_from_cells
from jaxpalp.lab.calibration_plan import PLAN_SCHEMA, load_plan, plan_from_dict
from jaxpalp.lab.phantom_map import default_map, save_map
from models.fitted import DirectionFit, FittedModel

# 3 nodes, 2 levels, 2 conditions, 1 normal component: node s's mean at (k, c)
MEANS = np.array([[[0.0, 0.0], [0.0, 0.0]],
                  [[1.0, 0.3], [2.0, 0.2]],
                  [[2.0, 0.6], [0.5, 0.4]]])  # (S, K, n_cond)
SCALES = np.array([[0.5, 0.3], [0.8, 0.3]])  # (K, n_cond), shared by the nodes
LEVELS, CONDS = (0.65, 0.94), ("d2", "none")


def _tables(dirs=("lateral",), means=MEANS, scales=SCALES) -> dict[str, NodeTables]:
    sc = np.broadcast_to(scales, means.shape)
    return {d: NodeTables(np.ones((*means.shape, 1)), means[..., None].copy(),
                          sc[..., None].copy(), "normal", LEVELS, CONDS) for d in dirs}


def _exact_info(cells) -> float:
    """I(F_S; s) of 1 or 2 sweeps by numerical integration (scipy), 3 equiprobable nodes."""
    idx = [(LEVELS.index(k), CONDS.index(c)) for _, c, k in cells]
    s_n = MEANS.shape[0]

    def dens(f, s, j):
        k, c = idx[j]
        return stats.norm.pdf(f, MEANS[s, k, c], SCALES[k, c])

    def integrand(*f):
        p = np.array([np.prod([dens(f[j], s, j) for j in range(len(f))]) for s in
                      range(s_n)])
        m = p.mean()
        return float(np.sum(p[p > 0] / s_n * np.log(p[p > 0] / m)))

    if len(cells) == 1:
        return integrate.quad(integrand, -6, 8, limit=200)[0]
    g = np.linspace(-5, 7, 601)
    ff = np.meshgrid(g, g, indexing="ij")
    p = np.stack([dens(ff[0], s, 0) * dens(ff[1], s, 1) for s in range(s_n)])
    m = p.mean(0)
    val = np.where(p > 0, p / s_n * np.log(np.maximum(p, 1e-300) / np.maximum(m, 1e-300)), 0)
    return float(np.trapezoid(np.trapezoid(val.sum(0), g, axis=1), g))


def test_information_estimate_matches_integration():
    tb = _tables()
    key = jax.random.PRNGKey(1)
    for cells in ([("lateral", "d2", 0.65)], [("lateral", "none", 0.94)],
                  [("lateral", "d2", 0.65), ("lateral", "d2", 0.94)],
                  [("lateral", "d2", 0.94), ("lateral", "d2", 0.94)]):  # a repeat: fresh F
        est = T.plan_information(tb, cells, key=key, replicates=3000)["lateral"]
        assert est == pytest.approx(_exact_info(cells), abs=0.03), cells
    assert T.plan_information(tb, [], key=key)["lateral"] == 0.0


def test_first_pick_is_the_brute_force_argmax_and_both_directions_are_covered():
    tb = _tables(("lateral", "longitudinal"))
    exact = {(c, k): _exact_info([("lateral", c, k)]) for k in LEVELS for c in CONDS}
    best = max(exact, key=exact.get)
    plan = T.active_plan(None, {}, 3, tables=tb, replicates=64)
    # the first gain is the rule's quadrature under a flat belief: exact, no Monte Carlo
    assert plan.cells[0][1:] == best and plan.gains[0] == pytest.approx(exact[best], abs=2e-3)
    # identical directions: the other's first sweep adds more than a second one here
    assert {plan.cells[0][0], plan.cells[1][0]} == {"lateral", "longitudinal"}
    assert plan.cells[1][1:] == best and plan.gains[1] == pytest.approx(plan.gains[0])
    assert plan.gains[2] < plan.gains[1] and plan.n_samples == 3 * 64
    assert plan.resolved_at is None
    # at most one sweep per cell: the third is another cell
    capped = T.active_plan(None, {}, 3, tables=tb, replicates=64, max_repeats=1)
    assert capped.cells[:2] == plan.cells[:2] and len(set(capped.cells)) == 3


def test_resolved_nodes_repeat_the_picks():
    # nodes 100 sd apart at one cell: one sweep identifies the node, nothing adds more
    means = MEANS.copy()
    means[:, 0, 0] = (0.0, 50.0, 100.0)
    tb = _tables(("lateral", "longitudinal"), means=means, scales=np.full((2, 2), 0.5))
    plan = T.active_plan(None, {}, 3, tables=tb, replicates=64)
    assert {c[1:] for c in plan.cells[:2]} == {("d2", 0.65)} and plan.resolved_at == 2
    assert plan.cells[2] == plan.cells[0] and plan.gains[2] == 0.0
    for d in ("lateral", "longitudinal"):
        assert plan.information[d] == pytest.approx(np.log(3), abs=1e-6)
    assert GAIN_FLOOR < plan.gains[0] <= np.log(3) + 1e-6


@pytest.fixture(scope="module")
def shipped():
    return T.load_default_covariate_model()


COVS = {"thickness_mm": 27.0, "nodule_diameter_mm": 12.0, "speed_mm_s": 25.0,
        "shear_modulus_kpa": None}
BY_DIR = {"lateral": COVS | {"indentation_mm": 25.0},
          "longitudinal": COVS | {"indentation_mm": 4.0}}


def test_node_tables_are_the_zero_shot_nodes(shipped):
    from jaxpalp.grid import Grid
    from models.table import to_table

    tb = T.node_tables(shipped, BY_DIR, stiffnesses=(0.7, 0.9), conditions=("d4", "none"),
                       n_nodes=4, seed=2)
    zs = T.zero_shot(shipped, BY_DIR, n_nodes=4, seed=2)
    grid = Grid((4.0,), (0.7, 0.9), k_detect=0.7)
    for d, nt in tb.items():
        assert nt.weights.shape == (4, 2, 2, 3) and nt.family == "truncnormal"
        np.testing.assert_allclose(nt.weights.sum(-1), 1.0, atol=1e-6)
        draws = zs.fit(d).flat_draws()
        for s in range(4):  # node s = draw s of the zero-shot model, as its own model
            one = FittedModel({d: DirectionFit(zs.fit(d).spec, {k: v[None, s:s + 1] for k, v
                                                                 in draws.items()})}, "x")
            t = to_table(one, grid, d)
            for got, want in ((nt.weights, t.weights), (nt.means, t.means),
                              (nt.scales, t.scales)):
                np.testing.assert_allclose(got[s], np.asarray(want), rtol=1e-5, atol=1e-6)
    # a robust plan's nodes: the latent sd floored at 2 units spreads them further apart
    wide = T.node_tables(shipped, BY_DIR, stiffnesses=(0.7, 0.9), conditions=("d4", "none"),
                         n_nodes=4, seed=2, tau_floor=2.0)
    for d in tb:
        assert np.std(wide[d].means[..., 0], 0).mean() > np.std(tb[d].means[..., 0], 0).mean()


def test_bad_inputs_are_named(shipped):
    tb = _tables()
    for n in (0, -1, True, 2.5):
        with pytest.raises(ValueError, match="n: expected an integer >= 1"):
            T.active_plan(shipped, BY_DIR, n, tables=tb)
    with pytest.raises(ValueError, match="max_repeats: 1 per cell leaves fewer"):
        T.active_plan(shipped, BY_DIR, 5, tables=tb, max_repeats=1)
    with pytest.raises(ValueError, match=r"covariates\.lateral\.thickness: unknown covariate"):
        T.node_tables(shipped, {"lateral": {"thickness": 25.0}, "longitudinal": COVS})
    with pytest.raises(ValueError, match="nodule_diameter_mm: the model needs"):
        T.node_tables(shipped, {k: v for k, v in COVS.items() if k != "nodule_diameter_mm"})
    with pytest.raises(ValueError, match="not a covariate model"):
        T.node_tables(FittedModel(shipped.shape.fits, "svi"), COVS)
    with pytest.raises(TypeError, match="expected a CovariateModel"):
        T.node_tables("cov.nc", COVS)
    with pytest.raises(ValueError, match="tau_floor: expected a fraction >= 0"):
        T.node_tables(shipped, BY_DIR, tau_floor=-0.1)
    with pytest.raises(ValueError, match="conditions: expected distinct names"):
        T.node_tables(shipped, COVS, conditions=("d3",))
    with pytest.raises(ValueError, match=r"cells\[0\]: stiffness 0.8 is not among"):
        T.plan_information(tb, [("lateral", "d2", 0.8)])


def test_plan_from_cells_round_trip_and_bad_cells(tmp_path):
    m = default_map()
    cells = [("lateral", "d2", 0.65), ("longitudinal", "none", 0.94),
             ("lateral", "d2", 0.65), ("longitudinal", "d8", 0.65)]
    plan = plan_from_cells(m, cells, design="active:4", seed=3)
    assert plan.design == "active:4" and len(plan) == 4 and plan.stiffnesses == (0.65, 0.94)
    assert plan.conditions == ("d2", "d8", "none") and plan.n_trials == 2
    assert [s.sequence for s in plan.sweeps] == [0, 1, 2, 3]
    got = sorted((s.direction, s.condition, s.stiffness, s.trial) for s in plan.sweeps)
    assert got == sorted([("lateral", "d2", 0.65, 0), ("lateral", "d2", 0.65, 1),
                          ("longitudinal", "none", 0.94, 0), ("longitudinal", "d8", 0.65, 0)])
    # a condition's lateral sweeps take the paper's shifts in turn (5 mm apart in x, the
    # same target); the order is the seeded permutation of any plan
    lat = sorted((s for s in plan.sweeps if s.direction == "lateral"), key=lambda s: s.trial)
    assert lat[0].target == lat[1].target and lat[0].start_mm[1] == lat[1].start_mm[1]
    assert lat[1].start_mm[0] - lat[0].start_mm[0] == 5.0
    assert plan_from_cells(m, cells, seed=3).design == "cells:4"
    plan.save(tmp_path / "p.json")
    back = load_plan(tmp_path / "p.json")
    assert back == plan and back.fingerprint() == plan.fingerprint()
    doc = plan.to_dict()
    with pytest.raises(ValueError, match=r"plan\.schema: expected 'jaxpalp.calibration_plan'"):
        plan_from_dict(doc | {"schema": "other"})
    bad = json.loads(json.dumps(doc))
    bad["sweeps"][1]["sequence"] = 5
    with pytest.raises(ValueError, match=r"sweeps\[1\]\.sequence: expected 1"):
        plan_from_dict(bad)
    bad["sweeps"][1] = {"sequence": 1}
    with pytest.raises(ValueError, match=r"sweeps\[1\]: expected the fields"):
        plan_from_dict(bad)
    assert doc["schema"] == PLAN_SCHEMA
    with pytest.raises(ValueError, match=r"cells\[0\]\.condition: expected one of"):
        plan_from_cells(m, [("lateral", "d3", 0.65)])
    with pytest.raises(ValueError, match=r"cells\[1\]: expected \(direction, condition"):
        plan_from_cells(m, [("lateral", "d2", 0.65), ("lateral", 0.65)])
    with pytest.raises(ValueError, match=r"cells\[0\]\.stiffness: 0.7 is not among"):
        plan_from_cells(m, [("lateral", "d2", 0.7)], stiffnesses=(0.65, 0.94))
    with pytest.raises(ValueError, match="protocol.stiffness: expected levels in the probe"):
        plan_from_cells(m, [("lateral", "d2", 0.99)])
    with pytest.raises(ValueError, match="cells: expected at least one"):
        plan_from_cells(m, [])


def test_few_shot_cells_takes_the_campaign_rows():
    rng = np.random.default_rng(0)
    p = rng.normal(1.0, 0.1, (2, 2, 5, 3))
    ds = xr.Dataset({"prominence": (("direction", "stiffness", "condition", "trial"), p)},
                    coords={"direction": ["lateral", "longitudinal"],
                            "stiffness": [0.65, 0.94],
                            "condition": ["d2", "d4", "d6", "d8", "none"],
                            "trial": [0, 1, 2],
                            "depth_mm": ("condition", [2.0, 4.0, 6.0, 8.0, np.nan])})
    cells = [("lateral", "d4", 0.94)] * 3 + [("longitudinal", "none", 0.65)]
    cal = T.few_shot_cells(ds, cells, jax.random.PRNGKey(0))
    assert len(cal) == 4 and np.isnan(cal.depth_mm[3]) and cal.depth_mm[0] == 4.0
    # a repeated cell takes each of its trials once
    np.testing.assert_allclose(np.sort(cal.prominence_n[:3]), np.sort(p[0, 1, 1]))
    assert cal.prominence_n[3] in p[1, 0, 4]
    with pytest.raises(ValueError, match=r"cells\[0\]: stiffness 0.8 is not a level"):
        T.few_shot_cells(ds, [("lateral", "d2", 0.8)], jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match=r"cells\[0\]: \('lateral', 'd3'\) is not a cell"):
        T.few_shot_cells(ds, [("lateral", "d3", 0.65)], jax.random.PRNGKey(0))


def test_cli_plan_then_calibrate_on_the_simulated_rig(shipped, tmp_path, capsys):
    from jaxpalp.cli import main
    from jaxpalp.cli import transfer as cli

    m = default_map()
    save_map(m, tmp_path / "map.json")
    src = str(tmp_path / "cov.nc")
    T.save_covariate_model(shipped, src)
    args = argparse.Namespace(
        source=src, new_calibration=None, out=None, phantom=str(tmp_path / "map.json"),
        speed_mm_s=None, lateral_indentation_mm=None, longitudinal_indentation_mm=None,
        modulus_kpa=None, extrapolate=False, nodes=8, method="svi", guide="mvn",
        population=None, seed=0, max_steps=20, num_warmup=5, num_samples=5, num_chains=1,
        name="", plan=6, plan_out=str(tmp_path / "plan.json"), nodes_plan=4,
        stiffness="0.68,0.87")
    assert cli.run(args) == 0
    out = capsys.readouterr().out
    assert "active few-shot plan" in out and "jaxpalp calibrate --plan" in out
    plan = load_plan(tmp_path / "plan.json")
    assert plan.design == "active:6" and len(plan) == 6
    # the covariate model's zero (the paper's): calibrate runs the plan with it
    assert plan.longitudinal_zero == "start"
    log, camp = tmp_path / "log", tmp_path / "new.nc"
    common = ["calibrate", "--plan", str(tmp_path / "plan.json"), "--phantom",
              str(tmp_path / "map.json")]
    assert main([*common, "--rig", "sim", "--sim-model", "table", "--log", str(log),
                 "--out", str(camp), "--no-progress"]) == 0
    capsys.readouterr()
    from jaxpalp.cli.fit import campaign_zero

    assert campaign_zero(camp) == "start"
    assert main([*common, "--protocol", "paper", "--dry-run"]) == 2
    assert "--plan: the saved plan fixes" in capsys.readouterr().err
    assert main(["calibrate", "--log", str(log), "--resume", "--no-progress"]) == 0
    plan_from_cells(m, [("lateral", "d2", 0.68)]).save(tmp_path / "other.json")
    capsys.readouterr()
    assert main(["calibrate", "--log", str(log), "--resume", "--plan",
                 str(tmp_path / "other.json")]) == 2
    assert "--plan: the log" in capsys.readouterr().err
    # what the plan measured is the new calibration of `jaxpalp transfer COV.nc NEW.nc
    # --phantom MAP.json` (few_shot_transfer, tested with the covariate model): its cells
    cal = T.load_new_calibration(camp)
    got = sorted((str(d), "none" if np.isnan(dd) else f"d{int(dd)}", float(k)) for d, k, dd
                 in zip(cal.direction, cal.stiffness_nm_per_rad, cal.depth_mm, strict=True))
    assert got == sorted((s.direction, s.condition, s.stiffness) for s in plan.sweeps)
    with pytest.raises(SystemExit, match="--plan N expects"):
        cli.run(argparse.Namespace(**(vars(args) | {"plan_out": None})))
