"""One process of the two-process jobs of tests/test_distributed.py (run as a script).

``python tests/distributed_worker.py COORDINATOR N ID OUT.npz [episodes|campaign]``: joins
the job, runs the test's episodes through :func:`fitting.distributed.run_batched` (or its
small campaign through :func:`fitting.distributed.campaign`) and, on process 0, saves the
gathered result to OUT.npz.
"""

from __future__ import annotations

import sys


def episodes():
    """The test's controller, episode form, hidden truths and key (one place for both
    sides of the comparison)."""
    import jax

    from jaxpalp import Controller
    from jaxpalp.io import load_synthetic_tables
    from jaxpalp.studies.episodes import protocol_cells, table_episode

    grid, tables, _ = load_synthetic_tables()
    lat, lon = tables["lateral"], tables["longitudinal"]
    ctrl = Controller(grid, lat, lon, max_sweeps=10)
    cells = protocol_cells(grid, n_per_case=4)  # 20 episodes: two shares of 10
    return ctrl, (table_episode, (lat, lon)), cells, jax.random.key(3)


def small_campaign(key):
    """The test's small campaign (three batches of 4 a direction, split 2 + 1) with
    cheap features (the simulator is what is split): {variable: array}."""
    import numpy as np

    from fitting import distributed

    def features(stacked):
        f = np.asarray(stacked.force)
        return {"prominence": f.max(1) - f[:, :100].mean(1), "t_peak_s": f.argmax(1) * 1e-4,
                "x_n_mm": np.asarray(stacked.x).mean(1), "y_n_mm": np.asarray(stacked.y).mean(1),
                "valid": np.ones(f.shape[0])}

    ds = distributed.campaign(
        key, stiffnesses=[0.68, 0.87], conditions=["d2", "none"], n_trials=3,
        protocol_overrides=dict(length_mm=48.0, approach_s=0.1, hold_s=0.1),
        features_fn=features, batch_size=4, progress=False).dataset
    return {v: ds[v].values for v in ("prominence", "t_peak_s", "x_n_mm", "y_n_mm", "valid")}


#: Episodes per compiled call: a share's size, so that one process (two chunks) and each
#: process of two run the same program (the second reads it from the compilation cache).
CHUNK = 10


def main(coordinator: str, n: str, pid: str, out: str, what: str = "episodes") -> int:
    import jax
    import numpy as np

    from fitting import distributed

    distributed.initialize(coordinator, int(n), int(pid))
    if what == "campaign":
        res = small_campaign(jax.random.key(7))
    else:
        ctrl, episode, cells, key = episodes()
        out_, _ = distributed.run_batched(ctrl, cells, key, episode=episode, chunk=CHUNK)
        res = {k: v for k, v in out_._asdict().items() if v is not None}
    if int(pid) == 0:
        np.savez(out, **res)
    distributed.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
