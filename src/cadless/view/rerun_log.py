"""``cadless run --rerun TARGET``: the same live reports logged to Rerun, the robotics logging viewer.

A :class:`~cadless.observe.RunObserver` on the Rerun SDK (optional extra ``rerun``:
``pip install 'cadless[rerun]'``, rerun-sdk 0.41). ``TARGET`` is a file ``*.rrd`` (open it
later with the ``rerun`` viewer), ``spawn`` (start a local viewer) or a viewer's gRPC
address (``rerun+http://HOST:9876/proxy``). Entities, base frame in metres:

- ``world/camera``: the camera pose per frame (``Transform3D`` from ``cam2base``) with its
  ``Pinhole``, the colour ``image`` and the ``depth`` image, on the ``frame`` timeline;
- ``world/volume``: the working volume; ``world/model``: the fused mesh;
  ``world/workpiece``: the extracted points; ``world/path/contact`` (one strip per
  segment, labelled) and ``world/path/travel`` (approach, retract, free travel).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cadless.errors import InputError

#: Contact strip colour per segment (the page's segment palette).
SEGMENT_COLOURS = [(217, 95, 2), (117, 112, 179), (231, 41, 138), (102, 166, 30), (230, 171, 2), (166, 118, 29)]


def _rerun() -> Any:
    try:
        import rerun as rr  # optional extra: imported only for --rerun
    except ImportError:
        raise InputError("--rerun: the Rerun SDK is not installed (pip install 'cadless[rerun]', "
                         "rerun-sdk 0.41)") from None
    return rr


class RerunLog:
    """Log a run to Rerun (see the module docstring).

    Parameters
    ----------
    target : str
        ``*.rrd`` file, ``spawn``, or a gRPC address.
    """

    def __init__(self, target: str):
        rr = self.rr = _rerun()
        self.stream = rr.RecordingStream("cadless")
        if target.endswith(".rrd"):
            self.stream.save(target)
        elif target == "spawn":
            self.stream.spawn()
        else:
            self.stream.connect_grpc(target)
        self.stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def _log(self, path: str, item: Any, static: bool = False) -> None:
        self.stream.log(path, item, static=static)

    def scan(self, scan: Any) -> None:
        c = scan.camera
        self._log("world/camera/image", self.rr.Pinhole(focal_length=[c.fx, c.fy], principal_point=[c.cx, c.cy],
                                                        width=c.width, height=c.height, image_plane_distance=0.05),
                  static=True)

    def working_volume(self, box: Any, source: str) -> None:
        self._log("world/volume", self.rr.Boxes3D(mins=[box.min_m], sizes=[box.max_m - box.min_m],
                                                  labels=[f"working volume ({source})"]), static=True)

    def frame(self, index: int, color: np.ndarray, depth: np.ndarray, cam2base: np.ndarray, camera: Any) -> None:
        rr = self.rr
        self.stream.set_time("frame", sequence=int(index))
        self._log("world/camera", rr.Transform3D(translation=cam2base[:3, 3], mat3x3=cam2base[:3, :3]))
        self._log("world/camera/image/rgb", rr.Image(color))
        self._log("world/camera/image/depth", rr.DepthImage(depth, meter=camera.depth_scale))

    def model(self, mesh: Any) -> None:
        self._log("world/model", self.rr.Mesh3D(vertex_positions=mesh.vertices_m, triangle_indices=mesh.triangles,
                                                vertex_normals=mesh.normals,
                                                vertex_colors=np.clip(mesh.colors * 255, 0, 255).astype(np.uint8)),
                  static=True)

    def workpiece(self, points: Any) -> None:
        self._log("world/workpiece", self.rr.Points3D(points.points_m, colors=[59, 125, 216], radii=0.0005),
                  static=True)

    def trajectory(self, traj: Any) -> None:
        if traj is None:
            return
        contact, travel = [], []
        segments = traj.split()
        for s in segments:
            contact.append(s.positions_m[s.contact])
            travel += [s.positions_m[:2], s.positions_m[-2:]]   # approach and retract
        ends = np.flatnonzero(np.diff(traj.segment)) if len(traj.segment) else []
        travel += [traj.positions_m[i:i + 2] for i in ends]      # free travel between segments
        colours = [SEGMENT_COLOURS[i % len(SEGMENT_COLOURS)] for i in range(len(contact))]
        self._log("world/path/contact", self.rr.LineStrips3D(contact, colors=colours,
                                                             labels=[f"{i}: {s.label}" for i, s in
                                                                     enumerate(segments)]), static=True)
        self._log("world/path/travel", self.rr.LineStrips3D(travel, colors=[154, 154, 154]), static=True)

    def finished(self, out: Any, error: str | None = None) -> None:
        self.stream.flush()
