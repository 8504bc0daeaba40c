"""The rig interface over ROS 2: names under a namespace, and the conversions between
``jaxpalp_msgs`` messages and :mod:`hw.rig`'s types, with every check of what arrives.

A rig node (a real rig's bridge, or :class:`hw.ros2.node.RigNode`) named ``rig`` in the
namespace ``NS`` offers:

* ``NS/find_zero`` (``jaxpalp_msgs/srv/FindZero``): :meth:`hw.rig.Rig.find_zero`;
* ``NS/set_stiffness`` (``jaxpalp_msgs/srv/SetStiffness``): :meth:`hw.rig.Rig.set_stiffness`;
* ``NS/get_status`` (``jaxpalp_msgs/srv/GetStatus``): :meth:`hw.rig.Rig.status`;
* ``NS/stop`` (``jaxpalp_msgs/srv/Stop``): :meth:`hw.rig.Rig.stop`;
* ``NS/sweep`` (``jaxpalp_msgs/action/Sweep``): :meth:`hw.rig.Rig.sweep`, the goal a
  command, the feedback the elapsed and announced time, the result the whole recording;
* ``NS/heartbeat`` (``std_msgs/msg/Header``): the client's, while it waits for a sweep;
* ``NS/force`` (``geometry_msgs/msg/WrenchStamped``, decimated), ``NS/probe_pose``
  (``geometry_msgs/msg/PoseStamped``), ``NS/tactile`` (``jaxpalp_msgs/msg/Tactile``): the
  streams of each sweep, as in the ROS 2 MCAP export;

and two read-only parameters on the node: ``rig_json`` (the rig's
:meth:`~hw.rig.Rig.describe`) and ``limits_json`` (the :class:`hw.safety.SafetyLimits` it
enforces), both JSON.

Nothing here imports rclpy: the functions read and fill message objects by attribute, so
they are tested on plain namespaces too. Everything that comes from the other side goes
through :func:`recording_from_msg`, :func:`status_from_msg`, :func:`reply_number` or
:func:`abort_from_reply`, which raise :class:`hw.zmq.protocol.WireError` (a
``ValueError``) naming the field; the client turns it into
:class:`hw.errors.RigProtocolError`.
"""

from __future__ import annotations

import math
import os
import re

import numpy as np

from jaxpalp.jsonio import JSONBoundsError, JSONSyntaxError, loads
from jaxpalp.recording import SweepRecording

from ..rig import RigStatus, SweepCommand
from ..safety import ABORT_CAUSES, SafetyAbort, SafetyLimits
from ..zmq.protocol import (
    MAX_ARRAY_BYTES,
    MAX_HEADER_BYTES,
    MAX_INT_DIGITS,
    MAX_JSON_DEPTH,
    WireError,
    recording_from_payload,
    recording_payload,
)

#: The node's name inside its namespace.
NODE_NAME = "rig"
#: Services, the action and topics, relative to the namespace.
SERVICES = ("find_zero", "set_stiffness", "get_status", "stop")
ACTION = "sweep"
HEARTBEAT_TOPIC = "heartbeat"
STREAM_TOPICS = ("force", "probe_pose", "tactile")
#: The node's read-only parameters.
PARAMETERS = ("rig_json", "limits_json")
#: Longest accepted text field (characters): a detail, an error, a JSON document.
MAX_TEXT_CHARS = MAX_HEADER_BYTES
_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")


def check_namespace(namespace: str) -> str:
    """A ROS 2 namespace as ``/a/b`` (a leading ``/`` added).

    Raises:
        ValueError: ``namespace: expected ...``: empty, or a token that is not a ROS name
            (a letter, then letters, digits, underscores).
    """
    if not isinstance(namespace, str):
        raise ValueError(f"namespace: expected a string, got {namespace!r}")
    tokens = namespace.strip("/").split("/")
    if not namespace.strip("/") or not all(_NAME.fullmatch(t) for t in tokens) \
            or "//" in namespace:
        raise ValueError(f"namespace: expected a ROS 2 namespace such as /jaxpalp/rig "
                         f"(tokens of letters, digits and _, each starting with a letter), "
                         f"got {namespace!r}")
    return "/" + "/".join(tokens)


def name_in(namespace: str, name: str) -> str:
    """``name`` inside ``namespace`` (``/ns/name``)."""
    return f"{check_namespace(namespace)}/{name}"


def localhost_discovery() -> None:
    """Keep ROS 2 discovery on this host (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``)
    unless the environment chose a range (it, or ``ROS_LOCALHOST_ONLY``, is set)."""
    if "ROS_AUTOMATIC_DISCOVERY_RANGE" not in os.environ \
            and "ROS_LOCALHOST_ONLY" not in os.environ:
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"


# -- command and status ------------------------------------------------------------------

def fill_command(msg, command: SweepCommand):
    """Set a ``jaxpalp_msgs/msg/SweepCommand`` from ``command``; returns ``msg``."""
    msg.sequence = command.sequence
    msg.direction = command.direction
    msg.stiffness_nm_per_rad = float(command.stiffness_nm_per_rad)
    msg.start_mm = [float(v) for v in command.start_mm]
    msg.length_mm = float(command.length_mm)
    msg.speed_mm_per_s = float(command.speed_mm_per_s)
    msg.indentation_mm = float(command.indentation_mm)
    return msg


def command_from_msg(msg) -> SweepCommand:
    """The validated :class:`SweepCommand` of a message (``ValueError`` naming the field)."""
    return SweepCommand(
        sequence=int(msg.sequence), direction=str(msg.direction),
        stiffness_nm_per_rad=float(msg.stiffness_nm_per_rad),
        start_mm=tuple(float(v) for v in msg.start_mm), length_mm=float(msg.length_mm),
        speed_mm_per_s=float(msg.speed_mm_per_s), indentation_mm=float(msg.indentation_mm))


def fill_status(msg, status: RigStatus):
    """Set a ``jaxpalp_msgs/msg/RigStatus`` from ``status`` (NaN where not known)."""
    msg.state = str(status.state)
    msg.healthy = bool(status.healthy)
    msg.stiffness_nm_per_rad = float(status.stiffness_nm_per_rad)
    msg.position_mm = [float(v) for v in status.position_mm]
    msg.zero_mm = float(status.zero_mm)
    msg.sweeps = int(status.sweeps)
    msg.last_abort = status.last_abort or ""
    msg.detail = str(status.detail)[:MAX_TEXT_CHARS]
    return msg


def status_from_msg(msg) -> RigStatus:
    """The :class:`RigStatus` of a message, checked (``WireError`` naming the field)."""
    state = _text(msg.state, "status.state")
    if state not in ("idle", "sweeping", "aborted", "fault", "closed"):
        raise WireError(f"status.state: expected idle, sweeping, aborted, fault or closed, "
                        f"got {state[:40]!r}")
    position = np.asarray(msg.position_mm, np.float64).reshape(-1)
    if position.shape != (2,):
        raise WireError(f"status.position_mm: expected 2 numbers, got {position.size}")
    last = _text(msg.last_abort, "status.last_abort")
    if last and last not in ABORT_CAUSES:
        raise WireError(f"status.last_abort: expected one of {ABORT_CAUSES} or empty, got "
                        f"{last[:40]!r}")
    return RigStatus(state=state, healthy=bool(msg.healthy),
                     stiffness_nm_per_rad=float(msg.stiffness_nm_per_rad),
                     position_mm=(float(position[0]), float(position[1])),
                     zero_mm=float(msg.zero_mm), sweeps=int(msg.sweeps),
                     last_abort=last or None, detail=_text(msg.detail, "status.detail"))


# -- recordings --------------------------------------------------------------------------

def fill_recording(msg, rec: SweepRecording):
    """Set a ``jaxpalp_msgs/msg/Recording`` from ``rec``; returns ``msg``."""
    import json

    meta, arrays = recording_payload(rec)
    msg.direction = meta.pop("direction")
    msg.stiffness_nm_per_rad = float(meta.pop("stiffness_nm_per_rad"))
    msg.metadata_json = json.dumps(meta, allow_nan=False)
    for k in ("force_time", "force", "position_time", "x", "y"):
        setattr(msg, k, np.asarray(arrays[k], np.float64))
    msg.has_indentation = "indentation" in arrays
    msg.indentation = np.asarray(arrays.get("indentation", ()), np.float64)
    msg.has_tactile = "tactile" in arrays
    tactile = np.asarray(arrays.get("tactile", np.zeros((0, 0))), np.float64)
    msg.tactile_time = np.asarray(arrays.get("tactile_time", ()), np.float64)
    msg.n_taxels = int(tactile.shape[1]) if tactile.ndim == 2 else 0
    msg.tactile = tactile.reshape(-1)
    msg.taxel_positions = np.asarray(arrays.get("taxel_positions", ()), np.float64).reshape(-1)
    return msg


def _stream(msg, name: str) -> np.ndarray:
    a = np.asarray(getattr(msg, name), np.float64)
    if a.ndim != 1:
        raise WireError(f"recording.{name}: expected a sequence of numbers")
    if a.nbytes > MAX_ARRAY_BYTES:
        raise WireError(f"recording.{name}: expected at most {MAX_ARRAY_BYTES} bytes, got "
                        f"{a.nbytes}")
    return a


def recording_from_msg(msg) -> SweepRecording:
    """Rebuild and validate the recording of a ``jaxpalp_msgs/msg/Recording``.

    The metadata JSON is read under the wire's bounds (:func:`jaxpalp.jsonio.loads`), the
    tactile frames are reshaped by ``n_taxels`` (which must divide them), and the result
    is checked as every recording is (:meth:`SweepRecording.from_arrays`, through
    :func:`hw.zmq.protocol.recording_from_payload`).

    Raises:
        WireError: naming the field.
    """
    text = _text(msg.metadata_json, "recording.metadata_json")
    try:
        meta = loads(text, "recording.metadata_json", max_bytes=MAX_HEADER_BYTES,
                     max_depth=MAX_JSON_DEPTH, max_int_digits=MAX_INT_DIGITS)
    except JSONSyntaxError:
        raise WireError("recording.metadata_json: expected a JSON object") from None
    except JSONBoundsError as e:
        raise WireError(str(e)) from None
    if not isinstance(meta, dict):
        raise WireError("recording.metadata_json: expected a JSON object")
    meta = {**meta, "direction": _text(msg.direction, "recording.direction"),
            "stiffness_nm_per_rad": float(msg.stiffness_nm_per_rad)}
    arrays = {k: _stream(msg, k) for k in ("force_time", "force", "position_time", "x", "y")}
    if bool(msg.has_indentation):
        arrays["indentation"] = _stream(msg, "indentation")
    if bool(msg.has_tactile):
        n = int(msg.n_taxels)
        frames, taxels = _stream(msg, "tactile"), _stream(msg, "taxel_positions")
        if n < 1 or frames.size % n or taxels.size != 2 * n:
            raise WireError(f"recording.tactile: expected frames x n_taxels ({n}) numbers and "
                            f"{2 * n} taxel positions, got {frames.size} and {taxels.size}")
        arrays.update(tactile_time=_stream(msg, "tactile_time"), tactile=frames.reshape(-1, n),
                      taxel_positions=taxels.reshape(n, 2))
    return recording_from_payload(meta, arrays)


# -- replies -----------------------------------------------------------------------------

def _text(value, name: str) -> str:
    if not isinstance(value, str):
        raise WireError(f"{name}: expected a string, got {type(value).__name__}")
    if len(value) > MAX_TEXT_CHARS:
        raise WireError(f"{name}: expected at most {MAX_TEXT_CHARS} characters, got "
                        f"{len(value)}")
    return value


def reply_number(value, name: str) -> float:
    """A finite number of a reply (``WireError`` naming ``name`` otherwise)."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise WireError(f"{name}: expected a finite number, got {str(value)[:40]}")
    return float(value)


def abort_from_reply(reply, what: str) -> SafetyAbort | None:
    """The :class:`SafetyAbort` a refused reply carries (``abort_cause`` set), None for an
    accepted one; a reply with neither ``ok`` nor a cause raises ``RigError`` with its
    ``error`` text.

    Raises:
        WireError: an ``abort_cause`` that is not one of :data:`hw.safety.ABORT_CAUSES`.
        hw.errors.RigError: the rig refused the request for another reason.
    """
    from ..errors import RigError

    cause = _text(reply.abort_cause, f"{what}.abort_cause")
    if cause:
        if cause not in ABORT_CAUSES:
            raise WireError(f"{what}.abort_cause: expected one of {ABORT_CAUSES}, got "
                            f"{cause[:40]!r}")
        detail = getattr(reply, "detail", None) or getattr(reply, "error", "")
        rec = None
        if getattr(reply, "has_recording", False):
            rec = recording_from_msg(reply.recording)
        return SafetyAbort(cause, _text(detail, f"{what}.detail")[:2000], rec)
    if not bool(reply.ok):
        raise RigError(f"{what}: {_text(reply.error, f'{what}.error')[:500]}")
    return None


def limits_from_json(text: str, name: str = "limits_json") -> SafetyLimits:
    """The :class:`SafetyLimits` of the node's ``limits_json`` parameter."""
    try:
        return SafetyLimits.from_dict(loads(_text(text, name), name, max_bytes=MAX_HEADER_BYTES,
                                            max_depth=MAX_JSON_DEPTH,
                                            max_int_digits=MAX_INT_DIGITS))
    except (JSONSyntaxError, JSONBoundsError, ValueError, TypeError) as e:
        raise WireError(f"{name}: {e}") from None
