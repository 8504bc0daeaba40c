"""``jaxpalp calibrate --rig sim`` and ``jaxpalp.sim.campaign`` measure the same thing.

The two paths share the physics simulator and the signal pipeline but nothing else: the
campaign vmaps the simulator over cells, each cell on its own one-nodule phantom at its own
site; the calibration drives :class:`hw.simrig.SimRig` on the shipped phantom map (all
nodules on one phantom) command by command through the run log, the safety checks and
``campaign_from_log``. On a flat surface (its unevenness is a per-site effect, which the map
cannot sample: one site per condition) the per-cell prominence distributions must agree.

Reduced to what decides depth (longitudinal sweeps, two depths and no nodule, one
stiffness, a 48 mm line) so that it compiles two simulator programs and one pipeline
program; ``benchmarks/calibrate_vs_campaign.py`` runs the full comparison (both directions,
every condition, 25 trials, Mann-Whitney per cell).
"""

from __future__ import annotations

import jax
import numpy as np
import pytest
from scipy.stats import mannwhitneyu

from hw.calibrate import campaign_from_log, run_calibration, sweep_features
from hw.simrig import SimRig
from jaxpalp.lab.calibration_design import make_plan
from jaxpalp.lab.phantom_map import default_map, from_dict, to_sim_phantom
from jaxpalp.sim.campaign import campaign, unstack

K = 0.80
CONDITIONS = ("d2", "d6", "none")
TRIALS = 8
LENGTH_MM = 48.0


def per_recording_features(stacked):
    """The calibration's features (``hw.calibrate.sweep_features``: ``jaxpalp.signal.process``
    on one recording) for each sweep of a campaign batch, so both paths reduce alike."""
    n = stacked.force.shape[0]
    rows = [sweep_features(unstack(stacked, i))["features"] for i in range(n)]
    prom = np.array([np.nan if r["prominence"] is None else r["prominence"] for r in rows])
    out = {k: np.array([np.nan if r[k] is None else r[k] for r in rows], float)
           for k in ("t_peak_s", "x_n_mm", "y_n_mm")}
    return {"prominence": prom, **out, "valid": np.isfinite(prom).astype(float)}


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    doc = default_map().to_dict()
    doc["simulation"]["surface_rms_mm"] = 0.0
    m = from_dict(doc)
    plan = make_plan(m, f"sites:1,{TRIALS}", stiffnesses=[K], conditions=CONDITIONS,
                     directions=["longitudinal"], length_mm=LENGTH_MM, seed=1)
    log = tmp_path_factory.mktemp("calibration") / "log"
    run_calibration(SimRig(seed=11, model="physics", phantom=to_sim_phantom(m)), plan, log,
                    phantom=m, progress=False)
    cal = campaign_from_log(log)
    sim = campaign(jax.random.key(5), stiffnesses=[K], conditions=CONDITIONS, n_trials=TRIALS,
                   directions=["longitudinal"], protocol_overrides={"length_mm": LENGTH_MM},
                   surface_overrides={"rms_mm": 0.0}, features_fn=per_recording_features,
                   batch_size=TRIALS, progress=False).dataset
    return cal, sim


def cell(ds, c):
    x = ds.prominence.sel(direction="longitudinal", stiffness=K, condition=c).values
    return x[np.isfinite(x)]


def test_both_paths_fill_every_cell(both):
    for ds in both:
        for c in CONDITIONS:
            assert cell(ds, c).size == TRIALS, c


@pytest.mark.parametrize("c", CONDITIONS[:2])
def test_per_cell_medians_and_spreads_agree(both, c):
    a, b = (cell(ds, c) for ds in both)
    # medians within 3 % (flat surface: sensor noise only, ~1 % sd per sweep)
    assert abs(np.median(a) / np.median(b) - 1) < 0.03, (np.median(a), np.median(b))
    # spreads of the same order: the ratio of the sds within a factor 3 (8 vs 8 sweeps)
    ratio = a.std(ddof=1) / b.std(ddof=1)
    assert 1 / 3 < ratio < 3, ratio
    assert mannwhitneyu(a, b).pvalue > 0.001
    # and the depths stay apart on both paths: the cell differences match within 10 %
    far = {ds_i: np.median(cell(ds, "d2")) - np.median(cell(ds, "d6"))
           for ds_i, ds in enumerate(both)}
    assert abs(far[0] / far[1] - 1) < 0.10, far


def test_no_nodule_reads_near_zero_on_both_paths(both):
    nodule = min(np.median(cell(ds, "d6")) for ds in both)
    for ds in both:
        assert np.median(cell(ds, "none")) < 0.1 * nodule
