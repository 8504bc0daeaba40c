"""Batched evaluation across processes (jax.distributed): two local CPU processes on
loopback give the outcome of one process for the same key; bad arguments."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fitting import distributed
from jaxpalp.sim.campaign import share_indices

HERE = Path(__file__).resolve().parent


def test_two_processes_equal_one(tmp_path):
    from distributed_worker import CHUNK, episodes

    # one process first: it compiles the program both processes of the job then read
    # from the compilation cache (conftest's JAX_COMPILATION_CACHE_DIR, inherited)
    ctrl, episode, cells, key = episodes()
    ref, _ = distributed.run_batched(ctrl, cells, key, episode=episode, chunk=CHUNK)
    addr = f"127.0.0.1:{distributed.free_port()}"
    env = {**os.environ, "JAX_PLATFORMS": "cpu",
           "PYTHONPATH": os.pathsep.join([str(HERE.parent), os.environ.get("PYTHONPATH", "")])}
    out = tmp_path / "gathered.npz"
    procs = [subprocess.Popen([sys.executable, str(HERE / "distributed_worker.py"), addr, "2",
                               str(i), str(out)], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT) for i in range(2)]
    logs = [p.communicate(timeout=120)[0].decode(errors="replace") for p in procs]
    assert all(p.returncode == 0 for p in procs), "\n".join(logs)[-3000:]
    got = np.load(out)
    for name, want in ref._asdict().items():
        if want is not None:
            np.testing.assert_array_equal(got[name], want, err_msg=name)
    assert len(set(got["sweeps"].tolist())) > 1  # the episodes differ from one another


def test_shares_partition_in_order():
    for n in (0, 1, 7, 25):
        for count in (1, 2, 3, 8):
            parts = [share_indices(n, i, count) for i in range(count)]
            np.testing.assert_array_equal(np.concatenate(parts), np.arange(n))
            assert max(p.size for p in parts) - min(p.size for p in parts) <= 1


@pytest.mark.parametrize("args, match", [
    (("127.0.0.1", 2, 0), "HOST:PORT"),
    (("127.0.0.1:x", 2, 0), "HOST:PORT"),
    (("127.0.0.1:1234", 0, 0), "num_processes"),
    (("127.0.0.1:1234", 2, 2), "process_id"),
])
def test_bad_initialize(args, match):
    with pytest.raises(ValueError, match=match):
        distributed.initialize(*args)


def test_bad_shares():
    with pytest.raises(ValueError, match="share"):
        share_indices(5, 2, 2)
    with pytest.raises(ValueError, match="share"):
        distributed.campaign(None, share=(0, 2))
    with pytest.raises(ValueError, match="processes"):
        distributed.launch_local(["evaluate"], 0)
