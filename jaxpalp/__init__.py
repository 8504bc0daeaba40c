"""jaxpalp: JAX-differentiable probabilistic palpation with a variable-stiffness probe.

The core: pure JAX functions on PyTree states. See README.md and DESIGN.md.
"""

from . import belief, policy
from .grid import Grid
from .sensor import MixtureTable

__all__ = ["Grid", "MixtureTable", "belief", "policy"]
__version__ = "0.1.0"
