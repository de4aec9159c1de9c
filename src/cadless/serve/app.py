"""``cadless serve``: the cell's warm service, a small local HTTP/JSON API (contracts section 7).

The standard library's ``ThreadingHTTPServer`` (no dependency to pin; a request is a few
JSON fields or one frame's two PNGs, so an async framework buys nothing here). Open3D and
the stages are imported once, at start. The API (docs/formats.md, "Service API"):

- ``GET /health`` -> ``{"status": "ok", "cadless", "uptime_s", "scans": {status: count}, "queue", "memory_mb"}``
- ``GET /metrics`` -> the same plus ``scans_done`` and the time from ``finish`` to the run folder
- ``POST /scans`` JSON ``{"out": DIR, "scan_dir": DIR}`` or ``{"out": DIR, "scan": HEADER, "job": {...}}``
  (optional ``poses``, ``overwrite``) -> 201 ``{"id": ID, ...}``
- ``POST /scans/{id}/frames`` multipart ``color`` (PNG), ``depth`` (PNG), ``meta`` (JSON) -> ``{"index": i}``
- ``POST /scans/{id}/finish`` -> 202 the scan's document
- ``GET /scans/{id}`` -> ``{"status": "receiving|running|done|failed", "out", "error", "timings_s", ...}``
- ``GET /scans/{id}/program`` -> ``program.script`` (text/plain) once done
- ``GET /scans`` -> every scan's document

Errors answer ``{"error": one line}`` with 400 (bad input), 404 (no such scan or path),
409 (the scan cannot do that now), 413 (a body over the limit), 500 (a bug; the service
goes on).
"""

from __future__ import annotations

import json
import logging
import re
import threading
from email.parser import BytesParser
from email.policy import HTTP
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

from cadless.errors import CadlessError, InputError
from cadless.serve.jobs import ScanService, ScanStateError, UnknownScanError

log = logging.getLogger(__name__)

DEFAULT_PORT = 8765
DEFAULT_HOST = "127.0.0.1"
#: Largest request body: two 1280x720 PNGs are ~3 MB; a 4K pair stays under 64 MB.
MAX_BODY_BYTES = 64 * 1024 * 1024

_SCAN = re.compile(r"^/scans/([0-9a-f]{1,32})(/frames|/finish|/program)?$")


def parse_multipart(body: bytes, content_type: str) -> dict[str, bytes]:
    """The parts of a ``multipart/form-data`` body by field name (the standard library's MIME parser).

    Raises
    ------
    InputError
        If the body is not multipart/form-data.
    """
    if not content_type.lower().startswith("multipart/form-data"):
        raise InputError(f"frames: expected multipart/form-data (color, depth, meta), got {content_type or 'no type'}")
    msg = BytesParser(policy=HTTP).parsebytes(b"Content-Type: " + content_type.encode("latin-1") + b"\r\n\r\n" + body)
    if not msg.is_multipart():
        raise InputError("frames: the multipart body does not parse (boundary?)")
    parts: dict[str, bytes] = {}
    for part in msg.iter_parts():
        name = part.get_param("name", header="content-disposition")
        if name:
            parts[str(name)] = part.get_payload(decode=True) or b""
    return parts


class _Handler(BaseHTTPRequestHandler):
    server_version = "cadless-serve"
    service: ScanService  # set on the subclass made by make_server

    def log_message(self, fmt: str, *args: Any) -> None:  # the access log goes to logging, not stderr
        log.debug("%s %s", self.address_string(), fmt % args)

    # ------------------------------------------------------------ plumbing

    def _send(self, code: int, doc: Any, content_type: str = "application/json") -> None:
        body = doc.encode() if isinstance(doc, str) else json.dumps(doc).encode()
        self.send_response(code)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def _body(self) -> bytes:
        n = int(self.headers.get("Content-Length") or 0)
        if n > MAX_BODY_BYTES:
            raise _TooLarge(f"request body of {n} bytes is over the limit of {MAX_BODY_BYTES}")
        return self.rfile.read(n) if n > 0 else b""

    def _json(self) -> Any:
        try:
            return json.loads(self._body() or b"null")
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise InputError(f"request body: not JSON ({exc.msg if hasattr(exc, 'msg') else exc})") from None

    def _guard(self, fn: Any) -> None:
        try:
            fn()
        except _TooLarge as exc:
            self._send(HTTPStatus.REQUEST_ENTITY_TOO_LARGE, {"error": str(exc)})
        except UnknownScanError as exc:
            self._send(HTTPStatus.NOT_FOUND, {"error": str(exc)})
        except ScanStateError as exc:
            self._send(HTTPStatus.CONFLICT, {"error": str(exc)})
        except CadlessError as exc:
            self._send(HTTPStatus.BAD_REQUEST, {"error": " ".join(str(exc).split())})
        except Exception as exc:  # noqa: BLE001 - one bad request never stops the service
            log.exception("internal error answering %s %s", self.command, self.path)
            self._send(HTTPStatus.INTERNAL_SERVER_ERROR, {"error": f"internal error: {type(exc).__name__}: {exc}"})

    # ------------------------------------------------------------ routes

    def do_GET(self) -> None:  # noqa: N802 - the standard library's name
        self._guard(self._get)

    def do_POST(self) -> None:  # noqa: N802
        self._guard(self._post)

    def _get(self) -> None:
        path = self.path.split("?", 1)[0].rstrip("/") or "/"
        if path == "/health":
            return self._send(200, self.service.health())
        if path == "/metrics":
            return self._send(200, self.service.metrics())
        if path == "/scans":
            with self.service.lock:
                jobs = list(self.service.jobs.values())
            return self._send(200, {"scans": [j.to_json() for j in jobs]})
        m = _SCAN.match(path)
        if m and m.group(2) is None:
            return self._send(200, self.service.get(m.group(1)).to_json())
        if m and m.group(2) == "/program":
            job = self.service.get(m.group(1))
            program = job.out / "program.script"
            if job.status != "done" or not program.is_file():
                raise ScanStateError(f"scan {job.id}: no program (status {job.status})")
            return self._send(200, program.read_text(), "text/plain; charset=utf-8")
        self._send(HTTPStatus.NOT_FOUND, {"error": f"no such path: GET {path}"})

    def _post(self) -> None:
        path = self.path.split("?", 1)[0].rstrip("/")
        if path == "/scans":
            job = self.service.create(self._json())
            return self._send(HTTPStatus.CREATED, job.to_json())
        m = _SCAN.match(path)
        if m and m.group(2) == "/frames":
            parts = parse_multipart(self._body(), self.headers.get("Content-Type", ""))
            missing = [k for k in ("color", "depth", "meta") if k not in parts]
            if missing:
                raise InputError(f"frames: multipart field(s) {', '.join(missing)} missing (color, depth, meta)")
            try:
                meta = json.loads(parts["meta"] or b"{}")
            except (json.JSONDecodeError, UnicodeDecodeError):
                raise InputError("frames meta: not JSON") from None
            index = self.service.add_frame(m.group(1), parts["color"], parts["depth"], meta)
            return self._send(200, {"index": index})
        if m and m.group(2) == "/finish":
            self._body()
            return self._send(HTTPStatus.ACCEPTED, self.service.finish(m.group(1)).to_json())
        self._send(HTTPStatus.NOT_FOUND, {"error": f"no such path: POST {path}"})


class _TooLarge(Exception):
    pass


def make_server(service: ScanService, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT) -> ThreadingHTTPServer:
    """An HTTP server for ``service`` bound to ``host:port`` (port 0: any free one); not started."""
    handler = type("Handler", (_Handler,), {"service": service})
    server = ThreadingHTTPServer((host, port), handler)
    server.daemon_threads = True
    return server


def serve_in_thread(service: ScanService, host: str = DEFAULT_HOST, port: int = 0) -> tuple[ThreadingHTTPServer, str]:
    """Start a server in a background thread; returns it and its base URL (for tests and benches)."""
    server = make_server(service, host, port)
    threading.Thread(target=server.serve_forever, name="cadless-serve-http", daemon=True).start()
    h, p = server.server_address[:2]
    return server, f"http://{h}:{p}"
