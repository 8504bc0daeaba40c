"""Batched evaluation across processes (jax.distributed): two local CPU processes on
loopback give the outcome of one process for the same key; bad arguments."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fitting import distributed
from jaxpalp.sim.campaign import share_cells, share_indices

HERE = Path(__file__).resolve().parent


def _job(tmp_path, what: str) -> dict:
    """Run the two-process job of distributed_worker.py; process 0's gathered result."""
    addr = f"127.0.0.1:{distributed.free_port()}"
    env = {**os.environ, "JAX_PLATFORMS": "cpu",
           "PYTHONPATH": os.pathsep.join([str(HERE.parent), os.environ.get("PYTHONPATH", "")])}
    out = tmp_path / f"{what}.npz"
    procs = [subprocess.Popen([sys.executable, str(HERE / "distributed_worker.py"), addr, "2",
                               str(i), str(out), what], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT) for i in range(2)]
    logs = []
    for p in procs:
        try:
            logs.append(p.communicate(timeout=300)[0])
        except subprocess.TimeoutExpired:  # the other one failed: stop both, show why
            for q in procs:
                q.kill()
            logs.append(p.communicate()[0])
    text = "\n".join(b.decode(errors="replace") for b in logs)
    assert all(p.returncode == 0 for p in procs), text[-4000:]
    return dict(np.load(out))


def test_two_processes_equal_one(tmp_path):
    from distributed_worker import CHUNK, episodes

    # one process first: it compiles the program both processes of the job then read
    # from the compilation cache (conftest's JAX_COMPILATION_CACHE_DIR, inherited)
    ctrl, episode, cells, key = episodes()
    ref, _ = distributed.run_batched(ctrl, cells, key, episode=episode, chunk=CHUNK)
    got = _job(tmp_path, "episodes")
    for name, want in ref._asdict().items():
        if want is not None:
            np.testing.assert_array_equal(got[name], want, err_msg=name)
    assert len(set(got["sweeps"].tolist())) > 1  # the episodes differ from one another


@pytest.mark.skipif(os.environ.get("JAXPALP_DISTRIBUTED_CAMPAIGN") != "1",
                    reason="26 s on a quiet 2-core machine, minutes under load (the "
                    "simulator compiles): set JAXPALP_DISTRIBUTED_CAMPAIGN=1")
def test_campaign_two_processes_equal_one(tmp_path):
    import jax
    from distributed_worker import small_campaign

    ref = small_campaign(jax.random.key(7))
    got = _job(tmp_path, "campaign")
    assert bool(ref["valid"].all())
    for name, want in ref.items():
        np.testing.assert_array_equal(got[name], want, err_msg=name)


def test_shares_partition_in_order():
    for n in (0, 1, 7, 25):
        for count in (1, 2, 3, 8):
            parts = [share_indices(n, i, count) for i in range(count)]
            np.testing.assert_array_equal(np.concatenate(parts), np.arange(n))
            assert max(p.size for p in parts) - min(p.size for p in parts) <= 1
            for batch in (1, 4, 125):  # the campaign's shares: whole one-process batches
                cells = [share_cells(n, batch, i, count) for i in range(count)]
                np.testing.assert_array_equal(np.concatenate(cells), np.arange(n))
                assert all(c.size == 0 or c[0] % batch == 0 for c in cells)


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


def test_evaluate_job_options():
    import argparse

    from jaxpalp.cli import evaluate

    p = argparse.ArgumentParser()
    evaluate.add_arguments(p)
    args = p.parse_args(["--reduced", "--rules", "eig", "--seed", "3", "--processes", "2"])
    # what each process of a local job runs: the same options, without the job's own
    assert evaluate._child_argv(args) == ["evaluate", "--rules", "eig", "--reduced",
                                          "--seed", "3"]
    for bad, match in ((["--processes", "0"], "--processes"),
                       (["--processes", "2", "--coordinator", "h:1"], "--processes"),
                       (["--coordinator", "h:1"], "give all three")):
        with pytest.raises(ValueError, match=match):
            evaluate.run(p.parse_args(bad))
