"""The pinhole camera of a scan: intrinsics, projection and back-projection.

:class:`CameraIntrinsics` is the scan folder's ``camera`` object. The pinhole maths
(:func:`pixel_rays`, :func:`unproject`, :func:`project`, as kornia's ``PinholeCamera``) is
written once, here, for any :class:`Pinhole`: the intrinsics, the simulator's sensor
modes (:class:`cadless.scan.sensor.SensorMode`, which also gives its
:class:`CameraIntrinsics`) and the evaluation's posed views
(:class:`cadless.evaluate.distance.CameraView`). Pixel centres are at integer coordinates
(OpenCV, Open3D); the optical frame is x right, y down, z forward. This module is a leaf:
it imports no stage.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from cadless.errors import ScanFormatError
from cadless.safeio import short

#: Largest image accepted, pixels (checked in ``scan.json`` and in every PNG header before
#: anything is decoded): 16 MP is above every RGB-D camera's resolution (D415 colour
#: 1920x1080, Azure Kinect colour 4096x3072, Zivid 2+ 2448x2048).
MAX_IMAGE_PIXELS = 16 * 1024 * 1024


class Pinhole(Protocol):
    """What the pinhole maths reads of a camera: focal lengths and principal point, pixels."""

    fx: float
    fy: float
    cx: float
    cy: float


def pixel_rays(camera: Pinhole, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N, 3) float64, camera optical frame: ``((u - cx) / fx, (v - cy) / fy, 1)`` through
    pixels ``u``, ``v`` (N,) (a ray parameter along it is the depth along the optical axis)."""
    u = np.asarray(u)
    return np.stack([(u - camera.cx) / camera.fx, (np.asarray(v) - camera.cy) / camera.fy, np.ones(u.size)], 1)


def unproject(camera: Pinhole, u: np.ndarray, v: np.ndarray, depth_m: np.ndarray) -> np.ndarray:
    """(N, 3) float64, camera optical frame, metres: the points at depth ``depth_m`` (N,)
    along the optical axis seen at pixels ``u``, ``v`` (N,)."""
    d = np.asarray(depth_m, dtype=np.float64)
    return np.column_stack([(u - camera.cx) / camera.fx * d, (v - camera.cy) / camera.fy * d, d])


def project(camera: Pinhole, points_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates ``(u, v)``, each (N,) float64, of points (N, 3) in the camera
    optical frame (in front of the camera: z > 0)."""
    q = np.asarray(points_cam, dtype=np.float64)
    return q[:, 0] / q[:, 2] * camera.fx + camera.cx, q[:, 1] / q[:, 2] * camera.fy + camera.cy


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of the aligned colour+depth camera (pixels) and depth scale.

    ``depth_scale`` is depth-image units per metre: metres = value / depth_scale.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    depth_scale: float = 1000.0
    model: str = "Intel RealSense D415"

    def matrix(self) -> np.ndarray:
        """The 3x3 intrinsic matrix K, float64."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def to_json(self) -> dict[str, Any]:
        return {"model": self.model, "width": self.width, "height": self.height, "fx": self.fx,
                "fy": self.fy, "cx": self.cx, "cy": self.cy, "depth_scale": self.depth_scale}

    @classmethod
    def from_json(cls, d: Any, where: str = "scan.json camera") -> CameraIntrinsics:
        """Parse and validate the ``camera`` object of ``scan.json``."""
        if not isinstance(d, dict):
            raise ScanFormatError(f"{where}: expected an object, got {type(d).__name__}")
        vals: dict[str, Any] = {}
        for key in ("width", "height"):
            v = d.get(key)
            if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
                raise ScanFormatError(f"{where}.{key}: expected a positive integer, got {short(v)}")
            vals[key] = v
        if vals["width"] * vals["height"] > MAX_IMAGE_PIXELS:
            raise ScanFormatError(f"{where}: {vals['width']}x{vals['height']} images are larger than the "
                                  f"{MAX_IMAGE_PIXELS} pixels accepted")
        for key in ("fx", "fy", "cx", "cy", "depth_scale"):
            v = d.get(key, 1000.0 if key == "depth_scale" else None)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ScanFormatError(f"{where}.{key}: expected a finite number, got {short(v)}")
            if key in ("fx", "fy", "depth_scale") and v <= 0:
                raise ScanFormatError(f"{where}.{key}: expected a positive number, got {short(v)}")
            if abs(v) > 1e7:
                raise ScanFormatError(f"{where}.{key}: {v:g} is not a plausible pixel or unit value")
            vals[key] = float(v)
        return cls(model=str(d.get("model", "unknown")), **vals)

    def scaled(self, factor: float) -> CameraIntrinsics:
        """Intrinsics of the image resized by ``factor`` (e.g. 0.5 for half resolution)."""
        w, h = int(round(self.width * factor)), int(round(self.height * factor))
        sx, sy = w / self.width, h / self.height
        return CameraIntrinsics(w, h, self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5,
                                (self.cy + 0.5) * sy - 0.5, self.depth_scale, self.model)
