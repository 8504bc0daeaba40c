"""jaxpalp: JAX-differentiable probabilistic palpation with a variable-stiffness probe.

The core: pure JAX functions on PyTree states (no NumPyro, no I/O outside ``jaxpalp.io``).
See README.md and DESIGN.md.
"""

from . import belief, policy, recording, signal
from .controller import (
    Action,
    Controller,
    ControllerState,
    History,
    Result,
    Thresholds,
    run_episode,
    table_sense,
)
from .grid import Grid
from .recording import SweepRecording
from .sensor import MixtureTable

__all__ = [
    "Action",
    "Controller",
    "ControllerState",
    "Grid",
    "History",
    "MixtureTable",
    "Result",
    "SweepRecording",
    "Thresholds",
    "belief",
    "policy",
    "recording",
    "signal",
    "run_episode",
    "table_sense",
]
__version__ = "0.1.0"
