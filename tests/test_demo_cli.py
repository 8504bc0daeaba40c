"""The demo and the CLI entry point."""

import json

import numpy as np
import pytest

from jaxpalp import Grid
from jaxpalp.cli import main
from jaxpalp.io import load_synthetic_tables, load_tables, save_tables
from jaxpalp.synthetic import synthetic_table


def test_demo_json_and_plot(tmp_path, capsys):
    png = tmp_path / "fig14.png"
    args = ["demo", "--tables", "synthetic", "--sensing", "table", "--json", "--plot", str(png)]
    assert main(args) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["tables"] == "synthetic" and doc["rule"] == "min_variance"
    eps = doc["episodes"]
    assert [e["true_depth_mm"] for e in eps] == [2.0, 4.0, 6.0, 8.0, None]
    for e in eps:
        r = e["result"]
        assert r["sweeps"] == len(e["sweeps"]) >= 1
        assert e["sweeps"][0]["direction"] == "lateral"
        assert e["sweeps"][0]["stiffness_nm_per_rad"] == 0.68
        if e["true_depth_mm"] is None:
            assert not r["detected"] and r["x_mm"] is None
        else:
            assert r["detected"] and abs(r["depth_mm"] - e["true_depth_mm"]) < 1.0
            assert r["x_mm"] == 20.0 and r["y_mm"] == 60.0
            assert all(s["direction"] == "longitudinal" for s in e["sweeps"][1:])
    assert png.stat().st_size > 10_000


def test_demo_table_output(capsys):
    assert main(["demo", "--rule", "eig", "--seed", "3", "--tables", "synthetic",
                 "--sensing", "table"]) == 0
    out = capsys.readouterr().out
    assert "SYNTHETIC" in out and out.count("== nodule at") == 4 and "== no nodule ==" in out
    assert "-> nodule detected" in out and "-> no nodule" in out


def test_cli_rejects_unknown_rule_and_sensing():
    with pytest.raises(SystemExit):
        main(["demo", "--rule", "greedy"])
    with pytest.raises(SystemExit):
        main(["demo", "--sensing", "dream"])


def test_shipped_synthetic_tables_are_the_generator_output(tmp_path):
    grid, tables, meta = load_synthetic_tables()
    assert meta["synthetic"] is True and "synthetic" in meta["name"]
    assert grid == Grid.paper()
    for d in ("lateral", "longitudinal"):
        ref = synthetic_table(grid, d)
        for a, b in zip((tables[d].weights, tables[d].means, tables[d].scales),
                        (ref.weights, ref.means, ref.scales), strict=True):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6)
    # round trip, and a clear error for another schema version or a corrupt file
    path = tmp_path / "t.json"
    save_tables(path, grid, tables, name="x", synthetic=True)
    g2, t2, _ = load_tables(path)
    assert g2 == grid and t2["lateral"].family == "normal"
    doc = json.loads(path.read_text())
    doc["schema_version"] = 99
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="schema_version: expected 1, got 99"):
        load_tables(path)
    path.write_text(json.dumps({**doc, "schema": "jaxpalp.population"}))
    with pytest.raises(ValueError, match="schema: expected 'jaxpalp.sensor_tables', got "
                                         "'jaxpalp.population'"):
        load_tables(path)
    path.write_text("[1, 2]")
    with pytest.raises(ValueError, match="expected a JSON object, got list"):
        load_tables(path)
    path.write_text("{not json")
    with pytest.raises(ValueError, match="invalid JSON"):
        load_tables(path)
