"""Phantom maps: the shipped map, the round trips (file, simulator), and every refusal
naming its field."""

import copy
import json

import numpy as np
import pytest

from jaxpalp.lab.phantom_map import (
    PHANTOM_SCHEMA,
    default_map,
    from_dict,
    from_sim_phantom,
    load_map,
    save_map,
    to_sim_phantom,
)
from jaxpalp.sim.phantom import layer_thickness_mm


@pytest.fixture
def doc():
    return default_map().to_dict()


def test_default_map_is_the_papers_four_depths_and_an_empty_site(doc):
    m = default_map()
    assert doc["schema"] == PHANTOM_SCHEMA and doc["schema_version"] == 1
    assert sorted(n.depth_mm for n in m.nodules) == [2.0, 4.0, 6.0, 8.0]
    assert {n.diameter_mm for n in m.nodules} == {16.0} and m.thickness_mm == 25.0
    assert [s.label for s in m.empty_sites] == ["none"]
    assert m.tissue_id == "sim-ecoflex-00-10"


def test_file_round_trip(tmp_path):
    m = default_map()
    save_map(m, tmp_path / "m.json")
    assert load_map(tmp_path / "m.json") == m


def test_simulated_phantom_has_the_maps_nodules_where_it_says():
    m = default_map()
    ph = to_sim_phantom(m)
    for n in m.nodules:
        # over a nodule's top the silicone is as thick as its depth (the contact model's
        # load-spreading form equals d there; softplus smoothing 0.5 mm, 23 mm margin)
        h = float(layer_thickness_mm(ph, n.x_mm, n.y_mm))
        assert h == pytest.approx(n.depth_mm, abs=1e-4)
    for s in m.empty_sites:
        assert float(layer_thickness_mm(ph, s.x_mm, s.y_mm)) > 24.0
    back = from_sim_phantom(ph, name=m.name, tissue=m.tissue, origin_mm=m.origin_mm,
                            size_mm=m.size_mm, empty_sites=m.empty_sites)
    assert back.nodules == m.nodules and back.empty_sites == m.empty_sites
    assert back.simulation["shear_modulus_kpa"] == m.simulation["shear_modulus_kpa"]


def test_the_surface_is_the_maps_seed_not_the_rigs():
    m = default_map()
    a, b = to_sim_phantom(m), to_sim_phantom(m)
    np.testing.assert_array_equal(a.surface.height_mm, b.surface.height_mm)
    d = m.to_dict()
    d["simulation"]["surface_seed"] = 1
    c = to_sim_phantom(from_dict(d))
    assert not np.array_equal(a.surface.height_mm, c.surface.height_mm)


def _bad(doc, path, value):
    d = copy.deepcopy(doc)
    obj = d
    for k in path[:-1]:
        obj = obj[k]
    if value is KeyError:
        del obj[path[-1]]
    else:
        obj[path[-1]] = value
    return d


@pytest.mark.parametrize(("path", "value", "match"), [
    (("schema_version",), 2, r"phantom\.schema_version: expected 1"),
    (("schema",), "jaxpalp.map", r"phantom\.schema: expected 'jaxpalp.phantom'"),
    (("nodules", 0, "x_mm"), -158.0, r"phantom\.nodules\[0\]: expected the whole nodule"),
    (("nodules", 1, "depth_mm"), 10.0, r"phantom\.nodules\[1\]\.depth_mm: expected depth "
                                       r"\+ diameter <= thickness_mm = 25"),
    (("nodules", 1), {"x_mm": -85.0, "y_mm": 20.0, "depth_mm": 4.0, "label": "d4"},
     r"phantom\.nodules\[1\]: overlaps nodules\[0\]"),
    (("nodules", 2, "y_mm"), float("nan"), r"phantom\.nodules\[2\]\.y_mm: expected a finite"),
    (("nodules", 0, "colour"), "red", r"phantom\.nodules\[0\]\.colour: unknown key"),
    (("nodules", 0, "depth_mm"), KeyError, r"phantom\.nodules\[0\]\.depth_mm: missing"),
    (("empty_sites", 0), {"x_mm": 62.0, "y_mm": 110.0},
     r"phantom\.empty_sites\[0\]: lies .* from nodules\[3\]"),
    (("empty_sites", 0, "label"), "d2", r"label 'd2' names more than one"),
    (("thickness_mm",), -1.0, r"phantom\.thickness_mm: expected a number > 0"),
    (("size_mm",), [10.0], r"phantom\.size_mm: expected \[x, y\]"),
    (("sweep_lines",), [{"target": "d5", "direction": "lateral", "through_mm": [0, 0]}],
     r"phantom\.sweep_lines\[0\]\.target: expected a label"),
    (("sweep_lines",), [{"target": "d2", "direction": "up", "through_mm": [0, 0]}],
     r"phantom\.sweep_lines\[0\]\.direction"),
    (("sweep_lines",), [{"target": "d2", "direction": "lateral", "through_mm": [900, 0]}],
     r"phantom\.sweep_lines\[0\]\.through_mm: expected .* inside"),
    (("simulation", "viscosity"), 1.0, r"phantom\.simulation\.viscosity: unknown key"),
])
def test_bad_maps_are_refused_naming_the_field(doc, path, value, match):
    with pytest.raises(ValueError, match=match):
        from_dict(_bad(doc, path, value))


def test_load_map_names_the_file(tmp_path):
    p = tmp_path / "lab.json"
    p.write_text("{not json")
    with pytest.raises(ValueError, match="lab.json: expected JSON"):
        load_map(p)
    p.write_text(json.dumps({**default_map().to_dict(), "schema_version": 3}))
    with pytest.raises(ValueError, match=r"lab\.json\.schema_version: expected 1, got 3"):
        load_map(p)
    with pytest.raises(FileNotFoundError):
        load_map(tmp_path / "missing.json")
