"""``--foxglove``: what ``palpate``, ``calibrate`` and ``view`` share to publish a run log to
Foxglove (:class:`hw.foxglove.FoxgloveServer`, the ``foxglove`` extra)."""

from __future__ import annotations

import sys


def add_foxglove_arguments(p, what: str = "the session") -> None:
    """``--foxglove``, ``--foxglove-port``, ``--foxglove-host``, ``--foxglove-allow-remote``."""
    p.add_argument("--foxglove", action="store_true",
                   help=f"publish {what} live to Foxglove (a WebSocket server on "
                        "127.0.0.1; open ws://127.0.0.1:PORT in Foxglove with the layout "
                        "hw/foxglove/layout.json); needs the foxglove extra")
    p.add_argument("--foxglove-port", type=int, default=8766, metavar="N",
                   help="--foxglove: TCP port (default 8766; 0: any free port)")
    p.add_argument("--foxglove-host", default="127.0.0.1", metavar="ADDR",
                   help="--foxglove: address to listen on (default 127.0.0.1; another than "
                        "loopback only with --foxglove-allow-remote)")
    p.add_argument("--foxglove-allow-remote", action="store_true",
                   help="--foxglove: allow a non-loopback --foxglove-host (the server has no "
                        "authentication: anyone who reaches the port sees the run)")


def start_foxglove(args, command: str, *, wait: bool = True, make_surveyor=None):
    """The started server publishing ``args.log`` (or None without ``--foxglove``);
    ``make_surveyor``: a survey's (its P(nodule) map is published too)."""
    if not getattr(args, "foxglove", False):
        return None
    from hw.foxglove import FoxgloveServer

    server = FoxgloveServer(args.log, args.foxglove_port, args.foxglove_host,
                            allow_remote=args.foxglove_allow_remote, wait=wait,
                            make_surveyor=make_surveyor).start()
    print(f"jaxpalp {command}: Foxglove live server {server.url} (log {args.log})",
          file=sys.stderr, flush=True)
    return server
