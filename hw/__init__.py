"""hw: the rig side of jaxpalp (a library; its commands live in the CLI package).

Modules:

* :mod:`hw.rig`: the :class:`Rig` protocol, :class:`SweepCommand`, :class:`RigStatus`.
* :mod:`hw.errors`: :class:`RigError` and its subclasses :class:`RigTimeout`,
  :class:`RigProtocolError` (and :class:`SafetyAbort`, defined in :mod:`hw.safety`).
* :mod:`hw.safety`: :class:`SafetyLimits`, :class:`SafetyAbort`, ``check_command`` (before
  a sweep) and the force checks (on what comes back).
* :mod:`hw.exploration`: :class:`ExplorationPlan`, where each sweep goes.
* Rigs: :class:`hw.simrig.SimRig` (the simulator), :class:`hw.replay.ReplayRig` (a past
  run log) and, in the package :mod:`hw.zmq` (``protocol``, ``server``, ``client``), the
  networked :class:`hw.zmq.ZmqRig` with the reference server :class:`hw.zmq.RigServer`.
* :mod:`hw.runner`: the online runner :func:`run_session` / :func:`resume` (Algorithm 1
  on a rig, through the same jitted controller step as the batched simulation).
* :mod:`hw.runlog`: crash-safe, schema-versioned run logs (:class:`RunLog`,
  :func:`read_log`).
* :mod:`hw.calibrate`: a calibration plan (``jaxpalp.lab.calibration_plan``) run on any rig
  through the same run log, resumable, ending in the campaign file
  (``run_calibration``, ``campaign_from_log``).
* :mod:`hw.view`: the live page of a run log (:class:`hw.view.ViewServer`, ``jaxpalp
  view``), and :mod:`hw.export_mcap`: a run log as MCAP (``jaxpalp export --mcap``).
* :mod:`hw.faults`: seeded hostile messages and run-log write faults (fault injection for
  the tests and ``benchmarks/rig_faults.py``).

``import hw`` does not import pyzmq, an optional dependency (``pip install
'jaxpalp[rig]'``) needed only by :mod:`hw.zmq.server` and :mod:`hw.zmq.client`. Imports
only :mod:`jaxpalp`.
"""

from .errors import RigError, RigProtocolError, RigTimeout
from .exploration import ExplorationPlan
from .rig import Rig, RigStatus, SweepCommand
from .runlog import RunLog, RunLogWarning, read_log
from .runner import SessionResult, resume, run_session
from .safety import SafetyAbort, SafetyLimits, check_command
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
    "check_command",
    "read_log",
    "resume",
    "run_session",
]
