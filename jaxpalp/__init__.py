"""jaxpalp: JAX-differentiable probabilistic palpation with a variable-stiffness probe.

The core: pure JAX functions on PyTree states (no NumPyro, no I/O outside ``jaxpalp.io``).
See README.md and DESIGN.md.
"""

from . import belief, policy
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
from .sensor import MixtureTable

__all__ = [
    "Action",
    "Controller",
    "ControllerState",
    "Grid",
    "History",
    "MixtureTable",
    "Result",
    "Thresholds",
    "belief",
    "policy",
    "run_episode",
    "table_sense",
]
__version__ = "0.1.0"
