"""Calibration plans: the designs' counts and geometry, the seeded order, the rig-time
estimate against the protocol's periods written out, and the refusals."""

import collections

import numpy as np
import pytest

from hw.rig import SweepCommand
from hw.safety import DEFAULT_SAFETY, check_command
from jaxpalp.grid import PAPER_STIFFNESSES
from jaxpalp.lab.calibration_design import make_plan, parse_design
from jaxpalp.lab.phantom_map import default_map, from_dict

MAP = default_map()


@pytest.fixture(scope="module")
def paper():
    return make_plan(MAP, "paper", seed=4)


def test_paper_design_is_3750_sweeps_25_per_cell(paper):
    assert len(paper) == 3750 and paper.counts() == {"lateral": 1875, "longitudinal": 1875}
    cells = collections.Counter((s.direction, s.stiffness, s.condition) for s in paper.sweeps)
    assert len(cells) == 2 * 15 * 5 and set(cells.values()) == {25}
    assert [s.sequence for s in paper.sweeps] == list(range(3750))
    assert len({s.cell() for s in paper.sweeps}) == 3750  # every trial once


def test_paper_geometry_five_shifts_of_5mm_lateral_one_line_longitudinal(paper):
    targets = MAP.targets()
    for s in paper.sweeps:
        x, y, _ = targets[s.target]
        if s.direction == "lateral":
            assert (s.site, s.repeat) == (s.trial // 5, s.trial % 5)
            assert s.start_mm == (x + 5.0 * s.site, y - 60.0)  # centred on the nodule in y
            assert s.indentation_mm == 25.0
        else:
            assert (s.site, s.repeat) == (0, s.trial)
            assert s.start_mm == (x + 60.0, y)  # sweeps along -x through the nodule
            assert s.indentation_mm == 4.0


def test_every_paper_command_is_inside_the_default_safety_limits(paper):
    for s in paper.sweeps:
        check_command(SweepCommand.from_dict(s.command_dict()), DEFAULT_SAFETY)


def test_rig_time_estimate_is_the_periods_plus_overhead(paper):
    # lateral: approach 0.6 + indentation 4.6 + 120 mm / 30 mm/s + hold 1.0 = 10.2 s;
    # longitudinal: 0.6 + 0.6 + 4 + 1.0 = 6.2 s (jaxpalp.sim.protocol's periods)
    assert paper.estimate_s(overhead_s=8.0) == pytest.approx(1875 * (10.2 + 6.2 + 2 * 8.0))
    assert paper.estimate_s(0.0, start=3749) == pytest.approx(
        10.2 if paper.sweeps[-1].direction == "lateral" else 6.2)
    assert "16 h 52 min" in paper.describe(8.0)


def test_order_is_seeded_random_and_blocked_on_request(paper):
    again = make_plan(MAP, "paper", seed=4)
    assert again.fingerprint() == paper.fingerprint()
    other = make_plan(MAP, "paper", seed=5)
    assert other.fingerprint() != paper.fingerprint()
    assert sorted(s.cell() for s in other.sweeps) == sorted(s.cell() for s in paper.sweeps)
    ks = np.asarray([s.stiffness for s in paper.sweeps])
    assert np.count_nonzero(np.diff(ks)) > 3000  # levels interleaved
    blocked = make_plan(MAP, "paper", seed=4, block_by_stiffness=True)
    kb = np.asarray([s.stiffness for s in blocked.sweeps])
    assert np.count_nonzero(np.diff(kb)) == 14  # one run of 250 sweeps per level
    assert not np.all(np.diff(kb) > 0)  # levels in random order, not sorted


def test_few_shot_stratifies_stiffness_over_the_range_in_both_directions():
    p = make_plan(MAP, "few-shot:25", seed=0)
    assert len(p) == 25 and p.counts() == {"lateral": 13, "longitudinal": 12}
    for d in ("lateral", "longitudinal"):
        ks = sorted(s.stiffness for s in p.sweeps if s.direction == d)
        assert len(set(ks)) == len(ks)  # one sweep per level visited
        assert ks[0] == min(PAPER_STIFFNESSES) and ks[-1] == max(PAPER_STIFFNESSES)
        conds = collections.Counter(s.condition for s in p.sweeps if s.direction == d)
        assert set(conds) == {"d2", "d4", "d6", "d8", "none"}
        assert max(conds.values()) - min(conds.values()) <= 1


def test_sparse_plans_cycle_a_conditions_lateral_sweeps_over_the_shifts():
    # the lateral prominence depends on where the nodule lies under the palm: a few-shot
    # plan samples the paper's shifts, its longitudinal sweeps of a condition one line
    from jaxpalp.lab.calibration_design import plan_from_cells

    targets = MAP.targets()
    for p in (make_plan(MAP, "few-shot:50", seed=1),
              plan_from_cells(MAP, [("lateral", "d4", 0.68)] * 7
                              + [("longitudinal", "d4", 0.8)] * 3)):
        for c in {s.condition for s in p.sweeps}:
            lat = sorted((s for s in p.sweeps if s.direction == "lateral"
                          and s.condition == c), key=lambda s: (s.trial, s.stiffness))
            shifts = [(s.target, s.start_mm[0] - targets[s.target][0]) for s in lat]
            assert len(set(shifts)) == min(5, len(lat))  # distinct lines first
            assert {v for _, v in shifts} <= {0.0, 5.0, 10.0, 15.0, 20.0}
            lon = {s.start_mm for s in p.sweeps if s.direction == "longitudinal"
                   and s.condition == c}
            assert len(lon) <= 1
        for s in p.sweeps:
            check_command(SweepCommand.from_dict(s.command_dict()), DEFAULT_SAFETY)


def test_sites_design_spreads_longitudinal_lines_over_the_nodule():
    p = make_plan(MAP, "sites:3,4", stiffnesses=[0.68, 0.8])
    assert len(p) == 2 * 2 * 5 * 12 and p.n_trials == 12
    x, y, _ = MAP.targets()["d4"]
    lines = {(s.site, s.start_mm) for s in p.sweeps
             if s.direction == "longitudinal" and s.condition == "d4"}
    assert sorted(lines) == [(0, (x + 60, y - 3.0)), (1, (x + 60, y)), (2, (x + 60, y + 3.0))]
    assert all(s.trial == 4 * s.site + s.repeat for s in p.sweeps)


def test_map_sweep_lines_are_used_where_listed():
    d = MAP.to_dict()
    d["sweep_lines"] = [{"target": "d2", "direction": "longitudinal", "through_mm": [-91, 14]},
                        {"target": "d2", "direction": "longitudinal", "through_mm": [-89, 17]}]
    p = make_plan(from_dict(d), "sites:2,1", stiffnesses=[0.7], conditions=["d2"])
    starts = sorted(s.start_mm for s in p.sweeps if s.direction == "longitudinal")
    assert starts == [(-31.0, 14.0), (-29.0, 17.0)]
    with pytest.raises(ValueError, match=r"phantom\.sweep_lines: expected at least 3"):
        make_plan(from_dict(d), "sites:3,1", stiffnesses=[0.7], conditions=["d2"])


@pytest.mark.parametrize(("kw", "match"), [
    ({"design": "paper:3"}, r"protocol: expected 'paper', 'few-shot:N'"),
    ({"design": "sites:0,2"}, r"protocol: expected"),
    ({"stiffnesses": [0.6, 0.7]}, r"protocol\.stiffness: expected levels in the probe's "
                                  r"range \[0\.65, 0\.94\] Nm/rad, got \[0\.6\]"),
    ({"stiffnesses": [0.7, 0.7]}, r"protocol\.stiffness: expected distinct"),
    ({"conditions": ["d3"]}, r"protocol\.conditions: expected names from"),
    ({"directions": ["up"]}, r"protocol\.directions"),
    ({"length_mm": -1.0}, r"protocol\.length_mm"),
    ({"design": "sites:8,1"}, r"protocol\.sites: expected at most 7 lateral sites"),
])
def test_bad_protocols_are_refused_naming_the_field(kw, match):
    kw = {"design": "paper", **kw}
    with pytest.raises(ValueError, match=match):
        make_plan(MAP, kw.pop("design"), **kw)


def test_a_condition_the_map_lacks_or_a_sweep_off_the_phantom_is_refused():
    d = MAP.to_dict()
    d["nodules"] = d["nodules"][:2]
    with pytest.raises(ValueError, match=r"protocol\.conditions: 'd6' needs a labelled "
                                         r"nodule 6 mm deep"):
        make_plan(from_dict(d), conditions=["d6"])
    d = MAP.to_dict()
    d["size_mm"] = [360.0, 200.0]  # the d8 / none lateral sweeps would run off the top
    with pytest.raises(ValueError, match=r"phantom: the lateral sweep over .* outside"):
        make_plan(from_dict(d))


def test_parse_design():
    assert parse_design("few-shot:25") == ("few-shot", (25,))
    assert parse_design("sites:4,6") == ("sites", (4, 6))
