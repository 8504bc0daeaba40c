"""``jaxpalp view``: a live browser page of a run log (a session, a calibration or a
survey).

::

    jaxpalp view LOGDIR [--port 8765] [--host 127.0.0.1] [--open]
    jaxpalp view LOGDIR --foxglove [--foxglove-port 8766]

Serves :class:`hw.view.ViewServer` until Ctrl-C and prints its URL. The page follows the
log as it is appended (another process's session, a resume) and shows a finished one the
same way; a survey's P(nodule) map replays the logged sweeps through the survey's belief
(``jaxpalp.cli.survey.surveyor_of_header``). Exit 2 (``jaxpalp COMMAND: error: ...``)
for a directory that is not a run log, a log of another schema version or corrupt before
its last line, or a port in use.
``--foxglove`` publishes the log to Foxglove instead (:class:`hw.foxglove.FoxgloveServer`:
the Foxglove SDK's WebSocket server, the ``foxglove`` extra), following it the same way.
"""

from __future__ import annotations

import sys

HELP = "a live browser page of a run log (session, calibration or survey)"


def add_arguments(p) -> None:
    """The ``view`` options."""
    p.add_argument("log", metavar="LOGDIR", help="run log directory")
    p.add_argument("--port", type=int, default=8765, metavar="N",
                   help="TCP port (default 8765; 0: any free port)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1: this computer only)")
    p.add_argument("--open", action="store_true", help="open the page in a browser")
    from ._foxglove import add_foxglove_arguments

    add_foxglove_arguments(p, "the log (instead of the page)")


def run(args) -> int:
    """Serve until Ctrl-C (exit 0)."""
    if args.foxglove:
        return _foxglove(args)
    from hw.view import ViewServer

    from .survey import surveyor_of_header

    server = ViewServer(args.log, args.port, args.host, make_surveyor=surveyor_of_header)
    print(f"jaxpalp view: {server.url} (log {args.log}; Ctrl-C stops)", flush=True)
    if args.open:
        import webbrowser

        webbrowser.open(server.url)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        print("jaxpalp view: stopped", file=sys.stderr)
    finally:
        server.stop()
    return 0


def _foxglove(args) -> int:
    from hw.foxglove import FoxgloveServer

    from .survey import surveyor_of_header

    server = FoxgloveServer(args.log, args.foxglove_port, args.foxglove_host,
                            allow_remote=args.foxglove_allow_remote,
                            make_surveyor=surveyor_of_header)
    print(f"jaxpalp view: Foxglove live server {server.url} (log {args.log}; Ctrl-C stops)",
          flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        print("jaxpalp view: stopped", file=sys.stderr)
    finally:
        server.stop()
    return 0
