"""jaxpalp: JAX-differentiable probabilistic palpation with a variable-stiffness probe.

The core: pure JAX functions on PyTree states (no NumPyro; it imports none of ``models``,
``fitting``, ``hw``). Layers, each importing only those below it (``tests/test_imports.py``
checks it):

1. the core maths and recordings: grid, mixture families, sensor tables, belief, rules,
   :mod:`jaxpalp.controller`, batched episodes, :mod:`jaxpalp.signal`,
   :mod:`jaxpalp.recording`, :mod:`jaxpalp.io`, and the area survey (:mod:`jaxpalp.survey`:
   its belief, planner and surveyor);
2. :mod:`jaxpalp.sim`: the simulator and its campaigns;
3. :mod:`jaxpalp.lab`: the lab's files (phantom maps, calibration plans and designs);
4. :mod:`jaxpalp.studies`: evaluation studies (batched closed-loop episodes on simulated
   sweeps, their metrics);
5. :mod:`jaxpalp.cli`: the command line, the composition root of every package.

Files are read and written only by :mod:`jaxpalp.io` (sensor-table JSON, the schema
check), :mod:`jaxpalp.recording` (sweep recordings: netCDF, npz, CSV),
:mod:`jaxpalp.sim.campaign_io` (campaign netCDF), :mod:`jaxpalp.lab` (phantom-map and plan
JSON) and the command line (its reports and figures). The rest computes on arrays. See
README.md and docs/design.md.

The names below are loaded on first use, so that ``import jaxpalp.cli`` (``jaxpalp
--help``) does not pay for JAX.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

#: public name -> the module that defines it (relative to this package).
_EXPORTS = {
    "Action": ".controller",
    "Controller": ".controller",
    "ControllerState": ".controller",
    "History": ".controller",
    "Result": ".controller",
    "Thresholds": ".controller",
    "run_episode": ".controller",
    "table_sense": ".controller",
    "run_episodes": ".batch",
    "table_episodes": ".batch",
    "Grid": ".grid",
    "SweepRecording": ".recording",
    "MixtureTable": ".sensor",
}
_SUBMODULES = ("belief", "policy", "recording", "signal")

__all__ = sorted([*_EXPORTS, *_SUBMODULES])
__version__ = "0.1.0"

if TYPE_CHECKING:  # what the lazy loading below provides, for type checkers
    from . import belief, policy, recording, signal  # noqa: F401
    from .batch import run_episodes, table_episodes  # noqa: F401
    from .controller import (  # noqa: F401
        Action,
        Controller,
        ControllerState,
        History,
        Result,
        Thresholds,
        run_episode,
        table_sense,
    )
    from .grid import Grid  # noqa: F401
    from .recording import SweepRecording  # noqa: F401
    from .sensor import MixtureTable  # noqa: F401


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name], __name__), name)
    elif name in _SUBMODULES:
        value = importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
