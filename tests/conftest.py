"""Test-session set-up: one XLA compilation cache shared by every process of a run.

Most of the suite's time is JAX compiling the same programs again: in each of the two
xdist workers, in every CLI subprocess and in every notebook kernel. A persistent cache
(``JAX_COMPILATION_CACHE_DIR``, read by JAX at import) lets a process read back what another
one compiled. The directory is made empty for each run (so a run is timed from a cold
start, as on a fresh clone) and removed at its end; a directory the caller set is kept.
"""

from __future__ import annotations

import os
import shutil
import tempfile


def pytest_configure(config):
    if "JAX_COMPILATION_CACHE_DIR" not in os.environ:  # the controller process (or no xdist)
        os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="jaxpalp-xla-")
        config._jaxpalp_cache_owner = True


def pytest_unconfigure(config):
    if getattr(config, "_jaxpalp_cache_owner", False):
        shutil.rmtree(os.environ.pop("JAX_COMPILATION_CACHE_DIR"), ignore_errors=True)
