"""The local web server of the viewer: the static page plus a small JSON API.

Python's own ``http.server`` (threaded), so the viewer adds no dependency; the page is
served from the package (``static/``: the page, its scripts and the vendored three.js) and
loads nothing from anywhere else: every response carries a Content-Security-Policy that
lets the browser fetch from this server only. It binds to 127.0.0.1 unless told otherwise.

A session object provides the API: ``routes()`` maps ``(method, path)`` to a function of the
decoded JSON body (None for GET) and the query, returning a JSON-able value or ``bytes``.
A :class:`~cadless.errors.CadlessError` becomes a 400 answer with its one-line message.
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Callable
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlsplit

from cadless.errors import CadlessError, InputError

log = logging.getLogger(__name__)

STATIC_DIR = Path(__file__).with_name("static")
#: Files the server hands out, by URL path (nothing else under the package is reachable).
CONTENT_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
                 ".css": "text/css; charset=utf-8", ".png": "image/png", ".LICENSE": "text/plain; charset=utf-8"}
#: The browser may fetch from this server only (no CDN, no font service, no telemetry).
CSP = ("default-src 'self'; script-src 'self' 'unsafe-inline'; style-src 'self' 'unsafe-inline'; "
       "img-src 'self' data: blob:; connect-src 'self'; object-src 'none'; base-uri 'none'; form-action 'none'")
#: Largest request body accepted, bytes (a job of a few hundred drawn points is tens of kB).
MAX_BODY = 4 * 1024 * 1024
DEFAULT_HOST = "127.0.0.1"

Route = Callable[[Any, dict[str, list[str]]], Any]


def _static_files() -> dict[str, Path]:
    files = {}
    for p in STATIC_DIR.iterdir():
        if p.is_file() and (p.suffix in CONTENT_TYPES or p.name.endswith(".LICENSE")):
            files[f"/static/{p.name}"] = p
    files["/"] = STATIC_DIR / "index.html"
    return files


class ViewServer:
    """Serve the viewer page and a session's API on ``host:port`` in a background thread.

    Parameters
    ----------
    session : object with ``routes() -> dict[(method, path), Route]``
    host : str
        Interface to bind (default 127.0.0.1: this machine only).
    port : int
        0 picks a free port.
    """

    def __init__(self, session: Any, host: str = DEFAULT_HOST, port: int = 0):
        routes = session.routes()
        files = _static_files()

        class Handler(_Handler):
            pass

        Handler.routes, Handler.files = routes, files
        try:
            self.httpd = ThreadingHTTPServer((host, port), Handler)
        except OSError as exc:
            raise InputError(f"--port {port}: cannot listen on {host}:{port} ({exc.strerror or exc})") from None
        self.httpd.daemon_threads = True
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        host, port = self.httpd.server_address[:2]
        return f"http://{'localhost' if host in ('127.0.0.1', '::1') else host}:{port}/"

    def start(self) -> ViewServer:
        self._thread = threading.Thread(target=self.httpd.serve_forever, name="cadless-view", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
        if self._thread is not None:
            self._thread.join(timeout=5)

    def __enter__(self) -> ViewServer:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()


class _Handler(BaseHTTPRequestHandler):
    routes: dict[tuple[str, str], Route] = {}
    files: dict[str, Path] = {}
    protocol_version = "HTTP/1.1"

    def log_message(self, fmt: str, *args: Any) -> None:  # noqa: D102 - quiet unless -vv
        log.debug("%s %s", self.address_string(), fmt % args)

    def do_GET(self) -> None:  # noqa: N802 - http.server's naming
        self._dispatch("GET")

    def do_POST(self) -> None:  # noqa: N802
        self._dispatch("POST")

    def _dispatch(self, method: str) -> None:
        url = urlsplit(self.path)
        if method == "GET" and url.path in self.files:
            p = self.files[url.path]
            ctype = CONTENT_TYPES.get(p.suffix, "text/plain; charset=utf-8")
            return self._send(HTTPStatus.OK, p.read_bytes(), ctype)
        if url.path == "/favicon.ico":
            return self._send(HTTPStatus.NO_CONTENT, b"", "image/x-icon")
        route = self.routes.get((method, url.path))
        if route is None:
            return self._json(HTTPStatus.NOT_FOUND, {"error": f"{method} {url.path}: no such page"})
        try:
            body = self._body() if method == "POST" else None
            result = route(body, parse_qs(url.query))
        except CadlessError as exc:
            return self._json(HTTPStatus.BAD_REQUEST, {"error": " ".join(str(exc).split())})
        except Exception as exc:  # noqa: BLE001 - one answer per request, the server keeps running
            log.exception("%s %s failed", method, url.path)
            return self._json(HTTPStatus.INTERNAL_SERVER_ERROR,
                              {"error": f"internal error: {type(exc).__name__}: {exc}"})
        if isinstance(result, bytes):
            return self._send(HTTPStatus.OK, result, "application/json")
        return self._json(HTTPStatus.OK, result)

    def _body(self) -> Any:
        n = int(self.headers.get("Content-Length") or 0)
        if n > MAX_BODY:
            raise InputError(f"request body of {n} bytes; at most {MAX_BODY} accepted")
        raw = self.rfile.read(n) if n else b"{}"
        try:
            return json.loads(raw)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InputError(f"request body: not JSON ({exc})") from None

    def _json(self, status: HTTPStatus, obj: Any) -> None:
        self._send(status, json.dumps(obj, separators=(",", ":")).encode(), "application/json")

    def _send(self, status: HTTPStatus, data: bytes, ctype: str) -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(data)))
        self.send_header("Content-Security-Policy", CSP)
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.end_headers()
        self.wfile.write(data)
