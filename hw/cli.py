"""``jaxpalp palpate`` (a session on a rig) and ``jaxpalp rig-server`` (the reference server).

::

    jaxpalp palpate --rig sim|replay:PATH|zmq:ENDPOINT [--depth MM | --no-nodule]
                    [--nodule-x MM --nodule-y MM] [--seed N] [--model MODEL.nc]
                    [--rule min_variance|eig|fixed|random] --log DIR [--json] [--resume]
    jaxpalp rig-server [--endpoint tcp://127.0.0.1:5555] [same phantom options]

Sensor tables: ``--model MODEL.nc`` reads a fitted model (``models.read_netcdf``, the
file ``fitting.save`` writes) and converts it with ``models.to_table``; without it, the
shipped model fitted on the simulator (``models.default_tables``) for the default
``--sim-model physics``, or the shipped synthetic tables
(``jaxpalp.io.load_synthetic_tables``) for ``--sim-model table``, whose simulated rig
samples from the same tables the controller uses.

``--resume`` continues the session of ``--log DIR`` after a crash, with the options it
was started with (stored in the log header).
"""

from __future__ import annotations

import argparse
import json
import sys

from jaxpalp.controller import RULES


def _phantom_args(p: argparse.ArgumentParser) -> None:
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
                   help="force limit (N) that aborts a sweep (default 15)")
    p.add_argument("--sim-pace", type=float, default=0.0, metavar="FACTOR",
                   help="simulated rig: a sweep takes FACTOR x its duration in wall-clock "
                        "time (0: as fast as possible, default; 1: real time)")


def register(subparsers) -> None:
    """Add the ``palpate`` and ``rig-server`` subcommands."""
    p = subparsers.add_parser("palpate", help="one autonomous palpation session on a rig")
    p.add_argument("--rig", default="sim", metavar="sim|replay:PATH|zmq:ENDPOINT",
                   help="the rig: the simulator (default), a run log to replay, or a rig "
                        "server's ZeroMQ endpoint")
    _phantom_args(p)
    p.add_argument("--rule", choices=RULES, default="min_variance",
                   help="longitudinal stiffness rule (default: the paper's min_variance)")
    p.add_argument("--log", required=True, metavar="DIR", help="run log directory")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object at the end (per-sweep lines go to stderr)")
    p.add_argument("--resume", action="store_true",
                   help="continue the crashed session of --log with its stored options")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S",
                   help="zmq rig: reply / heartbeat timeout (s, default 5)")
    p.add_argument("--watchdog", type=float, default=None, metavar="S",
                   help="zmq rig: abort a sweep not finished S s after the duration the rig "
                        "announced, heartbeats or not (default 10)")
    p.add_argument("--curve-server-key", default=None, metavar="Z85",
                   help="zmq rig: the server's CurveZMQ public key (encrypts the link)")
    p.add_argument("--curve-keyfile", default=None, metavar="FILE",
                   help="zmq rig: this client's CurveZMQ key pair (JSON {public, secret}, "
                        "Z85; created if missing), the key a rig-server --curve-clients "
                        "list admits")
    p.set_defaults(func=_palpate)

    s = subparsers.add_parser("rig-server",
                              help="serve a simulated rig over ZeroMQ (the reference server)")
    s.add_argument("--endpoint", default="tcp://127.0.0.1:5555",
                   help="bind endpoint (default tcp://127.0.0.1:5555; port * picks one)")
    _phantom_args(s)
    s.add_argument("--idle-timeout", type=float, default=None, metavar="S",
                   help="stop after S seconds without a request (default: never)")
    s.add_argument("--curve-keyfile", default=None, metavar="FILE",
                   help="CurveZMQ key pair (JSON {public, secret}, Z85); created if missing")
    s.add_argument("--curve-clients", default=None, metavar="FILE",
                   help="with --curve-keyfile: admit only the clients whose CurveZMQ public "
                        "keys (Z85, one per line; lines starting with # ignored) are in FILE")
    s.set_defaults(func=_serve)


# -- composition ---------------------------------------------------------------------------


def _tables(model_path: str | None, sim_model: str):
    """(grid, {direction: MixtureTable}, description) for the options."""
    if model_path is not None:
        import models
        from jaxpalp.grid import Grid

        fitted = models.read_netcdf(model_path)
        grid = getattr(fitted, "grid", None) or Grid.paper()
        return grid, {d: models.to_table(fitted, grid, d) for d in ("lateral", "longitudinal")}, \
            {"source": "model", "path": model_path}
    if sim_model == "physics":
        import models
        from jaxpalp.grid import Grid

        grid = Grid.paper()
        return grid, models.default_tables(grid), {"source": "models.default_tables"}
    from jaxpalp.io import load_synthetic_tables

    grid, tables, _ = load_synthetic_tables()
    return grid, tables, {"source": "synthetic"}


def _safety(args):
    from .rig import SafetyLimits

    over = {"max_force_n": args.max_force, "watchdog_s": getattr(args, "watchdog", None)}
    return SafetyLimits(**{k: v for k, v in over.items() if v is not None})


def _sim_rig(args, grid, tables):
    from .simrig import SimRig

    depth = None if args.no_nodule else args.depth
    return SimRig(depth, (args.nodule_x, args.nodule_y), seed=args.seed, model=args.sim_model,
                  grid=grid, tables=tables, safety=_safety(args), pace=args.sim_pace)


def _rig(args, grid, tables):
    spec = args.rig
    if spec == "sim":
        return _sim_rig(args, grid, tables)
    if spec.startswith("replay:"):
        from .replay import ReplayRig

        return ReplayRig(spec[len("replay:"):])
    if spec.startswith("zmq:"):
        from .zmq_client import ZmqRig

        key = None if args.curve_server_key is None else args.curve_server_key.encode()
        pair = None
        if args.curve_keyfile is not None:
            if key is None:
                raise ValueError("--curve-keyfile: expected --curve-server-key too (the "
                                 "client's key pair is only used on a CurveZMQ link)")
            pair = _curve_keys(args.curve_keyfile)
            print(f"jaxpalp palpate: CurveZMQ client key {pair[0].decode()}",
                  file=sys.stderr, flush=True)
        return ZmqRig(spec[len("zmq:"):], timeout_s=args.timeout,
                      watchdog_s=_safety(args).watchdog_s, curve_server_key=key,
                      curve_keypair=pair)
    raise ValueError(f"--rig: expected sim, replay:PATH or zmq:ENDPOINT, got {spec!r}")


_STORED = ("rig", "depth", "no_nodule", "nodule_x", "nodule_y", "seed", "sim_model", "model",
           "max_force", "sim_pace", "rule", "timeout", "watchdog", "curve_server_key",
           "curve_keyfile")


def _palpate(args) -> int:
    from jaxpalp import Controller

    from .rig import RigError
    from .runlog import read_log
    from .runner import resume, run_session

    out = sys.stderr if args.json else sys.stdout

    def emit(line: str) -> None:
        print(line, file=out, flush=True)

    if args.resume:
        header, _, _ = read_log(args.log)
        stored = header.get("options", {})
        for k in _STORED:
            if k in stored:
                setattr(args, k, stored[k])
    grid, tables, source = _tables(args.model, args.sim_model)
    ctrl = Controller(grid, tables["lateral"], tables["longitudinal"], rule=args.rule)
    try:
        rig = _rig(args, grid, tables)
    except RigError as e:  # e.g. a ZeroMQ rig that does not answer the handshake
        print(f"jaxpalp palpate: rig error: {e}", file=sys.stderr)
        return 1
    try:
        if args.resume:
            res = resume(args.log, rig, ctrl, progress=emit)
        else:
            options = {k: getattr(args, k) for k in _STORED}
            options["tables"] = source
            emit(f"jaxpalp palpate: rig {rig.describe()['kind']}, rule {args.rule}, tables "
                 f"{source['source']}, log {args.log}")
            res = run_session(rig, ctrl, args.log, seed=args.seed, safety=_safety(args),
                              progress=emit, options=options)
    except RigError as e:
        print(f"jaxpalp palpate: rig error: {e} (log kept in {args.log})", file=sys.stderr)
        return 1
    finally:
        rig.close()
    if args.json:
        json.dump(res.to_json(), sys.stdout)
        sys.stdout.write("\n")
    return 0 if res.status == "completed" else 3


def _client_keys(path: str) -> list[bytes]:
    """The admitted clients' public keys: one Z85 key per line; blank lines and lines
    starting with # are ignored (# is a Z85 character, so there are no trailing comments).
    ``ValueError`` for an empty list; each key is checked by RigServer."""
    with open(path) as fh:
        keys = [ln.strip() for ln in fh]
    keys = [k.encode() for k in keys if k and not k.startswith("#")]
    if not keys:
        raise ValueError(f"--curve-clients: expected at least one Z85 public key in {path}")
    return keys


def _curve_keys(path: str) -> tuple[bytes, bytes]:
    import os

    import zmq

    if os.path.exists(path):
        with open(path) as fh:
            doc = json.load(fh)
        try:
            return doc["public"].encode(), doc["secret"].encode()
        except (KeyError, AttributeError):
            raise ValueError(f"--curve-keyfile: expected JSON with 'public' and 'secret' Z85 "
                             f"keys in {path}") from None
    public, secret = zmq.curve_keypair()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as fh:
        json.dump({"public": public.decode(), "secret": secret.decode()}, fh)
    return public, secret


def _serve(args) -> int:
    from .zmq_server import RigServer

    if args.curve_clients is not None and not args.curve_keyfile:
        raise ValueError("--curve-clients: expected --curve-keyfile too (clients are "
                         "authenticated on a CurveZMQ link only)")
    keys = {}
    if args.curve_keyfile:
        public, secret = _curve_keys(args.curve_keyfile)
        keys = {"curve_public_key": public, "curve_secret_key": secret}
    if args.curve_clients is not None:
        keys["curve_allowed_clients"] = _client_keys(args.curve_clients)
    grid, tables, source = _tables(args.model, args.sim_model)
    rig = _sim_rig(args, grid, tables)
    server = RigServer(rig, args.endpoint, idle_timeout_s=args.idle_timeout, **keys)
    auth = (f", {len(keys['curve_allowed_clients'])} client key(s) admitted"
            if "curve_allowed_clients" in keys else ", any client")
    print(f"jaxpalp rig-server: serving a {rig.model} SimRig on {server.endpoint}"
          + (f" (CurveZMQ, server key {keys['curve_public_key'].decode()}{auth})"
             if keys else ""), flush=True)
    try:
        server.serve()
    except KeyboardInterrupt:
        pass
    return 0
