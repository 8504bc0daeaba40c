"""Every notebook runs end to end (reduced sizes: CI=true in the kernel's environment)."""

from __future__ import annotations

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


@pytest.fixture(scope="session")
def jax_cache_dir(tmp_path_factory) -> Path:
    """A persistent XLA compilation cache shared by the notebook kernels of one session.

    Compiling is most of a reduced notebook's time, and some programs are compiled more
    than once although nothing changed: NumPyro traces its sampling loop afresh for every
    NUTS chain, and the notebooks fit the same synthetic campaign. With the cache the
    repeats are read back. It starts empty in every session, so a run is still timed from
    a cold start.
    """
    return tmp_path_factory.mktemp("jax_cache")


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_runs(path, monkeypatch, tmp_path, jax_cache_dir):
    nb = nbformat.read(path, as_version=4)
    for cell in nb.cells:  # committed stripped: no outputs, no execution counts
        if cell.cell_type == "code":
            assert not cell.outputs and cell.execution_count is None, f"{path.name}: outputs"
    monkeypatch.setenv("CI", "true")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(jax_cache_dir))
    monkeypatch.chdir(tmp_path)
    client = NotebookClient(nb, timeout=300, kernel_name="python3",
                            resources={"metadata": {"path": str(path.parent)}})
    client.execute()
