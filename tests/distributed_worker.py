"""One process of the two-process job of tests/test_distributed.py (run as a script).

``python tests/distributed_worker.py COORDINATOR N ID OUT.npz``: joins the job, runs the
test's episodes through :func:`fitting.distributed.run_batched` and, on process 0,
saves the gathered outcome to OUT.npz.
"""

from __future__ import annotations

import sys


def episodes():
    """The test's controller, episode form, hidden truths and key (one place for both
    sides of the comparison)."""
    import jax

    from jaxpalp import Controller
    from jaxpalp.evaluation import protocol_cells, table_episode
    from jaxpalp.io import load_synthetic_tables

    grid, tables, _ = load_synthetic_tables()
    lat, lon = tables["lateral"], tables["longitudinal"]
    ctrl = Controller(grid, lat, lon, max_sweeps=10)
    cells = protocol_cells(grid, n_per_case=4)  # 20 episodes: two shares of 10
    return ctrl, (table_episode, (lat, lon)), cells, jax.random.key(3)


#: Episodes per compiled call: a share's size, so that one process (two chunks) and each
#: process of two run the same program (the second reads it from the compilation cache).
CHUNK = 10


def main(coordinator: str, n: str, pid: str, out: str) -> int:
    import numpy as np

    from fitting import distributed

    distributed.initialize(coordinator, int(n), int(pid))
    ctrl, episode, cells, key = episodes()
    res, _ = distributed.run_batched(ctrl, cells, key, episode=episode, chunk=CHUNK)
    if int(pid) == 0:
        np.savez(out, **{k: v for k, v in res._asdict().items() if v is not None})
    distributed.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
