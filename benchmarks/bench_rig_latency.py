"""Per-sweep compute latency on the rig: recording in, next action out.

jaxpalp: ``jaxpalp.signal.process`` (Savitzky-Golay, ALS baseline, prominence, tactile
x_n) then ``Controller.step`` (observe + next action + stopping rule, one jitted call), as
:func:`hw.runner.run_session` runs them per sweep (the observation through
:func:`hw.session_state.observation`). Reference: the same step as a lab
would write it in plain numpy / scipy / pybaselines (``tests/hw_reference.scipy_features``:
``scipy.signal.savgol_filter`` + ``pybaselines.whittaker.asls`` on the sweeping period,
then the float64 numpy belief update and min-variance rule of ``bench_decision``).
Same SimRig recordings (10 kHz force, 120 mm at 30 mm/s) for both. Median over repeats.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import numpy as np
from bench_decision import NumpyController
from common import median_time, row

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))


def _recordings():
    from hw.exploration import ExplorationPlan
    from hw.simrig import SimRig
    from jaxpalp.grid import DIRECTIONS

    rig, plan = SimRig(4.0, seed=0), ExplorationPlan()
    out = {}
    for i, d in enumerate(DIRECTIONS):
        rig.set_stiffness(0.68)
        out[d] = rig.sweep(plan.command(i, d, 0.68, 0, (20.0, 60.0)))
    return out


def run(repeats: int = 30) -> dict:
    from hw_reference import scipy_features

    from hw.session_state import observation
    from jaxpalp import Controller
    from jaxpalp.io import load_synthetic_tables
    from jaxpalp.signal import process

    grid, tables, _ = load_synthetic_tables()
    lat, lon = tables["lateral"], tables["longitudinal"]
    ctrl = Controller(grid, lat, lon)  # max_sweeps 30, as in a rig session
    recs = _recordings()
    s0 = ctrl.init()
    a0 = ctrl.next_action(s0)
    s1 = ctrl.observe(s0, a0, 1.0, x=20.0, y=60.0)
    a1 = ctrl.next_action(s1)
    figures = {}
    for d, state, action in (("lateral", s0, a0), ("longitudinal", s1, a1)):
        rec = recs[d]

        def step_jax(rec=rec, state=state, action=action, d=d):
            obs = observation(process(rec), d)
            return jax.block_until_ready(ctrl.step(state, action, *obs))

        ref = NumpyController(lat, lon, "min_variance", grid.k_detect_index)
        code = 0 if d == "lateral" else 1
        k = int(action.stiffness_index)

        def step_ref(rec=rec, ref=ref, code=code, k=k):
            f = scipy_features(rec)
            ref.p_n, ref.p_d = (0.5 if code == 0 else 0.99), np.full(grid.n_depth,
                                                                      1 / grid.n_depth)
            ref.observe(code, k, f.prominence)
            return ref.next_action()

        figures[d] = (median_time(step_jax, repeats=repeats, warmup=3),
                      median_time(step_ref, repeats=repeats, warmup=2))
    t_jax, t_ref = figures["longitudinal"]
    return row("rig per-sweep latency (longitudinal)", t_jax, t_ref,
               "scipy savgol + pybaselines asls + numpy Bayes step", target="<< sweep time (4 s)",
               lateral_jaxpalp_s=figures["lateral"][0], lateral_reference_s=figures["lateral"][1])


if __name__ == "__main__":
    r = run()
    print(f"{r['name']:<40} jaxpalp {r['jaxpalp'] * 1e3:8.2f} ms   reference "
          f"{r['reference'] * 1e3:8.2f} ms   ratio {r['ratio']:5.1f}x")
    print(f"{'rig per-sweep latency (lateral)':<40} jaxpalp {r['lateral_jaxpalp_s'] * 1e3:8.2f} ms"
          f"   reference {r['lateral_reference_s'] * 1e3:8.2f} ms   ratio "
          f"{r['lateral_reference_s'] / r['lateral_jaxpalp_s']:5.1f}x")
