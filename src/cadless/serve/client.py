"""A small client of ``cadless serve`` (standard library ``urllib``), for capture and scripts.

Usage::

    c = ServeClient("http://127.0.0.1:8765")
    scan_id = c.start_live(out, header)            # header: scan.json without frames
    c.post_frame(scan_id, color_png, depth_png, {"flange2base": f2b, "time_s": t})
    c.finish(scan_id)
    doc = c.wait(scan_id)                          # {"status": "done", "out": ..., ...}
"""

from __future__ import annotations

import json
import time
import urllib.error
import urllib.request
import uuid
from typing import Any

from cadless.errors import InputError, StageError


class ServeError(StageError):
    """The service answered with an error (its one-line message, and the HTTP status)."""

    def __init__(self, message: str, status: int):
        super().__init__(message)
        self.status = status


class ServeClient:
    """Requests to one service (``url``: its base, e.g. ``http://127.0.0.1:8765``)."""

    def __init__(self, url: str, timeout_s: float = 60.0):
        self.url, self.timeout_s = url.rstrip("/"), timeout_s

    def _request(self, method: str, path: str, body: bytes | None = None, content_type: str | None = None) -> Any:
        req = urllib.request.Request(self.url + path, data=body, method=method)
        if content_type:
            req.add_header("Content-Type", content_type)
        try:
            with urllib.request.urlopen(req, timeout=self.timeout_s) as resp:
                data = resp.read()
                kind = resp.headers.get("Content-Type", "")
        except urllib.error.HTTPError as exc:
            try:
                msg = json.loads(exc.read()).get("error", exc.reason)
            except (ValueError, AttributeError):
                msg = exc.reason
            raise ServeError(f"{method} {path}: {msg}", exc.code) from None
        except (urllib.error.URLError, OSError) as exc:
            raise InputError(f"{self.url}: cannot reach the service ({getattr(exc, 'reason', exc)})") from None
        return json.loads(data) if kind.startswith("application/json") else data.decode()

    def health(self) -> dict[str, Any]:
        return self._request("GET", "/health")

    def start_folder(self, out: str, scan_dir: str, **options: Any) -> str:
        """A finished scan folder; returns the scan's id."""
        body = json.dumps({"out": str(out), "scan_dir": str(scan_dir), **options}).encode()
        return self._request("POST", "/scans", body, "application/json")["id"]

    def start_live(self, out: str, header: dict[str, Any], job: dict[str, Any] | None = None, **options: Any) -> str:
        """A live scan (``header``: ``scan.json`` without ``frames``); returns its id."""
        doc = {"out": str(out), "scan": {k: v for k, v in header.items() if k != "frames"}, **options}
        if job is not None:
            doc["job"] = job
        return self._request("POST", "/scans", json.dumps(doc).encode(), "application/json")["id"]

    def post_frame(self, scan_id: str, color_png: bytes, depth_png: bytes, meta: dict[str, Any]) -> int:
        """One frame (PNG bytes; ``meta``: ``flange2base`` 4x4 list, ``time_s``); returns its index."""
        boundary = uuid.uuid4().hex
        parts = [("color", "color.png", "image/png", color_png), ("depth", "depth.png", "image/png", depth_png),
                 ("meta", "meta.json", "application/json", json.dumps(meta).encode())]
        body = b"".join(f"--{boundary}\r\nContent-Disposition: form-data; name=\"{n}\"; filename=\"{f}\"\r\n"
                        f"Content-Type: {t}\r\n\r\n".encode() + data + b"\r\n" for n, f, t, data in parts)
        body += f"--{boundary}--\r\n".encode()
        return self._request("POST", f"/scans/{scan_id}/frames", body,
                             f"multipart/form-data; boundary={boundary}")["index"]

    def finish(self, scan_id: str) -> dict[str, Any]:
        return self._request("POST", f"/scans/{scan_id}/finish", b"")

    def status(self, scan_id: str) -> dict[str, Any]:
        return self._request("GET", f"/scans/{scan_id}")

    def program(self, scan_id: str) -> str:
        return self._request("GET", f"/scans/{scan_id}/program")

    def wait(self, scan_id: str, timeout_s: float = 600.0, poll_s: float = 0.02) -> dict[str, Any]:
        """Poll until the scan is ``done`` or ``failed``; returns its document."""
        end = time.monotonic() + timeout_s
        while True:
            doc = self.status(scan_id)
            if doc["status"] in ("done", "failed"):
                return doc
            if time.monotonic() > end:
                raise StageError(f"scan {scan_id}: still {doc['status']} after {timeout_s:g} s")
            time.sleep(poll_s)


class LiveFeed:
    """Frames handed to a service as a capture writes them (``cadless capture --serve URL``).

    Parameters
    ----------
    client : ServeClient
    out : str
        The run folder the service writes.
    options : dict
        More fields of ``POST /scans`` (``poses``, ``job``, ``overwrite``).
    """

    def __init__(self, client: ServeClient, out: str, **options: Any):
        self.client, self.out, self.options = client, out, options
        self.scan_id: str | None = None

    def start(self, header: dict[str, Any]) -> None:
        self.scan_id = self.client.start_live(self.out, header, **self.options)

    def frame(self, color_png: bytes, depth_png: bytes, meta: dict[str, Any]) -> None:
        assert self.scan_id is not None, "start() first"
        self.client.post_frame(self.scan_id, color_png, depth_png, meta)

    def finish(self) -> None:
        assert self.scan_id is not None, "start() first"
        self.client.finish(self.scan_id)
