"""``jaxpalp palpate``: one autonomous palpation session on a rig.

::

    jaxpalp palpate --rig sim|replay:PATH|zmq:ENDPOINT|ros2:NAMESPACE
                    [--depth MM | --no-nodule]
                    [--nodule-x MM --nodule-y MM] [--seed N] [--model MODEL.nc]
                    [--rule eig|min_variance|fixed|random] [--lateral-rule fixed|info]
                    [--ambiguous-sweeps N] --log DIR [--json] [--resume]
                    [--view [--view-port N]] [--foxglove [--foxglove-port N]]

Sensor tables: ``--model MODEL.nc`` reads a fitted model (``models.read_netcdf``, the
file ``fitting.save`` writes) and converts it with ``models.to_table``; without it, the
shipped model fitted on the simulator (``models.default_tables``) for the default
``--sim-model physics``, or the shipped synthetic tables
(``jaxpalp.io.load_synthetic_tables``) for ``--sim-model table``, whose simulated rig
samples from the same tables the controller uses (:func:`jaxpalp.cli.tables.load_tables`).

Protocol and site effect by default: the longitudinal sweeps find their zero indentation
over the nodule estimate with the shipped model (``--longitudinal-zero auto``; the most
accurate protocol measured, and the shipped model and site effect calibrated so), at the
sweep's start with ``--model`` (as ``jaxpalp calibrate`` finds it; ``--longitudinal-zero
start`` is the paper's everywhere), and the longitudinal stiffness by the expected
information gain (``--rule eig``; ``min_variance`` is the paper's). The site effect of
repeated longitudinal sweeps is the model's own (``--site-effect default``: the shipped
one, or the one a ``--model`` file carries from ``jaxpalp fit`` on a ``sites:S,R`` campaign
or from ``jaxpalp transfer``); a model file without one runs with independent sweeps and a
warning.

``--lateral-rule info`` chooses the lateral sweeps' stiffness by the information about the
nodule's presence (argmax I(F_K; N)) instead of the paper's K_detect; ``--ambiguous-sweeps
N`` lets up to N more sweeps past the information-gain stopping criterion while P(N) is
ambiguous (:class:`jaxpalp.Controller`; both stored with the session and in the
controller's fingerprint).

``--resume`` continues the session of ``--log DIR`` after a crash, with the options it
was started with (stored in the log header); ``--max-force`` and ``--watchdog`` given
with it make the logged limits stricter (looser ones are refused). The limits are sent
to a ZeroMQ rig in its handshake (the rig applies the stricter of its own and these). A
ZeroMQ rig needs the ``rig`` extra. ``--rig ros2:NAMESPACE`` talks to a ROS 2 rig node
(``hw.ros2.Ros2Rig``; rclpy and the built ``jaxpalp_msgs``, docs/ros2.md): the session
applies the stricter of the node's limits and these, ``--timeout`` and ``--watchdog`` as
for ZeroMQ.

``--view`` serves the live page of the session's log (:class:`hw.view.ViewServer`, in a
background thread of this process, on 127.0.0.1:``--view-port``) while the session runs
and prints its URL; ``jaxpalp view DIR`` serves it afterwards. ``--foxglove`` publishes
the log to Foxglove the same way (:class:`hw.foxglove.FoxgloveServer`, the ``foxglove``
extra; ``jaxpalp view DIR --foxglove`` afterwards).
"""

from __future__ import annotations

import sys

from ._foxglove import add_foxglove_arguments, start_foxglove
from ._rig import (
    add_phantom_arguments,
    curve_keys,
    rig_tables,
    ros2_rig,
    run_on_rig,
    safety,
    sim_rig,
)
from .tables import (
    add_site_argument,
    add_zero_argument,
    controller_terms,
    own_model,
    resolve_zero,
    signal_params_for,
)

HELP = "one autonomous palpation session on a rig"

#: The options stored in the run log's header and restored by ``--resume``.
STORED_OPTIONS = ("rig", "depth", "no_nodule", "nodule_x", "nodule_y", "seed", "sim_model",
                  "model", "max_force", "sim_pace", "rule", "timeout", "watchdog",
                  "curve_server_key", "curve_keyfile", "site_effect", "phantom",
                  "longitudinal_zero", "lateral_rule", "ambiguous_sweeps")


def _zmq_rig(args, endpoint: str, limits):
    from jaxpalp.extras import import_extra

    import_extra("zmq", "rig")  # names the extra before hw.zmq.client needs pyzmq
    from hw.zmq.client import ZmqRig

    key = None if args.curve_server_key is None else args.curve_server_key.encode()
    pair = None
    if args.curve_keyfile is not None:
        if key is None:
            raise ValueError("--curve-keyfile: expected --curve-server-key too (the "
                             "client's key pair is only used on a CurveZMQ link)")
        pair = curve_keys(args.curve_keyfile)
        print(f"jaxpalp palpate: CurveZMQ client key {pair[0].decode()}",
              file=sys.stderr, flush=True)
    return ZmqRig(endpoint, timeout_s=args.timeout, watchdog_s=limits.watchdog_s,
                  safety=limits, curve_server_key=key, curve_keypair=pair)


def make_rig(args, grid, tables, limits=None):
    """The rig of ``--rig``: sim, replay:PATH, zmq:ENDPOINT or ros2:NAMESPACE (sent
    ``limits``, default those of the options)."""
    limits = safety(args) if limits is None else limits
    spec = args.rig
    if spec == "sim":
        return sim_rig(args, grid, tables)
    if spec.startswith("replay:"):
        from hw.replay import ReplayRig

        return ReplayRig(spec[len("replay:"):])
    if spec.startswith("zmq:"):
        return _zmq_rig(args, spec[len("zmq:"):], limits)
    if spec.startswith("ros2:"):
        return ros2_rig(spec, args.timeout, limits)
    raise ValueError(f"--rig: expected sim, replay:PATH, zmq:ENDPOINT or ros2:NAMESPACE, got "
                     f"{spec!r}")


#: The limit options ``--resume`` may make stricter, and their SafetyLimits fields.
RESUME_LIMITS = {"max_force": "max_force_n", "watchdog": "watchdog_s"}


def _restore_options(args):
    """``--resume``: the options the session of ``--log`` was started with, but the limit
    options given now; returns the limits to resume under (the logged ones, made stricter
    by those given; ``resume`` refuses looser ones)."""
    import dataclasses

    from hw.runlog import read_log
    from hw.runner import logged_safety

    given = {k: getattr(args, k) for k in RESUME_LIMITS if getattr(args, k) is not None}
    header, records, _ = read_log(args.log)
    stored = header.get("options", {})
    for k in STORED_OPTIONS:
        if k in stored:
            setattr(args, k, stored[k])
    if stored.get("site_effect") is None:  # a log without the site effect: none used
        args.site_effect = "none"
    args.longitudinal_zero = stored.get("longitudinal_zero") or "start"
    # a log without the detection options: the paper's lateral rule and stopping rule
    args.lateral_rule = stored.get("lateral_rule") or "fixed"
    args.ambiguous_sweeps = stored.get("ambiguous_sweeps") or 0
    for k, v in given.items():
        setattr(args, k, v)
    return dataclasses.replace(logged_safety(header, records),
                               **{RESUME_LIMITS[k]: v for k, v in given.items()})


def run(args) -> int:
    """Run (or ``--resume``) the session; exit 0 completed, 3 aborted, 1 rig error."""
    out = sys.stderr if args.json else sys.stdout

    def emit(line: str) -> None:
        print(line, file=out, flush=True)

    limits = _restore_options(args) if args.resume else safety(args)
    # "auto": over the nodule with the shipped fitted model (calibrated so), else the start
    args.longitudinal_zero = resolve_zero(
        getattr(args, "longitudinal_zero", None),
        getattr(args, "model", None) is None
        and getattr(args, "sim_model", "physics") == "physics",
        getattr(args, "model", None))
    view = _start_view(args)
    try:
        fox = start_foxglove(args, "palpate")
    except BaseException:
        if view is not None:
            view.stop()
        raise
    try:
        return _run(args, limits, out, emit)
    finally:
        for server in (view, fox):
            if server is not None:
                server.stop()


def _start_view(args):
    """``--view``: the live page of ``--log`` served in a background thread (or None)."""
    if not getattr(args, "view", False):
        return None
    from hw.view import ViewServer

    view = ViewServer(args.log, getattr(args, "view_port", 8765), wait=True).start()
    print(f"jaxpalp palpate: live view {view.url} (served while the session runs; "
          f"jaxpalp view {args.log} afterwards)", file=sys.stderr, flush=True)
    return view


def _run(args, limits, out, emit) -> int:
    """The session itself (after the options and the view)."""
    import functools
    import json

    from hw.errors import RigError
    from hw.exploration import ExplorationPlan
    from hw.runner import resume, run_session
    from jaxpalp import signal
    from jaxpalp.controller import Controller

    loaded = rig_tables(args)
    grid, tables, _, source = loaded
    own = own_model(loaded)  # read once, for the controller's terms and the pipeline's
    ctrl = Controller(grid, tables["lateral"], tables["longitudinal"], rule=args.rule,
                      **controller_terms(args.site_effect, loaded, own=own),
                      lateral_rule=args.lateral_rule, ambiguous_sweeps=args.ambiguous_sweeps)
    try:
        rig = make_rig(args, grid, tables, limits)
    except RigError as e:  # e.g. a ZeroMQ rig that does not answer the handshake
        print(f"jaxpalp palpate: rig error: {e}", file=sys.stderr)
        return 1
    params = signal_params_for(loaded, own=own)  # the model's tactile bias curve, if any
    process = None if params is None else functools.partial(signal.process, params=params)

    def job():
        if args.resume:
            return resume(args.log, rig, ctrl, safety=limits, progress=emit, process=process)
        options = {k: getattr(args, k) for k in STORED_OPTIONS}
        options["tables"] = source
        if params is not None:
            options["tactile_x_correction"] = [list(v) for v in params.tactile_x_correction]
        emit(f"jaxpalp palpate: rig {rig.describe()['kind']}, rule {args.rule}, tables "
             f"{source['source']}, log {args.log}")
        return run_session(rig, ctrl, args.log, seed=args.seed, safety=limits,
                           progress=emit, options=options, plan=_plan(ExplorationPlan, args),
                           process=process)

    res, rc = run_on_rig("palpate", args.log, rig, job)
    if rc is not None:
        return rc
    if args.json:
        json.dump(res.to_json(), sys.stdout)
        sys.stdout.write("\n")
    return 0 if res.status == "completed" else 3


def _plan(plan_cls, args):
    """The session's exploration plan: the default region line (x = 20 mm) unless
    ``--region X,Y`` places it (x of the centre line, y of the middle of its lateral
    sweeps)."""
    region = getattr(args, "region", None)
    if region is None:
        return plan_cls(longitudinal_zero=args.longitudinal_zero)
    x, y = region
    length = plan_cls().lateral_length_mm
    return plan_cls(longitudinal_zero=args.longitudinal_zero, region_x_mm=x,
                    region_y_mm=y - 0.5 * length)


def _region(text: str) -> tuple[float, float]:
    """``--region X,Y``: two finite numbers (mm)."""
    import argparse
    import math

    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        x = y = math.nan
    if not (math.isfinite(x) and math.isfinite(y)):
        raise argparse.ArgumentTypeError(f"expected X,Y in mm (two finite numbers), got {text!r}")
    return (x, y)


def _sweeps(text: str) -> int:
    """``--ambiguous-sweeps``: an integer >= 0."""
    import argparse

    try:
        n = int(text)
    except ValueError:
        n = -1
    if n < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return n


def add_detection_arguments(p, lateral_rules) -> None:
    """``--lateral-rule`` and ``--ambiguous-sweeps`` (the controller's detection options;
    defaults ``jaxpalp.controller.DETECTION_DEFAULTS``)."""
    from jaxpalp.controller import DETECTION_DEFAULTS

    p.add_argument("--lateral-rule", choices=lateral_rules,
                   default=DETECTION_DEFAULTS["lateral_rule"],
                   help="stiffness of the lateral sweeps: info (argmax of the information "
                        "about the nodule's presence, I(F_K; N); default) or fixed "
                        "(K_detect, the paper's)")
    p.add_argument("--region", type=_region, default=None, metavar="X,Y",
                   help="place the region: x of its centre line and y of the middle of its "
                        "lateral sweeps (mm); default the line x = 20 mm, y 0 .. 120 mm")
    p.add_argument("--ambiguous-sweeps", type=_sweeps,
                   default=DETECTION_DEFAULTS["ambiguous_sweeps"], metavar="N",
                   help="while P(N) is ambiguous, up to N more sweeps past the information-"
                        f"gain stopping criterion (default {DETECTION_DEFAULTS['ambiguous_sweeps']}"
                        "; 0: the paper's stopping rule)")


def add_arguments(p) -> None:
    """The ``palpate`` options."""
    from jaxpalp.controller import LATERAL_RULES, RULES

    add_site_argument(p, "none: every longitudinal sweep's likelihood independent (the "
                         "paper's)")
    add_zero_argument(p, auto=True)
    p.add_argument("--rig", default="sim", metavar="sim|replay:PATH|zmq:ENDPOINT|ros2:NS",
                   help="the rig: the simulator (default), a run log to replay, a rig "
                        "server's ZeroMQ endpoint, or a ROS 2 rig node's namespace")
    add_phantom_arguments(p)
    p.add_argument("--rule", choices=RULES, default="eig",
                   help="longitudinal stiffness rule (default: eig, the expected information "
                        "gain, the more accurate measured; min_variance: the paper's)")
    add_detection_arguments(p, LATERAL_RULES)
    p.add_argument("--log", required=True, metavar="DIR", help="run log directory")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object at the end (per-sweep lines go to stderr)")
    p.add_argument("--resume", action="store_true",
                   help="continue the crashed session of --log with its stored options")
    p.add_argument("--view", action="store_true",
                   help="serve the live page of the session (printed URL; see jaxpalp view)")
    p.add_argument("--view-port", type=int, default=8765, metavar="N",
                   help="--view: TCP port on 127.0.0.1 (default 8765; 0: any free port)")
    add_foxglove_arguments(p)
    p.add_argument("--timeout", type=float, default=5.0, metavar="S",
                   help="zmq / ros2 rig: reply / heartbeat timeout (s, default 5)")
    p.add_argument("--watchdog", type=float, default=None, metavar="S",
                   help="zmq / ros2 rig: abort a sweep not finished S s after the duration the rig "
                        "announced, heartbeats or not (default 10; with --resume: at most "
                        "the logged one)")
    p.add_argument("--curve-server-key", default=None, metavar="Z85",
                   help="zmq rig: the server's CurveZMQ public key (encrypts the link)")
    p.add_argument("--curve-keyfile", default=None, metavar="FILE",
                   help="zmq rig: this client's CurveZMQ key pair (JSON {public, secret}, "
                        "Z85; created if missing), the key a rig-server --curve-clients "
                        "list admits")
