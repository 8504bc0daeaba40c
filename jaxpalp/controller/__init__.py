"""Algorithm 1 of the paper as pure functions over a PyTree state, and the thin class that
holds one configuration (blackjax's init / kernel / class shape).

* :mod:`~jaxpalp.controller.state`: the types (:class:`Thresholds`, :class:`Action`,
  :class:`Result`, :class:`History`, :class:`ControllerState` with its packed columns);
* :mod:`~jaxpalp.controller.likelihood`: both directions' tables stacked
  (:class:`SweepLikelihood`, :func:`sweep_log_lik`);
* :mod:`~jaxpalp.controller.kernel`: the pure functions of Algorithm 1's lines;
* :mod:`~jaxpalp.controller.compiled`: their compiled programs (shared, and a controller's
  own);
* :mod:`~jaxpalp.controller.base`: :class:`Controller`, the configuration and the
  methods the rig loop calls;
* :mod:`~jaxpalp.controller.episode`: :func:`run_episode` (``lax.while_loop``) and
  :func:`table_sense`.
"""

from .base import Controller
from .episode import BLOCK, Sense, run_episode, table_sense, take_sweep
from .likelihood import SweepLikelihood, sweep_likelihood, sweep_log_lik
from .state import (
    DETECTION_DEFAULTS,
    LATERAL,
    LATERAL_RULES,
    LONGITUDINAL,
    RULES,
    Action,
    ControllerState,
    History,
    Result,
    Thresholds,
)

__all__ = [
    "BLOCK",
    "DETECTION_DEFAULTS",
    "LATERAL",
    "LATERAL_RULES",
    "LONGITUDINAL",
    "RULES",
    "Action",
    "Controller",
    "ControllerState",
    "History",
    "Result",
    "Sense",
    "SweepLikelihood",
    "Thresholds",
    "run_episode",
    "sweep_likelihood",
    "sweep_log_lik",
    "table_sense",
    "take_sweep",
]
