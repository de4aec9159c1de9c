"""The live view of a run (``cadless run SCAN --out OUT --view``): what the scan covers while it
is fused, in the same browser page as ``cadless pick``.

:class:`LiveView` is a :class:`~cadless.observe.RunObserver`: each report of the pipeline
becomes an event (the scan's camera; per fused frame its ``cam2base``, a thumbnail of the
colour image and its depth back-projected to coloured points in the base frame, thinned to
at most :data:`FRAME_POINTS`; the working volume; the fused model; the workpiece; the
planned path; the end). The page polls ``/api/live?since=N`` and draws the new events.
"""

from __future__ import annotations

import base64
import logging
import threading
from typing import Any

import numpy as np

from cadless.camera import pixel_rays, unproject
from cadless.surface import PointSet
from cadless.view import payload
from cadless.view.summary import program_summary

log = logging.getLogger(__name__)

#: Most back-projected points a frame adds to the live view (a 1280 x 720 depth image has 0.9 M).
FRAME_POINTS = 6000
#: Width of the colour thumbnail of each frame, pixels.
THUMB_WIDTH = 240
#: Depth of the drawn camera frustum, metres.
FRUSTUM_M = 0.06


def depth_points(depth: np.ndarray, color: np.ndarray, camera: Any, cam2base: np.ndarray,
                 max_points: int = FRAME_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """A depth image back-projected to the base frame on a regular pixel grid.

    Parameters
    ----------
    depth : (H, W) uint16, depth units (metres = value / ``camera.depth_scale``), 0 = none
    color : (H, W, 3) uint8 RGB
    camera : CameraIntrinsics
    cam2base : (4, 4) float64
    max_points : int
        The grid stride is chosen so that at most about this many pixels are sampled.

    Returns
    -------
    points_base : (N, 3) float64, metres
    rgb : (N, 3) float64 in [0, 1]
    """
    h, w = depth.shape
    stride = max(1, int(np.ceil(np.sqrt(h * w / max_points))))
    v, u = np.mgrid[0:h:stride, 0:w:stride]
    z = depth[v, u].astype(np.float64) / camera.depth_scale
    ok = z > 0
    u, v, z = u[ok], v[ok], z[ok]
    points_cam = unproject(camera, u, v, z)
    points_base = points_cam @ cam2base[:3, :3].T + cam2base[:3, 3]
    return points_base, color[v, u].astype(np.float64) / 255.0


def frustum_lines(camera: Any, cam2base: np.ndarray, depth_m: float = FRUSTUM_M) -> np.ndarray:
    """(5, 3) metres, base frame: the camera centre, then the image corners at ``depth_m``."""
    corners = np.array([[0, 0], [camera.width, 0], [camera.width, camera.height], [0, camera.height]], float)
    rays = pixel_rays(camera, corners[:, 0], corners[:, 1]) * depth_m
    pts = np.vstack([np.zeros(3), rays])
    return pts @ cam2base[:3, :3].T + cam2base[:3, 3]


def thumbnail(color: np.ndarray, width: int = THUMB_WIDTH) -> str:
    """A JPEG data URL of an RGB image scaled to ``width`` pixels."""
    import cv2  # deferred: only the live view makes thumbnails

    h, w = color.shape[:2]
    small = cv2.resize(color, (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(small, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 80])
    return "data:image/jpeg;base64," + base64.b64encode(buf.tobytes()).decode("ascii") if ok else ""


class LiveView:
    """Events of a running pipeline, served to the page (see the module docstring).

    Parameters
    ----------
    scan_label, out_label : str
        Shown on the page.
    """

    def __init__(self, scan_label: str = "", out_label: str = ""):
        self.scan_label, self.out_label = scan_label, out_label
        self.events: list[dict[str, Any]] = []
        self.done = threading.Event()
        self._lock = threading.Lock()
        self._camera: Any = None

    def _add(self, event: dict[str, Any]) -> None:
        with self._lock:
            event["seq"] = len(self.events)
            self.events.append(event)

    # ----------------------------------------------------------------- the observer side

    def scan(self, scan: Any) -> None:
        self._camera = scan.camera
        self._add({"type": "scan", "frames": len(scan.frames), "camera": scan.camera.to_json()})

    def working_volume(self, box: Any, source: str) -> None:
        self._add({"type": "volume", "box": payload.box(box.min_m, box.max_m), "source": source})

    def frame(self, index: int, color: np.ndarray, depth: np.ndarray, cam2base: np.ndarray, camera: Any) -> None:
        pts, rgb = depth_points(depth, color, camera, cam2base)
        self._add({"type": "frame", "index": int(index),
                   "cam2base": np.round(cam2base, 6).tolist(),
                   "frustum_mm": np.round(frustum_lines(camera, cam2base) * 1e3, 2).tolist(),
                   "points": payload.points(PointSet(pts, np.zeros_like(pts), rgb)),
                   "image": thumbnail(color)})

    def model(self, mesh: Any) -> None:
        self._add({"type": "model", "model": payload.mesh(mesh)})

    def workpiece(self, points: Any) -> None:
        wp = points.points_m
        self._add({"type": "workpiece", "workpiece": payload.points(points, 40_000),
                   "box": payload.box(wp.min(axis=0), wp.max(axis=0))})

    def trajectory(self, traj: Any) -> None:
        if traj is None:
            self._add({"type": "trajectory", "trajectory": None, "summary": None})
        else:
            self._add({"type": "trajectory", "trajectory": payload.trajectory(traj), "summary": program_summary(traj)})

    def finished(self, out: Any, error: str | None = None) -> None:
        self._add({"type": "finished", "out": str(out), "error": error})
        self.done.set()

    # --------------------------------------------------------------------- the page side

    def routes(self) -> dict[tuple[str, str], Any]:
        return {("GET", "/api/info"): lambda body, q: {"mode": "live", "scan": self.scan_label,
                                                      "run": self.out_label},
                ("GET", "/api/live"): lambda body, q: self.since(int((q.get("since") or ["0"])[0]))}

    def since(self, seq: int, batch: int = 16) -> dict[str, Any]:
        """The events from ``seq`` on, at most ``batch`` of them (the page asks again for more)."""
        with self._lock:
            seq = max(0, seq)
            events = self.events[seq:seq + batch]
            return {"events": events, "next": seq + len(events), "done": self.done.is_set()}
