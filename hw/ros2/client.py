"""The :class:`hw.rig.Rig` on the other end of a ROS 2 rig node (:mod:`hw.ros2.interface`).

:class:`Ros2Rig` calls the node's services and its sweep action, with the guarantees of
the ZeroMQ client (:class:`hw.zmq.ZmqRig`):

* timeouts: every service call and the action's goal must be answered within
  ``timeout_s`` (:class:`hw.errors.RigTimeout`; a node that never appears fails the
  same way at construction); while a sweep runs, the action's feedback counts as the
  answer, so a node that falls silent for ``timeout_s`` times out;
* the watchdog: a sweep not finished ``watchdog_s`` after the ``expected_s`` its
  feedback announced (believed up to the sweeping period plus
  :data:`MAX_SWEEP_OVERHEAD_S`; before any feedback counted from that bound) ends in
  :class:`hw.safety.SafetyAbort` "watchdog";
* stop on abort: on the watchdog, a reply timeout during a sweep, a force over the
  client's limit and Ctrl-C the client cancels the goal and calls ``NS/stop`` before it
  raises; while it waits for a sweep it publishes ``NS/heartbeat`` so that the node's own
  watchdog knows it is alive;
* limits: the node's limits are read from its ``limits_json`` parameter; the session
  applies the stricter of those and the client's ``safety`` (:attr:`Ros2Rig.limits`):
  the node enforces its own on the rig, the client checks every command against the
  stricter ones before it is sent and every recording's force after it comes back;
* what arrives is checked: replies of the wrong kind, causes that are not
  :data:`hw.safety.ABORT_CAUSES`, non-finite numbers and recordings that do not parse
  raise :class:`hw.errors.RigProtocolError`, a refused request :class:`hw.errors.RigError`,
  a refused or aborted sweep :class:`hw.safety.SafetyAbort` with its partial recording.

Discovery stays on this host unless the environment says otherwise: the client sets
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` when neither it nor ``ROS_LOCALHOST_ONLY`` is
set (a rig on another host: export ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET``). Importing
this module imports rclpy and jaxpalp_msgs (:func:`hw.ros2.import_rclpy` names what is
missing).
"""

from __future__ import annotations

import itertools
import math
import os
import time

from jaxpalp.recording import SweepRecording

from ..errors import RigError, RigProtocolError, RigTimeout
from ..rig import RigStatus, SweepCommand
from ..safety import (
    DEFAULT_SAFETY,
    SafetyAbort,
    SafetyLimits,
    check_client_limits,
    check_command,
    force_exceedance,
    force_limit_detail,
    stopping_the_rig,
)
from ..zmq.protocol import WireError
from . import import_rclpy
from .interface import (
    ACTION,
    HEARTBEAT_TOPIC,
    NODE_NAME,
    abort_from_reply,
    check_namespace,
    fill_command,
    limits_from_json,
    localhost_discovery,
    recording_from_msg,
    reply_number,
    status_from_msg,
)

rclpy = import_rclpy()
from jaxpalp_msgs.action import Sweep  # noqa: E402
from jaxpalp_msgs.srv import FindZero, GetStatus, SetStiffness, Stop  # noqa: E402
from rcl_interfaces.srv import GetParameters  # noqa: E402
from rclpy.action import ActionClient  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.signals import SignalHandlerOptions  # noqa: E402
from std_msgs.msg import Header  # noqa: E402

#: The most (s) a node's announced ``expected_s`` may exceed the command's sweeping
#: period (approach, indentation and hold); a larger claim is capped here.
MAX_SWEEP_OVERHEAD_S = 60.0
_CLIENTS = itertools.count(1)


class Ros2Rig:
    """A rig behind a ROS 2 rig node.

    Args:
        namespace: the node's namespace (``jaxpalp palpate --rig ros2:NAMESPACE``).
        timeout_s: reply timeout (s) of each call, and of the node's appearance.
        watchdog_s: a sweep must end within the node's announced ``expected_s`` plus this
            (s), feedback or not; None: no bound beyond the reply timeout.
        safety: the client's limits (the session applies the stricter of these and the
            node's); None: the node's own alone.
        domain_id: the ROS domain (default: ``ROS_DOMAIN_ID``, else 0).

    Attributes:
        remote: the node's rig description (its ``rig_json`` parameter).
        limits: the limits of this session (the node's, made stricter by ``safety``).

    Raises:
        RigTimeout: the node did not appear, or did not answer, within ``timeout_s``.
        RigProtocolError: its parameters are not the interface's.
    """

    kind = "ros2"

    def __init__(self, namespace: str, *, timeout_s: float = 5.0,
                 watchdog_s: float | None = DEFAULT_SAFETY.watchdog_s,
                 safety: SafetyLimits | None = None, domain_id: int | None = None):
        self.namespace = check_namespace(namespace)
        if not (isinstance(timeout_s, int | float) and math.isfinite(timeout_s)
                and timeout_s > 0):
            raise ValueError(f"timeout_s: expected a finite number > 0 s, got {timeout_s!r}")
        check_client_limits(watchdog_s, safety)
        self.timeout_s = float(timeout_s)
        self.watchdog_s = None if watchdog_s is None else float(watchdog_s)
        self.beat_s = max(0.01, min(1.0, min(self.timeout_s, self.watchdog_s or 1e9) / 4))
        localhost_discovery()
        self._ctx = rclpy.Context()
        # Ctrl-C stays Python's KeyboardInterrupt (the stop-on-abort path), not rclpy's
        rclpy.init(context=self._ctx, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self._closed = False
        try:
            self._node = Node(f"jaxpalp_client_{os.getpid()}_{next(_CLIENTS)}",
                              namespace=self.namespace, context=self._ctx,
                              start_parameter_services=False, enable_rosout=False)
            self._executor = SingleThreadedExecutor(context=self._ctx)
            self._executor.add_node(self._node)
            n = self._node
            self._srv = {"find_zero": n.create_client(FindZero, "find_zero"),
                         "set_stiffness": n.create_client(SetStiffness, "set_stiffness"),
                         "get_status": n.create_client(GetStatus, "get_status"),
                         "stop": n.create_client(Stop, "stop")}
            self._params = n.create_client(GetParameters, f"{NODE_NAME}/get_parameters")
            self._action = ActionClient(n, Sweep, ACTION)
            self._beat = n.create_publisher(Header, HEARTBEAT_TOPIC, 10)
            self._wait_for_node()
            self.remote, node_limits = self._read_parameters()
            self.limits = node_limits if safety is None else node_limits.stricter(safety)
        except BaseException:
            self.close()
            raise

    # -- transport -----------------------------------------------------------------------

    def _wait_for_node(self) -> None:
        deadline = time.monotonic() + self.timeout_s
        waiting = [*self._srv.values(), self._params]
        while True:
            waiting = [c for c in waiting if not c.service_is_ready()]
            if not waiting and self._action.server_is_ready():
                return
            if time.monotonic() >= deadline:
                names = [c.srv_name for c in waiting] + (
                    [] if self._action.server_is_ready() else [f"{self.namespace}/{ACTION}"])
                raise RigTimeout(f"rig ros2:{self.namespace}: no rig node within "
                                 f"{self.timeout_s} s (missing {', '.join(names)})")
            self._executor.spin_once(timeout_sec=0.02)

    def _wait(self, future, what: str, timeout_s: float | None = None):
        """The result of ``future`` within ``timeout_s`` (default :attr:`timeout_s`)."""
        self._executor.spin_until_future_complete(future, timeout_sec=timeout_s or
                                                  self.timeout_s)
        if not future.done():
            future.cancel()
            raise RigTimeout(f"rig ros2:{self.namespace}: no reply to {what!r} within "
                             f"{timeout_s or self.timeout_s} s; the rig stopped answering")
        if future.exception() is not None:
            raise RigError(f"rig ros2:{self.namespace}: {what}: {future.exception()}")
        result = future.result()
        if result is None:
            raise RigProtocolError(f"rig ros2:{self.namespace}: {what}: an empty reply")
        return result

    def _call(self, name: str, request):
        if self._closed:
            raise RigError(f"rig ros2:{self.namespace}: closed")
        return self._wait(self._srv[name].call_async(request), name)

    def _protocol(self, e: Exception) -> RigProtocolError:
        return RigProtocolError(f"rig ros2:{self.namespace}: {e}")

    def _read_parameters(self) -> tuple[dict, SafetyLimits]:
        from jaxpalp.jsonio import loads

        reply = self._wait(self._params.call_async(GetParameters.Request(
            names=["rig_json", "limits_json"])), "get_parameters")
        values = list(reply.values)
        if len(values) != 2 or any(v.type != 4 for v in values):  # 4: PARAMETER_STRING
            raise RigProtocolError(f"rig ros2:{self.namespace}: parameters rig_json and "
                                   "limits_json: expected two strings")
        try:
            rig = loads(values[0].string_value, "rig_json", max_bytes=1 << 20, max_depth=16)
            if not isinstance(rig, dict):
                raise WireError("rig_json: expected a JSON object")
            limits = limits_from_json(values[1].string_value)
        except ValueError as e:
            raise self._protocol(e) from None
        return rig, limits

    # -- the Rig protocol ----------------------------------------------------------------

    def describe(self) -> dict:
        return {"kind": self.kind, "namespace": self.namespace, "remote": self.remote,
                "limits": self.limits.to_dict()}

    def status(self) -> RigStatus:
        try:
            return status_from_msg(self._call("get_status", GetStatus.Request()).status)
        except WireError as e:
            raise self._protocol(e) from None

    def find_zero(self, x_mm: float, y_mm: float) -> float:
        reply = self._call("find_zero", FindZero.Request(x_mm=float(x_mm), y_mm=float(y_mm)))
        return self._accepted(reply, "find_zero", "zero_mm")

    def set_stiffness(self, stiffness_nm_per_rad: float) -> float:
        reply = self._call("set_stiffness", SetStiffness.Request(
            stiffness_nm_per_rad=float(stiffness_nm_per_rad)))
        return self._accepted(reply, "set_stiffness", "stiffness_nm_per_rad")

    def _accepted(self, reply, what: str, field: str) -> float:
        try:
            abort = abort_from_reply(reply, what)
            if abort is not None:
                raise abort
            return reply_number(getattr(reply, field), f"{what}.{field}")
        except WireError as e:
            raise self._protocol(e) from None

    def sweep(self, command: SweepCommand) -> SweepRecording:
        if not isinstance(command, SweepCommand):
            raise ValueError(f"command: expected a SweepCommand, got {type(command).__name__}")
        check_command(command, self.limits)
        with stopping_the_rig(self._send_stop):
            rec = self._sweep(command)
        i = force_exceedance(rec, self.limits)
        if i is not None:  # the client's limit, stricter than the node's
            self._send_stop("force over the session's limit")
            raise SafetyAbort("force_limit", f"{force_limit_detail(rec, self.limits, i)} "
                              "(checked by the client on the recording)", rec)
        return rec

    def _sweep(self, command: SweepCommand) -> SweepRecording:
        if self._closed:
            raise RigError(f"rig ros2:{self.namespace}: closed")
        goal = Sweep.Goal()
        fill_command(goal.command, command)
        bound = command.duration_s + MAX_SWEEP_OVERHEAD_S
        start = time.monotonic()
        must_end = None if self.watchdog_s is None else start + bound + self.watchdog_s
        heard = [start]

        def feedback(msg):
            heard[0] = time.monotonic()
            nonlocal must_end
            v = msg.feedback.expected_s
            if self.watchdog_s is not None and math.isfinite(v) and v >= 0:
                must_end = min(must_end, start + min(v, bound) + self.watchdog_s)

        handle = self._wait(self._action.send_goal_async(goal, feedback_callback=feedback),
                            "sweep")
        if not handle.accepted:
            raise RigError(f"rig ros2:{self.namespace}: sweep {command.sequence}: goal "
                           "rejected")
        result = handle.get_result_async()
        heard[0] = time.monotonic()
        beat = 0.0
        try:
            while not result.done():
                now = time.monotonic()
                if must_end is not None and now >= must_end:
                    raise SafetyAbort(
                        "watchdog", f"rig ros2:{self.namespace}: sweep {command.sequence} not "
                        f"finished within its announced time + watchdog {self.watchdog_s} s "
                        "(the node answers but does not end the sweep)")
                if now - heard[0] > self.timeout_s:
                    raise RigTimeout(f"rig ros2:{self.namespace}: no feedback on sweep "
                                     f"{command.sequence} for {self.timeout_s} s; the rig "
                                     "stopped answering")
                if now >= beat:  # tell the node this client is alive
                    beat = now + self.beat_s
                    self._beat.publish(Header(frame_id=self._node.get_name()))
                self._executor.spin_once(timeout_sec=min(self.beat_s, 0.05))
        except BaseException:
            handle.cancel_goal_async()
            self._executor.spin_once(timeout_sec=0.0)
            raise
        wrapped = result.result()
        if wrapped is None:
            raise RigProtocolError(f"rig ros2:{self.namespace}: sweep: an empty result")
        reply = wrapped.result
        try:
            if bool(reply.ok):
                return recording_from_msg(reply.recording)
            abort = abort_from_reply(reply, "sweep")
        except WireError as e:
            raise self._protocol(e) from None
        if abort is not None:
            raise abort
        raise RigProtocolError(f"rig ros2:{self.namespace}: sweep: neither ok nor a cause")

    def stop(self) -> None:
        """Ask the node to abort its sweep and retract (``NS/stop``).

        Raises:
            RigTimeout, RigError: the node did not confirm.
        """
        self._call("stop", Stop.Request(reason="requested by the client"))

    def _send_stop(self, reason: str) -> None:
        """Best effort stop on the way out of a failed sweep."""
        try:
            self._call("stop", Stop.Request(reason=reason[:200]))
        except RigError:
            pass

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            if hasattr(self, "_executor"):
                self._executor.shutdown(timeout_sec=1.0)
            if hasattr(self, "_node"):
                self._node.destroy_node()
        finally:
            self._ctx.try_shutdown()

    def __enter__(self) -> Ros2Rig:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
