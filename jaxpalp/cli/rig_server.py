"""``jaxpalp rig-server``: serve a simulated rig over ZeroMQ (the reference server).

::

    jaxpalp rig-server [--endpoint tcp://127.0.0.1:5555] [--depth MM | --no-nodule]
                       [--nodule-x MM --nodule-y MM] [--seed N] [--sim-model physics|table]
                       [--curve-keyfile FILE [--curve-clients FILE]] [--idle-timeout S]
                       [--insecure]

The phantom options are ``jaxpalp palpate``'s; ``hw.zmq.server.RigServer`` answers the
requests, under the limits of ``--max-force`` / ``--watchdog`` (a client may only make
them stricter). An endpoint that is not loopback (``127.0.0.0/8``, ``::1``,
``localhost``, ``ipc://``, ``inproc://``) is refused without CurveZMQ and a client
allow-list (``--curve-keyfile`` and ``--curve-clients``) unless ``--insecure``. Needs the
``rig`` extra (pyzmq).
"""

from __future__ import annotations

import ipaddress
import re
import sys

from ._rig import add_phantom_arguments, curve_keys, rig_tables, sim_rig

HELP = "serve a simulated rig over ZeroMQ (the reference server)"


def client_keys(path: str) -> list[bytes]:
    """The admitted clients' public keys: one Z85 key per line; blank lines and lines
    starting with # are ignored (# is a Z85 character, so there are no trailing comments).
    ``ValueError`` for an empty list; each key is checked by RigServer."""
    with open(path) as fh:
        keys = [ln.strip() for ln in fh]
    keys = [k.encode() for k in keys if k and not k.startswith("#")]
    if not keys:
        raise ValueError(f"--curve-clients: expected at least one Z85 public key in {path}")
    return keys


def is_loopback(endpoint: str) -> bool:
    """Whether a ZeroMQ bind endpoint is reachable from this host only (a host name other
    than ``localhost``, an interface name or ``*`` is not)."""
    if endpoint.startswith(("ipc://", "inproc://")):
        return True
    m = re.fullmatch(r"tcp://(.+):(\d+|\*)", endpoint)
    if m is None:
        return False
    host = m.group(1).strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_exposure(args) -> None:
    """Refuse a non-loopback endpoint without CurveZMQ and a client allow-list, unless
    ``--insecure`` (then warn on stderr).

    Raises:
        ValueError: naming ``--endpoint`` and what it needs.
    """
    if is_loopback(args.endpoint) or (args.curve_keyfile and args.curve_clients):
        return
    if not args.insecure:
        raise ValueError(f"--endpoint: {args.endpoint} is reachable from other hosts; "
                         "expected --curve-keyfile and --curve-clients (encryption and a "
                         "client allow-list) to serve it, or --insecure to serve it anyway")
    print(f"jaxpalp rig-server: WARNING: serving {args.endpoint} without "
          f"{'a client allow-list' if args.curve_keyfile else 'CurveZMQ'} (--insecure): "
          "any host that reaches it may move the probe", file=sys.stderr, flush=True)


def _curve_options(args) -> dict:
    """RigServer's CurveZMQ keyword arguments for the options (empty: a plain link)."""
    if args.curve_clients is not None and not args.curve_keyfile:
        raise ValueError("--curve-clients: expected --curve-keyfile too (clients are "
                         "authenticated on a CurveZMQ link only)")
    keys = {}
    if args.curve_keyfile:
        public, secret = curve_keys(args.curve_keyfile)
        keys = {"curve_public_key": public, "curve_secret_key": secret}
    if args.curve_clients is not None:
        keys["curve_allowed_clients"] = client_keys(args.curve_clients)
    return keys


def make_server(args):
    """The ``hw.zmq.server.RigServer`` of the options (bound, not serving yet) and the
    line that announces it ("jaxpalp rig-server: serving a ... SimRig on ENDPOINT ...")."""
    from jaxpalp.extras import import_extra

    check_exposure(args)
    keys = _curve_options(args)
    import_extra("zmq", "rig")  # names the extra before hw.zmq.server needs pyzmq
    from hw.zmq.server import RigServer

    grid, tables, _, _ = rig_tables(args)
    rig = sim_rig(args, grid, tables)
    server = RigServer(rig, args.endpoint, idle_timeout_s=args.idle_timeout, **keys)
    auth = (f", {len(keys['curve_allowed_clients'])} client key(s) admitted"
            if "curve_allowed_clients" in keys else ", any client")
    banner = (f"jaxpalp rig-server: serving a {rig.model} SimRig on {server.endpoint}"
              + (f" (CurveZMQ, server key {keys['curve_public_key'].decode()}{auth})"
                 if keys else ""))
    return server, banner


def run(args) -> int:
    """Serve until ``--idle-timeout`` or Ctrl-C; exit 0."""
    server, banner = make_server(args)
    print(banner, flush=True)
    try:
        server.serve()
    except KeyboardInterrupt:
        pass
    return 0


def add_arguments(s) -> None:
    """The ``rig-server`` options."""
    s.add_argument("--endpoint", default="tcp://127.0.0.1:5555",
                   help="bind endpoint (default tcp://127.0.0.1:5555; port * picks one)")
    add_phantom_arguments(s)
    s.add_argument("--idle-timeout", type=float, default=None, metavar="S",
                   help="stop after S seconds without a request (default: never)")
    s.add_argument("--curve-keyfile", default=None, metavar="FILE",
                   help="CurveZMQ key pair (JSON {public, secret}, Z85); created if missing")
    s.add_argument("--curve-clients", default=None, metavar="FILE",
                   help="with --curve-keyfile: admit only the clients whose CurveZMQ public "
                        "keys (Z85, one per line; lines starting with # ignored) are in FILE")
    s.add_argument("--watchdog", type=float, default=None, metavar="S",
                   help="stop a sweep whose client sent nothing for S s, or that runs S s "
                        "past its announced duration (default 10)")
    s.add_argument("--insecure", action="store_true",
                   help="serve a non-loopback endpoint without CurveZMQ and a client "
                        "allow-list (refused otherwise)")
