"""hw: the rig side of jaxpalp.

The :class:`~hw.rig.Rig` protocol and its implementations (:class:`~hw.simrig.SimRig`,
:class:`~hw.replay.ReplayRig`, :class:`~hw.zmq_client.ZmqRig` with the reference server
:mod:`hw.zmq_server`), the online runner :func:`~hw.runner.run_session` /
:func:`~hw.runner.resume`, crash-safe run logs (:mod:`hw.runlog`) and safety limits.
Imports only :mod:`jaxpalp` (and, from the CLI, :mod:`models`).
"""

from .plan import ExplorationPlan
from .rig import (
    Rig,
    RigError,
    RigProtocolError,
    RigStatus,
    RigTimeout,
    SafetyAbort,
    SafetyLimits,
    SweepCommand,
)
from .runlog import RunLog, RunLogWarning, read_log
from .runner import SessionResult, resume, run_session
from .simrig import SimRig

__all__ = [
    "ExplorationPlan",
    "Rig",
    "RigError",
    "RigProtocolError",
    "RigStatus",
    "RigTimeout",
    "RunLog",
    "RunLogWarning",
    "SafetyAbort",
    "SafetyLimits",
    "SessionResult",
    "SimRig",
    "SweepCommand",
    "read_log",
    "resume",
    "run_session",
]
