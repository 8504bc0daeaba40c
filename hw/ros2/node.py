"""The reference rig node: any :class:`hw.rig.Rig` (a SimRig by default) served over ROS 2.

It is what a real rig's bridge node implements, in the names and types of
:mod:`hw.ros2.interface`, with the guarantees of the ZeroMQ reference server
(:mod:`hw.zmq.server`):

* every request is checked against the node's limits on the rig's side
  (:func:`hw.safety.check_command` for a sweep, the stiffness range for
  ``set_stiffness``, the workspace for ``find_zero``; no motion while a sweep runs, one
  sweep at a time), every recording against the force limit before it is sent;
  a refusal is a reply with ``abort_cause`` set, a bad field one with ``error``;
* ``stop`` aborts the running sweep (``rig.stop()``: retract) and is safe at any time;
  so does cancelling the sweep's goal;
* the node stops a sweep by itself when its client has published nothing on
  ``NS/heartbeat`` for the limits' ``watchdog_s``, or when the sweep runs past its
  announced ``expected_s`` plus ``watchdog_s``;
* a sweep's result is its whole recording (the partial one with an abort); its streams are
  also published on ``NS/force`` (decimated to ``stream_rate_hz``), ``NS/probe_pose`` and
  ``NS/tactile``.

The node runs in its own rclpy context and a background executor thread
(:meth:`RigNode.start`), so a process may hold a node and clients at once. Importing this
module imports rclpy and jaxpalp_msgs (:func:`hw.ros2.import_rclpy` names what is
missing).
"""

from __future__ import annotations

import json
import threading
import time

import numpy as np

from ..rig import Rig
from ..safety import (
    DEFAULT_SAFETY,
    SafetyAbort,
    SafetyLimits,
    check_command,
    force_exceedance,
    force_limit_detail,
    in_stiffness_range,
    stiffness_range_text,
)
from . import import_rclpy
from .interface import (
    ACTION,
    HEARTBEAT_TOPIC,
    NODE_NAME,
    check_namespace,
    command_from_msg,
    fill_recording,
    fill_status,
    localhost_discovery,
)

rclpy = import_rclpy()
from geometry_msgs.msg import PoseStamped, WrenchStamped  # noqa: E402
from jaxpalp_msgs.action import Sweep  # noqa: E402
from jaxpalp_msgs.msg import Tactile  # noqa: E402
from jaxpalp_msgs.srv import FindZero, GetStatus, SetStiffness, Stop  # noqa: E402
from rcl_interfaces.msg import ParameterDescriptor  # noqa: E402
from rclpy.action import ActionServer, CancelResponse, GoalResponse  # noqa: E402
from rclpy.callback_groups import ReentrantCallbackGroup  # noqa: E402
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.signals import SignalHandlerOptions  # noqa: E402
from std_msgs.msg import Header  # noqa: E402

#: Approach, indentation and hold around the sweeping period, in ``expected_s`` (s).
SWEEP_OVERHEAD_S = 8.0


class RigNode:
    """Serve a rig as the ROS 2 node ``NS/rig``.

    Args:
        rig: the rig to serve.
        namespace: the ROS 2 namespace (e.g. ``/jaxpalp/rig``).
        safety: the node's limits (default: the rig's ``safety`` attribute if it has one,
            else :data:`hw.safety.DEFAULT_SAFETY`).
        feedback_s: period of the sweep action's feedback (s).
        sweep_overhead_s: approach, indentation and hold (s) added to a command's
            sweeping period in the ``expected_s`` the node announces.
        stream_rate_hz: rate to which the force stream is decimated on its topic (the
            result carries every sample); None: no stream topics.
        domain_id: the ROS domain (default: ``ROS_DOMAIN_ID``, else 0).

    Attributes:
        requests: requests received; faults: those whose handling raised something
            unexpected (answered with ``error``); last_fault: the last one's text.
    """

    def __init__(self, rig: Rig, namespace: str, *, safety: SafetyLimits | None = None,
                 feedback_s: float = 0.25, sweep_overhead_s: float = SWEEP_OVERHEAD_S,
                 stream_rate_hz: float | None = 200.0, domain_id: int | None = None):
        self.namespace = check_namespace(namespace)
        if safety is None:
            safety = getattr(rig, "safety", DEFAULT_SAFETY)
        if not isinstance(safety, SafetyLimits):
            raise ValueError(f"safety: expected a SafetyLimits, got {type(safety).__name__}")
        if not feedback_s > 0:
            raise ValueError(f"feedback_s: expected > 0 s, got {feedback_s!r}")
        if stream_rate_hz is not None and not stream_rate_hz > 0:
            raise ValueError(f"stream_rate_hz: expected > 0 Hz or None, got {stream_rate_hz!r}")
        self.rig, self.safety = rig, safety
        self.feedback_s = float(feedback_s)
        if not sweep_overhead_s >= 0:
            raise ValueError(f"sweep_overhead_s: expected >= 0 s, got {sweep_overhead_s!r}")
        self.sweep_overhead_s = float(sweep_overhead_s)
        self.stream_rate_hz = stream_rate_hz
        self.requests = self.faults = 0
        self.last_fault = ""
        self._lock = threading.Lock()
        self._job: dict | None = None
        self._heard = time.monotonic()
        localhost_discovery()
        self._ctx = rclpy.Context()
        # Ctrl-C stays Python's KeyboardInterrupt (the stop-on-abort path), not rclpy's
        rclpy.init(context=self._ctx, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        try:
            self.node = Node(NODE_NAME, namespace=self.namespace, context=self._ctx)
            ro = ParameterDescriptor(read_only=True)
            self.node.declare_parameter("rig_json", json.dumps(rig.describe()), ro)
            self.node.declare_parameter("limits_json", json.dumps(safety.to_dict()), ro)
            group = ReentrantCallbackGroup()
            n = self.node
            n.create_service(FindZero, "find_zero", self._guard(self._find_zero),
                             callback_group=group)
            n.create_service(SetStiffness, "set_stiffness", self._guard(self._set_stiffness),
                             callback_group=group)
            n.create_service(GetStatus, "get_status", self._guard(self._get_status),
                             callback_group=group)
            n.create_service(Stop, "stop", self._guard(self._stop), callback_group=group)
            n.create_subscription(Header, HEARTBEAT_TOPIC, self._heartbeat, 10,
                                  callback_group=group)
            self._action = ActionServer(n, Sweep, ACTION, self._sweep, callback_group=group,
                                        goal_callback=self._goal, cancel_callback=self._cancel)
            self._pubs = None if stream_rate_hz is None else {
                "force": n.create_publisher(WrenchStamped, "force", 100),
                "probe_pose": n.create_publisher(PoseStamped, "probe_pose", 100),
                "tactile": n.create_publisher(Tactile, "tactile", 100)}
            self._executor = MultiThreadedExecutor(num_threads=4, context=self._ctx)
            self._executor.add_node(n)
        except BaseException:
            self._ctx.try_shutdown()
            raise
        self._thread: threading.Thread | None = None

    @property
    def busy(self) -> bool:
        """Whether a sweep is running."""
        return self._job is not None

    # -- lifecycle -----------------------------------------------------------------------

    def start(self) -> RigNode:
        """Spin in a background thread (returns self)."""
        self._thread = threading.Thread(target=self.spin, name="jaxpalp-rig-node", daemon=True)
        self._thread.start()
        return self

    def spin(self) -> None:
        """Serve until :meth:`shutdown` (or Ctrl-C in the caller's thread)."""
        try:
            self._executor.spin()
        except ExternalShutdownException:
            pass

    def shutdown(self, timeout_s: float = 5.0) -> None:
        """Stop a running sweep, stop serving, release the node (idempotent)."""
        job = self._job
        if job is not None:
            job["stopped"] = job["stopped"] or "the node shut down"
            self._rig_stop()
        self._executor.shutdown(timeout_sec=timeout_s)
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)
        self.node.destroy_node()
        self._ctx.try_shutdown()

    def __enter__(self) -> RigNode:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.shutdown()

    # -- services ------------------------------------------------------------------------

    def _guard(self, handler):
        """A service callback that counts requests and answers any fault with ``error``."""
        def callback(request, response):
            self.requests += 1
            try:
                return handler(request, response)
            except SafetyAbort as e:
                _say(response, e.detail, e.cause)
            except ValueError as e:
                _say(response, str(e))
            except Exception as e:  # noqa: BLE001 - a rig fault, reported to the client
                self.faults += 1
                self.last_fault = f"{type(e).__name__}: {str(e)[:200]}"
                _say(response, f"rig fault: {self.last_fault}")
            return response
        return callback

    def _refuse_while_sweeping(self, what: str) -> None:
        if self._job is not None:
            raise ValueError(f"rig: busy with sweep {self._job['sequence']}; expected {what} "
                             "between sweeps")

    def _find_zero(self, req, resp):
        self._refuse_while_sweeping("find_zero")
        x, y = float(req.x_mm), float(req.y_mm)
        for axis, v, (a, b) in (("x", x, self.safety.x_range_mm),
                                ("y", y, self.safety.y_range_mm)):
            if not (np.isfinite(v) and a <= v <= b):
                raise SafetyAbort("workspace", f"find_zero {axis}: expected within [{a}, {b}] "
                                               f"mm, got {v:.3f} mm")
        resp.zero_mm = float(self.rig.find_zero(x, y))
        resp.ok = True
        return resp

    def _set_stiffness(self, req, resp):
        self._refuse_while_sweeping("set_stiffness")
        k = float(req.stiffness_nm_per_rad)
        if not in_stiffness_range(k, self.safety):
            raise SafetyAbort("stiffness", f"{stiffness_range_text(self.safety)}, got {k}")
        resp.stiffness_nm_per_rad = float(self.rig.set_stiffness(k))
        resp.ok = True
        return resp

    def _get_status(self, req, resp):
        fill_status(resp.status, self.rig.status())
        return resp

    def _stop(self, req, resp):
        job = self._job
        if job is not None and job["stopped"] is None:
            job["stopped"] = f"requested by the client ({str(req.reason)[:80]})"
        resp.was_sweeping = job is not None
        resp.sequence = -1 if job is None else job["sequence"]
        resp.detail = "probe retracted" if self._rig_stop() else \
            "this rig has no stop: it ends its sweep by itself"
        return resp

    def _rig_stop(self) -> bool:
        stop = getattr(self.rig, "stop", None)
        if callable(stop):
            stop()
        return callable(stop)

    def _heartbeat(self, msg) -> None:
        self._heard = time.monotonic()

    # -- the sweep action ----------------------------------------------------------------

    def _goal(self, goal_request) -> GoalResponse:
        return GoalResponse.ACCEPT  # refusals are results with a cause: they say why

    def _cancel(self, goal_handle) -> CancelResponse:
        job = self._job
        if job is not None and job["stopped"] is None:
            job["stopped"] = "the client cancelled the goal"
            self._rig_stop()
        return CancelResponse.ACCEPT

    def _sweep(self, goal_handle):
        self.requests += 1
        result = Sweep.Result()
        job = None
        try:
            cmd = command_from_msg(goal_handle.request.command)
            check_command(cmd, self.safety)
            with self._lock:
                self._refuse_while_sweeping("one sweep at a time")
                self._job = job = {"sequence": cmd.sequence, "stopped": None}
            try:
                rec = self._run(goal_handle, cmd, job)
            finally:
                self._job = None
            i = force_exceedance(rec, self.safety)
            if i is not None:  # the node's limit, stricter than the rig's own
                self._rig_stop()
                raise SafetyAbort("force_limit", f"{force_limit_detail(rec, self.safety, i)} "
                                  "(checked by the node on the recording)", rec)
            if job["stopped"] is not None:  # a rig without stop finished anyway
                raise SafetyAbort("stop", f"sweep {cmd.sequence} stopped: {job['stopped']}")
            fill_recording(result.recording, rec)
            result.ok = result.has_recording = True
            self._publish_streams(cmd.sequence, rec)
        except SafetyAbort as e:
            result.ok, result.abort_cause, result.detail = False, e.cause, e.detail
            if e.cause == "stop" and job is not None and job["stopped"] \
                    and job["stopped"] not in e.detail:
                result.detail = f"{e.detail} ({job['stopped']})"
            if e.recording is not None:
                fill_recording(result.recording, e.recording)
                result.has_recording = True
        except ValueError as e:
            result.ok, result.error = False, str(e)
        except Exception as e:  # noqa: BLE001 - a rig fault, reported to the client
            self.faults += 1
            self.last_fault = f"{type(e).__name__}: {str(e)[:200]}"
            result.ok, result.error = False, f"rig fault: {self.last_fault}"
        goal_handle.succeed()
        return result

    def _run(self, goal_handle, cmd, job):
        """The rig's sweep in a worker thread; feedback and the watchdog meanwhile."""
        expected = cmd.duration_s + self.sweep_overhead_s
        watchdog = self.safety.watchdog_s
        out: dict = {}
        done = threading.Event()

        def work():
            try:
                out["rec"] = self.rig.sweep(cmd)
            except BaseException as e:  # noqa: BLE001 - re-raised in the executor thread
                out["error"] = e
            done.set()

        started = self._heard = time.monotonic()
        threading.Thread(target=work, name=f"sweep-{cmd.sequence}", daemon=True).start()
        while not done.wait(self.feedback_s):
            now = time.monotonic()
            if job["stopped"] is None:
                if now - self._heard > watchdog:
                    job["stopped"] = f"watchdog: its client sent nothing for {watchdog} s"
                    self._rig_stop()
                elif now - started > expected + watchdog:
                    job["stopped"] = (f"watchdog: not finished within its {expected:.1f} s + "
                                      f"watchdog {watchdog} s")
                    self._rig_stop()
            goal_handle.publish_feedback(Sweep.Feedback(
                elapsed_s=now - started, expected_s=expected, force_n=float("nan")))
        if "error" in out:
            raise out["error"]
        return out["rec"]

    def _publish_streams(self, sequence: int, rec) -> None:
        """The recording's streams on the topics (the force decimated to
        ``stream_rate_hz``)."""
        if self._pubs is None:
            return
        step = max(1, int(round(rec.force_rate_hz / self.stream_rate_hz))) \
            if rec.force_rate_hz else 1
        for t, f in zip(rec.force_time[::step], rec.force[::step], strict=True):
            m = WrenchStamped()
            m.header.stamp = _stamp(t)
            m.header.frame_id = "probe"
            m.wrench.force.z = float(f)
            self._pubs["force"].publish(m)
        for t, x, y in zip(rec.position_time, rec.x, rec.y, strict=True):
            m = PoseStamped()
            m.header.stamp = _stamp(t)
            m.header.frame_id = "stage"
            m.pose.position.x, m.pose.position.y = float(x) / 1000.0, float(y) / 1000.0
            m.pose.orientation.w = 1.0
            self._pubs["probe_pose"].publish(m)
        if rec.tactile is not None:
            offsets = np.asarray(rec.taxel_positions, np.float64)
            for t, frame in zip(rec.tactile_time, rec.tactile, strict=True):
                m = Tactile(sequence=int(sequence), taxels=np.asarray(frame, np.float64),
                            taxel_x_mm=offsets[:, 0], taxel_y_mm=offsets[:, 1])
                m.header.stamp = _stamp(t)
                m.header.frame_id = "probe"
                self._pubs["tactile"].publish(m)


def _say(response, text: str, cause: str = "") -> None:
    """A refusal in a service's response: its ``abort_cause`` and ``error`` where it has
    them (``detail`` otherwise)."""
    if hasattr(response, "abort_cause"):
        response.abort_cause = cause
    if hasattr(response, "error"):
        response.error = text
    elif hasattr(response, "detail"):
        response.detail = text


def _stamp(t_s: float):
    """A ``builtin_interfaces/Time`` of a recording's clock (s, >= 0)."""
    from builtin_interfaces.msg import Time

    t = max(0.0, float(t_s))
    sec = int(t)
    return Time(sec=sec, nanosec=min(999_999_999, int(round((t - sec) * 1e9))))
