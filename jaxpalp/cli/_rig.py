"""What ``jaxpalp palpate``, ``jaxpalp rig-server`` and ``jaxpalp calibrate`` share: the
simulated phantom's options (a hidden nodule, or a phantom map), the safety limits, the
SimRig they build, CurveZMQ key files."""

from __future__ import annotations

import json
import os

from jaxpalp.jsonio import read_json


def add_phantom_arguments(p) -> None:
    """The simulated rig's options (nodule, seed, simulator, tables, safety, pace)."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--depth", type=float, default=4.0, metavar="MM",
                   help="simulated rig: depth of the hidden nodule (mm, default 4)")
    g.add_argument("--no-nodule", action="store_true", help="simulated rig: no nodule")
    p.add_argument("--nodule-x", type=float, default=20.0, metavar="MM",
                   help="simulated rig: nodule centre x (mm, default 20)")
    p.add_argument("--nodule-y", type=float, default=60.0, metavar="MM",
                   help="simulated rig: nodule centre y (mm, default 60)")
    p.add_argument("--seed", type=int, default=0, help="seed of the rig and the controller")
    p.add_argument("--sim-model", choices=("table", "physics"), default="physics",
                   help="simulated rig: run jaxpalp.sim's physics (default; the controller "
                        "uses the shipped model fitted on the simulator), or sample "
                        "prominences from the synthetic tables and render the recording (fast)")
    p.add_argument("--model", metavar="MODEL.nc", default=None,
                   help="fitted likelihood model (netCDF) for the sensor tables")
    p.add_argument("--max-force", type=float, default=None, metavar="N",
                   help="force limit (N) that aborts a sweep (default 15; with --resume: at "
                        "most the logged one)")
    p.add_argument("--sim-pace", type=float, default=0.0, metavar="FACTOR",
                   help="simulated rig: a sweep takes FACTOR x its duration in wall-clock "
                        "time (0: as fast as possible, default; 1: real time)")
    add_map_argument(p)


def add_map_argument(p, help_text: str | None = None) -> None:
    """``--phantom MAP.json``: a phantom map (``jaxpalp.lab.phantom_map``) for the simulated rig."""
    p.add_argument("--phantom", default=None, metavar="MAP.json",
                   help=help_text or "simulated rig: a phantom map (schema jaxpalp.phantom) "
                                     "whose nodules and surface the simulator uses, instead "
                                     "of --depth / --no-nodule / --nodule-x / --nodule-y")


def rig_tables(args):
    """The controller's :class:`~jaxpalp.cli.tables.Tables` for the rig options.

    ``--model MODEL.nc`` if given; else the shipped fitted model for the physics
    simulator (``--sim-model physics``), the synthetic tables for ``--sim-model table``
    (whose simulated rig samples from the same tables the controller uses).
    """
    from .tables import load_tables

    return load_tables("fitted" if args.sim_model == "physics" else "synthetic", args.model,
                       getattr(args, "longitudinal_zero", None) or "start")


def safety(args):
    """``hw.safety.SafetyLimits`` with the options given (``--max-force``, ``--watchdog``)."""
    from hw.safety import SafetyLimits

    over = {"max_force_n": args.max_force, "watchdog_s": getattr(args, "watchdog", None)}
    return SafetyLimits(**{k: v for k, v in over.items() if v is not None})


def map_sim_rig(args, phantom_map, grid, tables):
    """The ``hw.simrig.SimRig`` of a :class:`jaxpalp.lab.phantom_map.PhantomMap` (its nodules,
    thickness, material and surface) with the rig options (seed, model, safety, pace)."""
    from hw.simrig import SimRig
    from jaxpalp.lab.phantom_map import to_sim_phantom

    return SimRig(seed=args.seed, model=args.sim_model, grid=grid, tables=tables,
                  safety=safety(args), pace=args.sim_pace,
                  tissue_id=phantom_map.tissue_id or "sim-ecoflex-00-10",
                  phantom=to_sim_phantom(phantom_map))


def sim_rig(args, grid, tables):
    """The ``hw.simrig.SimRig`` of the phantom options (``--phantom`` if given)."""
    from hw.simrig import SimRig

    if getattr(args, "phantom", None):
        from jaxpalp.lab.phantom_map import load_map

        return map_sim_rig(args, load_map(args.phantom), grid, tables)
    depth = None if args.no_nodule else args.depth

    return SimRig(depth, (args.nodule_x, args.nodule_y), seed=args.seed, model=args.sim_model,
                  grid=grid, tables=tables, safety=safety(args), pace=args.sim_pace)


def curve_keys(path: str) -> tuple[bytes, bytes]:
    """The CurveZMQ (public, secret) key pair of a JSON key file (Z85), created if missing.

    The file holds a secret key: an existing one must be readable by its owner only (mode
    0600); a created one is.

    Raises:
        ValueError: the file holds no 'public' and 'secret' keys, or others than its
            owner may read or write it.
        MissingExtraError: pyzmq (the ``rig`` extra) is not installed.
    """
    from jaxpalp.extras import import_extra

    if os.path.exists(path):
        mode = os.stat(path).st_mode & 0o777
        if os.name == "posix" and mode & 0o077:
            raise ValueError(f"--curve-keyfile: expected mode 0600 (owner only) for the "
                             f"secret key in {path}, got {mode:04o}; chmod 600 it")
        doc = read_json(path, "--curve-keyfile")
        try:
            return doc["public"].encode(), doc["secret"].encode()
        except (KeyError, AttributeError):
            raise ValueError(f"--curve-keyfile: expected JSON with 'public' and 'secret' Z85 "
                             f"keys in {path}") from None
    public, secret = import_extra("zmq", "rig").curve_keypair()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as fh:
        json.dump({"public": public.decode(), "secret": secret.decode()}, fh)
    return public, secret


def ros2_rig(spec: str, timeout_s: float, limits):
    """The ``hw.ros2.Ros2Rig`` of ``--rig ros2:NAMESPACE`` (sent ``limits``: the session
    applies the stricter of these and the node's).

    Raises:
        ValueError: ``--rig``: a namespace that is not a ROS 2 name.
        MissingExtraError: rclpy (the ``ros2-rig`` extra) or the built jaxpalp_msgs is
            missing (the message says which and how to get it).
    """
    from hw.ros2.interface import check_namespace

    namespace = spec[len("ros2:"):]
    try:
        namespace = check_namespace(namespace)
    except ValueError as e:
        raise ValueError(f"--rig ros2:NAMESPACE: {e}") from None
    from hw.ros2 import import_rclpy

    import_rclpy()  # names the extra (or the build step) before hw.ros2.client needs it
    from hw.ros2.client import Ros2Rig

    return Ros2Rig(namespace, timeout_s=timeout_s, watchdog_s=limits.watchdog_s,
                   safety=limits)


def run_on_rig(command: str, log, rig, job, servers=()):
    """Run ``job()`` (a session, a survey) on ``rig`` with the run log ``log``; the rig is
    closed and ``servers`` (live view, Foxglove) stopped after it, whatever happens.

    Returns:
        (job's result, None), or (None, the exit code) after saying why on stderr: 1 for a
        rig error or a log another process holds, 130 for Ctrl-C (the rig was told to stop;
        ``--resume`` continues).
    """
    import sys

    from hw.errors import RigError
    from hw.runlog import RunLogBusy

    try:
        return job(), None
    except RigError as e:
        print(f"jaxpalp {command}: rig error: {e} (log kept in {log})", file=sys.stderr)
        return None, 1
    except RunLogBusy as e:
        print(f"jaxpalp {command}: {e}", file=sys.stderr)
        return None, 1
    except KeyboardInterrupt:
        print(f"jaxpalp {command}: interrupted; the rig was told to stop, log kept in "
              f"{log} (--resume continues it)", file=sys.stderr)
        return None, 130
    finally:
        rig.close()
        for server in servers:
            if server is not None:
                server.stop()
