"""The command-line package: a fast ``--help``, optional extras, the shared table loader,
the text summaries, and the evaluation report written from a (small) study."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).parent.parent


def _python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)


def test_help_lists_every_subcommand_without_loading_jax_or_the_packages():
    r = _python(
        """
        import contextlib, io, sys
        from jaxpalp.cli import main
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            try:
                main(["--help"])
            except SystemExit as e:
                assert e.code == 0, e.code
        heavy = sorted({m.split(".")[0] for m in sys.modules}
                       & {"jax", "numpy", "models", "fitting", "hw", "matplotlib", "zmq"})
        print("HEAVY", heavy)
        print(out.getvalue())
        """
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert "HEAVY []" in r.stdout
    for name in ("demo", "fit", "palpate", "rig-server", "transfer", "evaluate",
                 "make-default", "calibrate", "process", "view", "export"):
        assert f"    {name}" in r.stdout


def test_full_parser_keeps_every_subcommand_and_its_flags():
    from jaxpalp.cli import build_parser

    p = build_parser()
    args = p.parse_args(["palpate", "--rig", "zmq:tcp://x:1", "--log", "d", "--rule", "eig",
                         "--watchdog", "3"])
    assert (args.rig, args.rule, args.watchdog, args.sim_model) == ("zmq:tcp://x:1", "eig", 3.0,
                                                                    "physics")
    args = p.parse_args(["make-default", "c.nc", "--method", "nuts"])
    assert (args.campaign, args.method, args.family) == ("c.nc", "nuts", "truncnormal")
    with pytest.raises(SystemExit):
        p.parse_args(["fit", "c.csv", "--out", "m.nc", "--family", "cauchy"])


def test_libraries_import_without_matplotlib_or_zmq():
    r = _python(
        """
        import sys
        import jaxpalp, jaxpalp.studies.episodes, jaxpalp.summary, jaxpalp.cli
        import models, hw
        print("LOADED", sorted({m.split(".")[0] for m in sys.modules} & {"matplotlib", "zmq"}))
        """
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert "LOADED []" in r.stdout


def test_fitting_imports_without_matplotlib():
    r = _python(
        """
        import sys
        import fitting
        print("LOADED", sorted({m.split(".")[0] for m in sys.modules} & {"matplotlib", "zmq"}))
        """
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert "LOADED []" in r.stdout


def test_a_missing_extra_names_the_pip_install(tmp_path):
    r = _python(
        f"""
        import sys
        sys.modules["matplotlib"] = None  # as if the plot extra were not installed
        sys.modules["zmq"] = None  # nor the rig extra
        from jaxpalp.cli import main
        from jaxpalp.cli.report import plot_palpations
        from jaxpalp.extras import MissingExtraError
        try:
            plot_palpations([], [2.0], {str(tmp_path / "x.png")!r}, "t")
        except MissingExtraError as e:
            print("PLOT", e)
        print("SERVER", main(["rig-server", "--sim-model", "table"]))
        print("CLIENT", main(["palpate", "--rig", "zmq:tcp://127.0.0.1:1", "--sim-model",
                              "table", "--log", {str(tmp_path / "log")!r}]))
        """
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert "PLOT matplotlib is not installed" in r.stdout and "jaxpalp[plot]" in r.stdout
    assert "SERVER 2" in r.stdout and "CLIENT 2" in r.stdout
    assert r.stderr.count("pip install 'jaxpalp[rig]'") == 2
    assert "jaxpalp rig-server: error: zmq is not installed" in r.stderr


def test_import_extra_refuses_an_unknown_extra():
    from jaxpalp.extras import import_extra

    assert import_extra("json", "plot").dumps([1]) == "[1]"
    msg = "extra: expected one of \\('plot', 'rig', 'mcap', .*\\), got 'gpu'"
    with pytest.raises(ValueError, match=msg):
        import_extra("json", "gpu")


def test_load_tables_sources():
    from importlib import resources

    import models
    from jaxpalp import Grid
    from jaxpalp.cli.tables import load_tables
    from jaxpalp.io import load_synthetic_tables

    fitted = load_tables("fitted")
    assert fitted.source == {"source": "models.default_tables"} and "SIMULATED" in fitted.label
    assert fitted.grid == Grid.paper()
    path = str(resources.files("models") / "data" / models.DEFAULT_MODEL)
    from_file = load_tables("synthetic", model_path=path)  # the file wins over ``which``
    assert from_file.source == {"source": "model", "path": path}
    for d in ("lateral", "longitudinal"):
        np.testing.assert_allclose(np.asarray(from_file.tables[d].means),
                                   np.asarray(fitted.tables[d].means), rtol=1e-6)
    synthetic = load_tables("synthetic")
    _, ref, _ = load_synthetic_tables()
    np.testing.assert_array_equal(np.asarray(synthetic.tables["lateral"].weights),
                                  np.asarray(ref["lateral"].weights))
    assert synthetic.source == {"source": "synthetic"} and "SYNTHETIC" in synthetic.label
    with pytest.raises(ValueError, match="--tables: expected 'fitted' or 'synthetic', got 'kde'"):
        load_tables("kde")


ROW = dict(sweep=3, direction="longitudinal", stiffness_nm_per_rad=0.8557, prominence_n=0.41234,
           p_nodule=0.999991, max_p_depth=0.73456, info_gain_nats=0.0213, valid=False,
           x_n_mm=21.26, y_n_mm=float("nan"), compute_s=0.00347)


def test_sweep_table_lines():
    from jaxpalp.summary import format_result, format_sweep_row, format_sweeps, sweep_header

    assert sweep_header() == "sweep direction    K Nm/rad      F N      P(N) max P(d)  IG nats"
    assert sweep_header(measured=True) == sweep_header() + "  x_n mm  y_n mm     ms"
    line = "    3 longitudinal     0.86    0.412   0.99999    0.735    0.021"
    assert format_sweep_row(ROW) == line + "  (rejected)"
    assert format_sweep_row(ROW, measured=True) == line + "    21.3       -    3.5  (rejected)"
    ok = {**ROW, "valid": True, "y_n_mm": None}
    assert format_sweep_row(ok, measured=True) == line + "    21.3       -    3.5"
    found = dict(detected=True, p_nodule=0.999991, x_mm=20.04, y_mm=None, depth_mm=4.123,
                 max_p_depth=0.734, sweeps=5)
    assert format_result(found) == ("-> nodule detected (P(N) = 0.99999), depth 4.12 mm "
                                    "(max P(d) = 0.73), 5 sweeps")
    assert format_result({**found, "y_mm": 60.0}).startswith(
        "-> nodule detected (P(N) = 0.99999) at (x, y) = (20.0, 60.0) mm, depth")
    assert format_result({**found, "detected": False, "p_nodule": 0.01}) == (
        "-> no nodule (P(N) = 0.01000), 5 sweeps")
    assert format_sweeps([ok], found, "t").splitlines() == [
        "== t ==", sweep_header(), line, format_result(found)]


def test_summary_rows_of_a_palpation_against_its_history():
    import jax

    from jaxpalp import Controller, run_episode, table_sense
    from jaxpalp.io import load_synthetic_tables
    from jaxpalp.summary import result_dict, sweep_rows

    grid, t, _ = load_synthetic_tables()
    ctrl = Controller(grid, t["lateral"], t["longitudinal"], max_sweeps=6)
    cell = grid.depth_index(4.0)
    state = run_episode(ctrl, table_sense(t["lateral"], t["longitudinal"], cell, 20.0, 60.0),
                        jax.random.key(2))
    rows, res = sweep_rows(ctrl, state), result_dict(ctrl, state)
    h = state.history
    n = int(state.sweeps)
    assert len(rows) == n == res["sweeps"] and rows[0]["direction"] == "lateral"
    logit = np.asarray(h.logit_nodule[:n], np.float64)
    np.testing.assert_allclose([r["p_nodule"] for r in rows], 1 / (1 + np.exp(-logit)),
                               rtol=1e-12)
    p_d = np.exp(np.asarray(h.log_p_depth[:n], np.float64))
    np.testing.assert_allclose([r["p_depth"] for r in rows], p_d, rtol=1e-12)
    assert rows[-1]["max_p_depth"] == pytest.approx(res["max_p_depth"], rel=1e-6)
    assert [r["stiffness_nm_per_rad"] for r in rows] == [
        float(grid.stiffnesses[i]) for i in np.asarray(h.stiffness_index[:n])]
    assert res["detected"] == (res["p_nodule"] >= 0.8)
    assert res["x_mm"] == pytest.approx(20.0) and res["y_mm"] == pytest.approx(60.0)


def _held_out_campaign(grid, tables, n_trial=6, seed=0):
    """A held-out campaign Dataset sampled from sensor tables (the cases' conditions)."""
    import xarray as xr

    rng = np.random.default_rng(seed)
    cells = [grid.depth_index(d) for d in (2.0, 4.0, 6.0, 8.0)] + [grid.n_depth]
    prom = np.empty((2, grid.n_stiffness, len(cells), n_trial))
    for i, d in enumerate(("lateral", "longitudinal")):
        w = np.asarray(tables[d].weights, np.float64)
        m, s = np.asarray(tables[d].means), np.asarray(tables[d].scales)
        for k in range(grid.n_stiffness):
            for c, cell in enumerate(cells):
                comp = rng.choice(w.shape[-1], n_trial, p=w[k, cell] / w[k, cell].sum())
                prom[i, k, c] = np.maximum(rng.normal(m[k, cell, comp], s[k, cell, comp]), 0)
    return xr.Dataset(
        {"prominence": (("direction", "stiffness", "condition", "trial"), prom)},
        coords={"direction": ["lateral", "longitudinal"], "stiffness": grid.stiffnesses,
                "condition": ["d2", "d4", "d6", "d8", "none"]},
    )


def test_evaluation_report_of_a_small_study(tmp_path):
    import models
    from fitting.policy_study import EvalConfig, run_study
    from jaxpalp import Grid
    from jaxpalp.cli.evaluate import write_report

    grid = Grid.paper()
    test_ds = _held_out_campaign(grid, models.default_tables(grid))
    cfg = EvalConfig(episodes_per_case=8, rules=("min_variance",), likelihoods=("mixture",),
                     threshold_sweep=False, trace_episodes_per_case=0)
    study = run_study(models.load_default(), None, 0, test_ds, 1, cfg, machine="test box",
                      model_name="shipped")
    overall = study.results["prominence"]["mixture/min_variance"]["overall"]
    assert overall["episodes"] == 32 and set(study.palpations) == {"min_variance"}
    assert [p[0] for p in study.palpations["min_variance"]] == [2.0, 4.0, 6.0, 8.0]
    written = write_report(study, tmp_path / "out")
    assert written["figures"] == ["fig14_min_variance.png"]
    assert (tmp_path / "out" / "fig14_min_variance.png").stat().st_size > 10_000
    doc = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert doc["meta"]["machine"] == "test box" and doc["figures"] == written["figures"]
    assert doc["prominence"]["mixture/min_variance"]["overall"] == pytest.approx(overall)
    md = (tmp_path / "out" / "report.md").read_text()
    assert "| mixture | min_variance | " + f"{overall['detection_rate']:.3f} |" in md
    assert "## Per case: mixture/min_variance" in md and "| no nodule | 8 |" in md
    assert "![fig14_min_variance.png](fig14_min_variance.png)" in md
    assert "Trace level" not in md and "trade-off" not in md


def test_report_markdown_of_trace_and_tradeoff_sections():
    from jaxpalp.cli.report import markdown_report, trace_markdown

    s = {"overall": {"detection_rate": 1.0, "false_positive_rate": 0.0, "depth_rmse_mm": 0.25,
                     "depth_max_abs_error_mm": float("nan"), "xy_rmse_mm": 1.5,
                     "localised_rate": 1.0, "sweeps_median": 5.0, "sweeps_min": 3,
                     "sweeps_max": 9}}
    trace = {"episodes_per_case": 2, "summaries": {"eig": s}}  # older results: no designs
    assert trace_markdown(trace).splitlines()[-1] == (
        "| calibrated | eig | 1.000 | 0.000 | 0.250 | – | – | – | 1.500 | 1.000 | 5.0 (3-9) |")
    u = {"overall": {**s["overall"], "coverage_50": 0.5, "coverage_90": 0.875},
         "bins": [{"case": "[3, 4) mm", "episodes": 4, "detection_rate": 1.0,
                   "depth_rmse_mm": 0.4, "depth_max_abs_error_mm": 0.7, "coverage_50": 0.25,
                   "coverage_90": 0.75}, {"case": "[4, 5) mm", "episodes": 0}],
         "reliability": [{"p_lo": 0.9, "p_hi": 1.0, "episodes": 5, "p_nodule_mean": 0.99,
                          "nodule_rate": 0.8}]}
    md_u = trace_markdown({"episodes_per_case": 2, "designs": {"uniform": {"eig": u}}})
    assert "| uniform | eig | 1.000 | 0.000 | 0.250 | – | 0.500 | 0.875 | 1.500 |" in md_u
    assert "| [3, 4) mm | eig | 4 | 1.000 | 0.400 | 0.700 | 0.250 | 0.750 |" in md_u
    assert "[4, 5)" not in md_u and "| [0.9, 1.0] | eig | 5 | 0.990 | 0.800 |" in md_u
    parts = {"overall": {**s["overall"], "x_rmse_mm": 0.3, "y_rmse_mm": 1.47}}
    assert "| 0.300 / 1.470 / 1.500 |" in trace_markdown(
        {"episodes_per_case": 2, "designs": {"uniform": {"eig": parts}}})
    results = {"meta": {"date": "2020-01-01", "machine": "m", "episodes_per_case": 2,
                        "test_seed": 1, "train_seed": 0, "thresholds": [0.8, 0.7, 0.02],
                        "model": "x"},
               "prominence": {"kde/eig": s}, "trace": trace, "skipped": ["kde/fixed"],
               "tradeoff": [{"p_depth": 0.5, "info_gain": 0.02, "depth_rmse_mm": 0.3,
                             "sweeps_median": 4.0, "detection_rate": 1.0}]}
    md = markdown_report(results)
    assert "| kde | eig | 1.000 | 0.0000 | – | – | 0.250 | – | 5.0 (3-9) | – |" in md
    assert "Per case" not in md and "Not run: kde/fixed" in md
    assert "2 episodes per case (the uniform design" in md
    assert "which exists only there" in md
    assert "| 0.5 | 0.02 | 0.300 | 4.0 | 1.000 |" in md and "![trade-off](tradeoff.png)" in md
    only = markdown_report({**results, "meta": {**results["meta"], "trace_only": True},
                            "prominence": {}, "tradeoff": None, "skipped": None})
    assert "Trace level only" in only and "## Overall" not in only and "Episodes per" not in only
    assert "Representative palpations" not in only  # no figures without the prominence level
    assert "Lateral sweeps at" not in md  # results that do not name the detection options
    named = markdown_report({**results, "meta": {**results["meta"], "lateral_rule": "info",
                                                 "ambiguous_sweeps": 1}})
    assert ("Lateral sweeps at the stiffness of most information about the nodule's "
            "presence; the information-gain stop waived for up to 1 sweep while") in named
