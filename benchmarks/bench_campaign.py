"""Benchmark: the paper's full simulated calibration campaign (3,750 raw sweeps).

Times, in one process: (a) the simulator alone (all raw sweeps, compile included and
excluded), and (b) the whole campaign with features. Reference figure for scale: the
paper's 2D FE simulation of its longitudinal configurations took about 27 h on 16 cores.

Features: the signal pipeline (``jaxpalp.signal.process``, batched) when it is present;
otherwise the provisional scipy / pybaselines prominence of
``benchmarks/check_calibration.py`` (flagged in the output).

Usage: ``.venv/bin/python benchmarks/bench_campaign.py [--out campaign.nc] [--trials N]``
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax
import numpy as np

sys.path.insert(0, os.path.dirname(__file__))


def _features():
    from jaxpalp import signal as sig

    if hasattr(sig, "process"):
        return None, "jaxpalp.signal"
    from check_calibration import provisional_features

    return provisional_features, "provisional (scipy savgol + pybaselines asls)"


def run(n_trials: int = 25, out: str | None = None, seed: int = 0) -> dict:
    from jaxpalp.sim import campaign, save_campaign

    features_fn, features_name = _features()
    key = jax.random.PRNGKey(seed)

    def sim_only(stacked):
        n = stacked.force.shape[0]
        return {"prominence": np.zeros(n), "t_peak_s": np.zeros(n), "x_n_mm": np.zeros(n),
                "y_n_mm": np.zeros(n), "valid": np.ones(n)}

    t0 = time.perf_counter()
    campaign(key, n_trials=n_trials, features_fn=sim_only, progress=False, batch_size=375)
    t_sim_cold = time.perf_counter() - t0
    print(f"simulate, compile included: {t_sim_cold:.1f} s", flush=True)
    t0 = time.perf_counter()
    campaign(key, n_trials=n_trials, features_fn=sim_only, progress=False, batch_size=375)
    t_sim_warm = time.perf_counter() - t0
    print(f"simulate, warm: {t_sim_warm:.1f} s", flush=True)
    t0 = time.perf_counter()
    res = campaign(key, n_trials=n_trials, features_fn=features_fn, progress=False,
                   batch_size=375)
    t_full = time.perf_counter() - t0
    if out:
        save_campaign(res.dataset, out)
    n = int(res.dataset.prominence.size)
    return {
        "n_sweeps": n,
        "simulate_cold_s": t_sim_cold,
        "simulate_warm_s": t_sim_warm,
        "campaign_warm_with_features_s": t_full,
        "features": features_name,
        "per_sweep_ms_warm": 1e3 * t_sim_warm / n,
        "paper_fe_reference_s": 27 * 3600.0,
        "speedup_vs_fe_wall": 27 * 3600.0 / t_full,
        "load_average_1min": os.getloadavg()[0],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=25)
    ap.add_argument("--out", default=None, help="save the campaign Dataset (netCDF)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    r = run(args.trials, args.out, args.seed)
    for k, v in r.items():
        print(f"{k:32s} {v:.3f}" if isinstance(v, float) else f"{k:32s} {v}")


if __name__ == "__main__":
    main()
