"""Batched evaluation and the simulated campaign across processes and hosts.

JAX's own multi-process runtime (``jax.distributed``): one process per host (or per
device), each on its share of the work, the results gathered so that every process ends
with the whole of it, identical to one process for the same key.

- **Episodes** (:func:`run_batched`): process p runs the block
  ``share_indices(n, p, P)`` of the episodes. Episode i draws its key as
  ``fold_in(key, i)`` with i its *global* index, as :func:`jaxpalp.studies.episodes.run_batched`
  does in one process, so the split changes no episode.
- **Campaign** (:func:`campaign`): process p simulates its block of the batches of every
  direction's flattened (stiffness, condition, trial) cells
  (``jaxpalp.sim.campaign(share=...)``, ``share_cells``: the one-process batches, so the
  features see the same batches); every sweep's key is folded in from its cell, so the
  shares merge into the campaign of one process. The simulated source-phantom library
  of the transfer study is made of such campaigns.
- **Gathering** (:func:`allgather`): the computation itself has no collective; each
  process's result goes to all through
  ``jax.experimental.multihost_utils.process_allgather`` (on CPU over gloo, set by
  :func:`initialize`), as bytes, so no dtype is narrowed on the way.

Command line: ``jaxpalp evaluate --processes N`` starts N local processes on loopback
(:func:`launch_local`); ``--coordinator HOST:PORT --num-processes N --process-id I``
joins a cluster (docs/distributed.md has a SLURM example).
"""

from __future__ import annotations

import functools
import inspect
import os
import pickle
import socket
import subprocess
import sys
from collections.abc import Sequence

import jax
import numpy as np

from jaxpalp.sim.campaign import share_cells, share_indices

#: The ``jax_cpu_collectives_implementation`` :func:`initialize` sets on CPU hosts.
CPU_COLLECTIVES = "gloo"


def initialize(coordinator_address: str, num_processes: int, process_id: int) -> tuple[int, int]:
    """Join (or start, as process 0) a job of ``num_processes`` processes.

    Sets the CPU collectives to gloo first (what :func:`allgather` needs on CPU; GPU
    hosts use their own), then calls ``jax.distributed.initialize``. Must run before
    anything else touches a JAX backend.

    Args:
        coordinator_address: ``HOST:PORT`` of process 0 (the coordinator), reachable
            from every process.
        num_processes: processes in the job (>= 1).
        process_id: this process's index, 0 .. num_processes - 1.

    Returns:
        (process index, process count) as JAX sees them.
    """
    host, sep, port = str(coordinator_address).rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ValueError(f"coordinator_address: expected HOST:PORT, got {coordinator_address!r}")
    if not (isinstance(num_processes, int) and num_processes >= 1):
        raise ValueError(f"num_processes: expected an int >= 1, got {num_processes!r}")
    if not (isinstance(process_id, int) and 0 <= process_id < num_processes):
        raise ValueError(f"process_id: expected an int in [0, {num_processes}), got "
                         f"{process_id!r}")
    jax.config.update("jax_cpu_collectives_implementation", CPU_COLLECTIVES)
    jax.distributed.initialize(coordinator_address, num_processes, process_id)
    return jax.process_index(), jax.process_count()


def shutdown() -> None:
    """Leave the job (a no-op in a single process)."""
    if jax.process_count() > 1:
        jax.distributed.shutdown()


def allgather(obj) -> list:
    """Every process's ``obj`` (any picklable value), in process order, on every process.

    One process: ``[obj]``. Several: the pickled bytes of each, padded to the longest,
    through ``process_allgather`` (a byte array, so no float64 is narrowed to float32).
    """
    if jax.process_count() == 1:
        return [obj]
    from jax.experimental.multihost_utils import process_allgather

    buf = np.frombuffer(pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL), np.uint8)
    sizes = np.asarray(process_allgather(np.asarray([buf.size], np.int32))).reshape(-1)
    padded = np.zeros(int(sizes.max()), np.uint8)
    padded[: buf.size] = buf
    every = np.asarray(process_allgather(padded))
    return [pickle.loads(every[p, : sizes[p]].tobytes()) for p in range(len(sizes))]


@functools.lru_cache(maxsize=16)
def _indexed(builder):
    """The episode of global index ``i``: key ``fold_in(key, i)`` and hidden truth
    ``cells[i]``, as :func:`jaxpalp.studies.episodes.run_batched` gives episode i in one process
    (one builder object per inner builder: one compiled program)."""

    def episode(ctrl, params, _key, i):
        inner, cells, key = params
        return builder(ctrl, inner, jax.random.fold_in(key, i), cells[i])

    return episode


def run_batched(ctrl, cells, key, *, episode, **kwargs):
    """:func:`jaxpalp.studies.episodes.run_batched` over every process of the job.

    Process p runs the episodes ``share_indices(n, p, P)`` (each with its global key),
    sharded over its local devices; the outcomes are gathered in episode order. One
    process runs every episode through the same program (so a job of any size, one
    process included, compiles one program per share size).

    Args:
        ctrl, cells, key, episode, **kwargs: as for :func:`jaxpalp.studies.episodes.run_batched`.

    Returns:
        (outcome of every episode, the same on every process; the final states of this
        process's last chunk).
    """
    from jaxpalp.studies import episodes

    try:
        builder, params = episode
    except (TypeError, ValueError):
        raise ValueError(f"episode: expected (builder, params), got {episode!r}") from None
    cells = np.asarray(cells, np.int32)
    mine = share_indices(cells.size, jax.process_index(), jax.process_count())
    part, states = None, None
    if mine.size:
        part, states = episodes.run_batched(
            ctrl, mine.astype(np.int32), key,
            episode=(_indexed(builder), (params, jax.numpy.asarray(cells), key)), **kwargs)
        depths = np.asarray(ctrl.grid.depths, np.float64)
        own = cells[mine]
        part = part._replace(cell=own, true_depth_mm=np.where(
            own < len(depths), depths[np.minimum(own, len(depths) - 1)], np.nan))
    parts = [p for p in allgather(part) if p is not None]
    merged = type(parts[0])(*(None if a[0] is None else np.concatenate(a)
                              for a in zip(*parts, strict=True)))
    return merged, states


def campaign(key, **kwargs):
    """:func:`jaxpalp.sim.campaign` over every process of the job (same arguments).

    Process p simulates its share of every direction's cells; the per-sweep variables are
    gathered so that every process returns the whole campaign, equal to one process's.

    Args:
        key: PRNG key.
        **kwargs: for :func:`jaxpalp.sim.campaign` (not ``share``; ``keep_raw`` only in
            a single process: the raw recordings are not gathered).

    Returns:
        A ``CampaignResult``.
    """
    from jaxpalp.sim.campaign import campaign as simulate
    from jaxpalp.sim.campaign_io import DATA_VARS

    if "share" in kwargs:
        raise ValueError("campaign: 'share' is set per process here; call "
                         "jaxpalp.sim.campaign for one share")
    n_proc = jax.process_count()
    if n_proc == 1:
        return simulate(key, **kwargs)
    if kwargs.get("keep_raw", 0):
        raise ValueError("campaign: keep_raw needs a single process (raw recordings are "
                         "not gathered across processes)")
    res = simulate(key, share=(jax.process_index(), n_proc), **kwargs)
    ds = res.dataset
    shape = ds["valid"].transpose("direction", "stiffness", "condition", "trial").shape
    owner = np.empty(int(np.prod(shape[1:])), np.int64)
    batch_size = kwargs.get("batch_size", inspect.signature(simulate).parameters[
        "batch_size"].default)
    for p in range(n_proc):
        owner[share_cells(owner.size, batch_size, p, n_proc)] = p
    owner = np.broadcast_to(owner.reshape(shape[1:])[None], shape)
    every = allgather({v: ds[v].transpose(*_DIMS).values for v in DATA_VARS})
    merged = {v: every[0][v].copy() for v in DATA_VARS}
    for p in range(1, n_proc):
        for v in DATA_VARS:
            merged[v][owner == p] = every[p][v][owner == p]
    ds = ds.assign({v: (_DIMS, merged[v], ds[v].attrs) for v in DATA_VARS})
    return res._replace(dataset=ds)


_DIMS = ("direction", "stiffness", "condition", "trial")


def free_port() -> int:
    """A free TCP port on loopback (for a local job's coordinator)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def launch_local(argv: Sequence[str], n_processes: int, *, port: int | None = None,
                 env: dict | None = None, timeout_s: float | None = None) -> int:
    """Run ``jaxpalp <argv>`` as a job of ``n_processes`` local processes on loopback.

    Each process gets ``--coordinator 127.0.0.1:PORT --num-processes N --process-id I``
    appended; the command's own options decide what each one does (``jaxpalp evaluate``
    splits its episodes and campaigns and lets process 0 write the report).

    Args:
        argv: the command's arguments after ``jaxpalp`` (e.g. ``["evaluate", ...]``).
        n_processes: processes to start (>= 1).
        port: the coordinator's port (default: a free one).
        env: environment of the processes (default: this one's).
        timeout_s: kill the job after this long (default: no limit).

    Returns:
        0 if every process exited 0, else the first non-zero exit status.
    """
    if not (isinstance(n_processes, int) and n_processes >= 1):
        raise ValueError(f"processes: expected an int >= 1, got {n_processes!r}")
    addr = f"127.0.0.1:{free_port() if port is None else int(port)}"
    procs = [subprocess.Popen(
        [sys.executable, "-m", "jaxpalp.cli", *argv, "--coordinator", addr,
         "--num-processes", str(n_processes), "--process-id", str(i)],
        env=dict(os.environ if env is None else env)) for i in range(n_processes)]
    codes = []
    try:
        for p in procs:
            codes.append(p.wait(timeout=timeout_s))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    return next((c for c in codes if c), 0)
