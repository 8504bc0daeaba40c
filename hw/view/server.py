"""The live view's HTTP server: the standard library's ``ThreadingHTTPServer``, polled.

Routes (GET only, bound to 127.0.0.1 by default):

* ``/``: the page (``static/index.html``), its script and style sheet under ``/static/``;
  the page draws every figure itself as SVG: nothing is fetched from elsewhere.
* ``/api/state[?since=KEY]``: the log's state (:func:`hw.view.state.state`) as JSON, with
  its ``key`` (it changes when the log's files change or its writer comes or goes); with
  ``since`` equal to the current key only ``{"unchanged": true}``. The page polls it every
  0.25 s, so a record appended is on the page within about half a second.
* ``/api/signal?file=sweeps/sweep_NNNN.nc``: the curves of a recording the log names
  (:func:`hw.view.signal.signal_curves`), read through :func:`hw.runlog.load_recording`
  (name and SHA-256 checked), cached per file and digest;
* ``/api/tactile?file=...``: the tactile map at the logged peak of such a recording
  (:func:`hw.view.signal.tactile_at_peak`; the page asks for the last lateral sweep's,
  the sweep whose tactile map gives x_n);
* ``/api/survey_map?sweep=N``: a survey's P(nodule) map after its N-th sweep
  (:func:`hw.view.survey.survey_map`, from the replay the state's map comes from).

Why the standard library: the page needs a few JSON routes and three files; polling a
stat() of the log is simpler and as prompt as inotify or server-sent events at this rate,
and it adds no dependency to a rig's computer.
"""

from __future__ import annotations

import errno
import json
import os
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from urllib.parse import parse_qs, urlparse

from .state import LogFollower, state, writer_holds_lock
from .survey import SurveyReplay

#: The page's files (served from the package, nothing else).
STATIC = {"index.html": "text/html; charset=utf-8", "view.js": "text/javascript; charset=utf-8",
          "view.css": "text/css; charset=utf-8"}
DEFAULT_PORT = 8765


def _static(name: str) -> bytes:
    return resources.files("hw.view").joinpath("static", name).read_bytes()


class _Handler(BaseHTTPRequestHandler):
    server: _Server

    def log_message(self, format, *args):  # noqa: A002 - the stdlib's signature
        pass

    def _send(self, body: bytes, ctype: str, status: int = 200) -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(body)

    def _json(self, obj, status: int = 200) -> None:
        self._send(json.dumps(obj, allow_nan=False).encode(), "application/json", status)

    def do_GET(self):  # noqa: N802 - the stdlib's name
        url = urlparse(self.path)
        try:
            if url.path in ("/", "/index.html"):
                self._send(_static("index.html"), STATIC["index.html"])
            elif url.path.startswith("/static/") and url.path[8:] in STATIC:
                self._send(_static(url.path[8:]), STATIC[url.path[8:]])
            elif url.path == "/api/state":
                st = self.server.view.state()
                since = parse_qs(url.query).get("since", [None])[0]
                self._json({"unchanged": True, "key": st["key"]} if since == st["key"] else st)
            elif url.path == "/api/survey_map":
                n = parse_qs(url.query).get("sweep", [""])[0]
                if not n.isdigit():
                    raise ValueError(f"sweep: expected a sweep number, got {n!r}")
                self._json(self.server.view.survey_map(int(n)))
            elif url.path in ("/api/signal", "/api/tactile"):
                name = parse_qs(url.query).get("file", [""])[0]
                self._json(self.server.view.signal(name, url.path == "/api/tactile"))
            else:
                self._json({"error": f"no such page: {url.path}"}, HTTPStatus.NOT_FOUND)
        except BrokenPipeError:  # pragma: no cover - the browser went away
            pass
        except (ValueError, OSError) as e:
            self._json({"error": str(e)}, HTTPStatus.UNPROCESSABLE_ENTITY)
        except Exception as e:  # noqa: BLE001 - the page shows it; the server goes on
            self._json({"error": f"{type(e).__name__}: {e}"}, HTTPStatus.INTERNAL_SERVER_ERROR)


class _Server(ThreadingHTTPServer):
    # request threads are joined on close: one may be running a JAX computation (the
    # curves), which must not be left running while the interpreter exits
    daemon_threads = False
    block_on_close = True
    allow_reuse_address = False
    view: ViewServer


class ViewServer:
    """Serve the live page of one run log.

    Args:
        log: the run log directory.
        port: TCP port (0: any free one).
        host: address to bind (default loopback only).
        wait: accept a directory that holds no log yet (the page says "waiting").
        make_surveyor: for a survey's log, builds its :class:`jaxpalp.survey.Surveyor`
            from the log's header (``jaxpalp.cli.survey.surveyor_of_header``), whose
            replay of the logged sweeps gives the page's P(nodule) map
            (:class:`hw.view.survey.SurveyReplay`); None: the page has no map.

    Raises:
        FileNotFoundError: no run log there (unless ``wait``).
        ValueError: another schema or version, corruption before the last record, or a
            port in use.
    """

    def __init__(self, log: str | os.PathLike, port: int = DEFAULT_PORT,
                 host: str = "127.0.0.1", *, wait: bool = False, make_surveyor=None):
        self.path = Path(log)
        self.replay = SurveyReplay(self.path, make_surveyor)
        self.follower = LogFollower(self.path, wait=wait)
        if not (isinstance(port, int) and 0 <= port < 65536):
            raise ValueError(f"port: expected an integer in [0, 65535], got {port!r}")
        try:
            self._httpd = _Server((host, port), _Handler)
        except OSError as e:
            if e.errno == errno.EADDRINUSE:
                raise ValueError(f"port: {host}:{port} is in use; expected a free port "
                                 "(--port N, or 0 for any free one)") from None
            raise ValueError(f"port: cannot listen on {host}:{port} ({e})") from None
        self._httpd.view = self
        self._thread: threading.Thread | None = None
        self._signal_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._state: tuple | None = None
        self._signals: dict[tuple[str, str], dict] = {}

    @property
    def url(self) -> str:
        host, port = self._httpd.server_address[:2]
        return f"http://{host}:{port}/"

    def state(self) -> dict:
        """The page's state of the log now (computed again only when the log changed or
        its writer came or went)."""
        snap = self.follower.snapshot()
        key = (snap.version, writer_holds_lock(self.path))
        with self._state_lock:
            if self._state is None or self._state[0] != key:
                self._state = (key, {**state(snap, self.path, key[1], self.replay),
                                     "key": f"{key[0]}/{key[1]}"})
            return self._state[1]

    def survey_map(self, sweep: int) -> dict:
        """A survey log's P(nodule) map after its ``sweep``-th sweep (1-based).

        Raises:
            ValueError: not a survey's log, a sweep not yet observed, or no map to be made
                (as the state's ``map_error``).
        """
        from .survey import SURVEY_KIND, survey_map

        snap = self.follower.snapshot()
        if snap.header is None or snap.header.get("kind") != SURVEY_KIND:
            raise ValueError("sweep: expected a survey's run log")
        return survey_map(snap.header, snap.records, self.replay, sweep)

    def signal(self, name: str, tactile_only: bool = False) -> dict:
        """The curves of the recording ``name`` that a record of the log names (with
        ``tactile_only``: {file, sequence, direction, tactile} only).

        Raises:
            ValueError: a name no record holds, or a recording that fails its check.
        """
        from ..runlog import load_recording
        from .signal import signal_curves, tactile_at_peak

        snap = self.follower.snapshot()
        found = None
        for r in snap.records:
            ref = r.get("recording") if r["type"] in ("sweep", "abort") else None
            if ref is not None and ref.get("file") == name:
                found = r
        if found is None:
            raise ValueError(f"file: expected a recording named by the log, got {name!r}")
        ref = found["recording"]
        key = (ref["file"], ref["sha256"], tactile_only)
        with self._signal_lock:
            if key not in self._signals:
                rec = load_recording(self.path, ref)
                feats = found.get("features") if found["type"] == "sweep" else None
                if tactile_only:
                    out = {"direction": rec.direction, "tactile": tactile_at_peak(rec, feats)}
                else:
                    out = signal_curves(rec, feats)
                out.update(file=ref["file"], sequence=found.get("sequence"),
                           aborted=found["type"] == "abort")
                self._signals[key] = out
            return self._signals[key]

    def start(self) -> ViewServer:
        """Serve in a daemon thread (returns at once)."""
        self._thread = threading.Thread(target=self._httpd.serve_forever, daemon=True,
                                        name="jaxpalp-view")
        self._thread.start()
        return self

    def serve_forever(self) -> None:
        """Serve in this thread until :meth:`stop` (or Ctrl-C)."""
        self._httpd.serve_forever()

    def stop(self) -> None:
        """Stop serving, wait for the requests in progress, close the socket."""
        if self._thread is not None:
            self._httpd.shutdown()
            self._thread.join()
            self._thread = None
        self._httpd.server_close()

    def __enter__(self) -> ViewServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
