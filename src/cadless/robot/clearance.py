"""A stand-in collision check: clearance spheres on the camera and the arm against the scan.

Until the cell model of the collision-checking work (issue 14) exists, a view or a joint
move is refused when one of a few spheres along the arm comes closer than its radius to
an obstacle point or to the table plane:

- the camera (D415 body 99 x 23 x 20 mm plus its mount on the flange): a sphere of
  ``camera_radius_m`` around the optical centre;
- the flange and the wrist (UR5e wrist links are about 90 mm across), the forearm and
  the upper arm sampled between the DH frame origins: spheres of ``link_radius_m``;
- the robot's own base and shoulder housing, a vertical capsule on the base axis, against
  the camera, flange and wrist spheres.

Obstacles are points: the reconstructed scene above the table and the space the scan
did not see inside the working volume (it may hold anything). The table is a plane.
This is deliberately conservative and coarse; everything outside the working volume
(fixtures, walls, the robot's own links against each other) is *not* checked.
:class:`CollisionChecker` is the interface a full cell model replaces it through.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from cadless.errors import InputError
from cadless.robot.kinematics import UR5E
from cadless.spatial import KDTree


class CollisionChecker(Protocol):
    """What view planning and plan execution ask of a collision model."""

    def pose_reason(self, joints_rad: np.ndarray) -> str | None:
        """None when the arm at ``joints_rad`` (6,) is clear, else a one-line reason."""

    def motion_reason(self, joints_from_rad: np.ndarray, joints_to_rad: np.ndarray) -> str | None:
        """None when the joint-space straight move (a UR ``movej``) is clear, else why not."""


#: The UR5e's base and shoulder housing as a vertical capsule on the base frame's z axis
#: (149 mm base diameter, shoulder axis at 162.5 mm): radius and top height, metres.
UR5E_BASE_RADIUS_M = 0.09
UR5E_BASE_TOP_M = 0.24


def distance_to_base_m(points_m: np.ndarray) -> np.ndarray:
    """(N,) distance of points to the robot base capsule's axis segment (z from 0 to the top)."""
    p = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    z = np.clip(p[:, 2], 0.0, UR5E_BASE_TOP_M)
    return np.linalg.norm(p - np.column_stack([np.zeros(len(p)), np.zeros(len(p)), z]), axis=1)


def robot_base_mesh(segments: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """The base capsule as a closed triangle mesh (a cylinder of the capsule's radius and top),
    (V, 3) float64 metres and (T, 3) int32, for occlusion tests: a line of sight through the
    robot's own base sees nothing."""
    a = np.linspace(0.0, 2 * math.pi, segments, endpoint=False)
    ring = np.column_stack([UR5E_BASE_RADIUS_M * np.cos(a), UR5E_BASE_RADIUS_M * np.sin(a), np.zeros(segments)])
    top = ring + [0.0, 0.0, UR5E_BASE_TOP_M]
    v = np.vstack([ring, top, [[0.0, 0.0, 0.0], [0.0, 0.0, UR5E_BASE_TOP_M]]])
    k = np.arange(segments)
    n = (k + 1) % segments
    side = np.concatenate([np.column_stack([k, n, segments + k]), np.column_stack([n, segments + n, segments + k])])
    caps = np.concatenate([np.column_stack([np.full(segments, 2 * segments), n, k]),
                           np.column_stack([np.full(segments, 2 * segments + 1), segments + k, segments + n])])
    return v, np.concatenate([side, caps]).astype(np.int32)


@dataclass(frozen=True)
class ClearanceConfig:
    """Sizes of the clearance spheres (metres) and the sampling of joint moves.

    Attributes
    ----------
    camera_radius_m : float
        Around the camera's optical centre: half the D415's 99 mm length plus 10 mm of
        mount and margin.
    link_radius_m : float
        Around the flange, the wrist and sampled points of the forearm and upper arm: a
        UR5e link's 45 mm radius plus 15 mm margin.
    table_margin_m : float
        Extra distance kept from the table plane.
    motion_step_rad : float
        A joint move is checked every this much of its largest joint change.
    """

    camera_radius_m: float = 0.06
    link_radius_m: float = 0.06
    table_margin_m: float = 0.01
    motion_step_rad: float = math.radians(3.0)

    def check(self) -> ClearanceConfig:
        for name in ("camera_radius_m", "link_radius_m", "table_margin_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 0.5):
                raise InputError(f"clearance {name}: expected 0-0.5 m, got {v!r}")
        if not (0.0 < self.motion_step_rad <= math.radians(30.0)):
            raise InputError(f"clearance motion_step_rad: expected 0-30 deg, got {self.motion_step_rad!r}")
        return self


class ClearanceSpheres:
    """Spheres on the arm against obstacle points and a table plane (see the module docstring).

    Parameters
    ----------
    obstacles_m : (K, 3) float64, metres, base frame
    table_normal, table_offset_m : (3,) float and float, or None
        The table plane ``normal . p + offset = 0`` (normal up); None: no table.
    cam2flange : (4, 4) float64
    robot : DHRobot, optional
        Default: the UR5e.
    cfg : ClearanceConfig
    """

    def __init__(self, obstacles_m: np.ndarray, table_normal: Any, table_offset_m: float | None,
                 cam2flange: np.ndarray, robot: Any = None, cfg: ClearanceConfig = ClearanceConfig()):
        self.cfg = cfg.check()
        self.robot = UR5E if robot is None else robot
        self.cam2flange = np.asarray(cam2flange, dtype=np.float64)
        pts = np.asarray(obstacles_m, dtype=np.float64).reshape(-1, 3)
        self._tree = KDTree(pts) if len(pts) else None
        self._normal = None if table_normal is None else np.asarray(table_normal, dtype=np.float64)
        self._offset = 0.0 if table_offset_m is None else float(table_offset_m)

    def spheres(self, joints_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """Centres (M, 3), radii (M,) and names of the spheres of the arm at ``joints_rad``."""
        frames = self.robot.link_frames(np.asarray(joints_rad, dtype=np.float64))
        origins = frames[:, :3, 3]
        cam = (frames[6] @ self.cam2flange)[:3, 3]
        centres = [cam, origins[6], origins[5], origins[4]]
        names = ["camera", "flange", "wrist 3", "wrist 2"]
        for a, b, name in ((origins[3], origins[4], "wrist 1"), (origins[2], origins[3], "forearm"),
                           (origins[1], origins[2], "upper arm")):
            for t in (0.0, 0.33, 0.67):
                centres.append(a + t * (b - a))
                names.append(name)
        radii = np.full(len(centres), self.cfg.link_radius_m)
        radii[0] = self.cfg.camera_radius_m
        return np.array(centres), radii, names

    def pose_reason(self, joints_rad: np.ndarray) -> str | None:
        c, r, names = self.spheres(joints_rad)
        if self._normal is not None:
            h = c @ self._normal + self._offset - r - self.cfg.table_margin_m
            k = int(np.argmin(h))
            if h[k] < 0:
                return (f"the {names[k]} would come {(h[k] + r[k] + self.cfg.table_margin_m) * 1e3:.0f} mm from "
                        f"the table (clearance {(r[k] + self.cfg.table_margin_m) * 1e3:.0f} mm)")
        tool = np.array([n in ("camera", "flange", "wrist 3", "wrist 2", "wrist 1") for n in names])
        db = distance_to_base_m(c[tool]) - r[tool] - UR5E_BASE_RADIUS_M
        if db.min() < 0:
            k = int(np.flatnonzero(tool)[np.argmin(db)])
            return f"the {names[k]} would hit the robot's own base (within {-db.min() * 1e3:.0f} mm)"
        if self._tree is not None:
            d, _ = self._tree.query(c)
            k = int(np.argmin(d - r))
            if d[k] < r[k]:
                return (f"the {names[k]} would come {d[k] * 1e3:.0f} mm from the scanned scene or unseen space "
                        f"(clearance {r[k] * 1e3:.0f} mm)")
        return None

    def motion_reason(self, joints_from_rad: np.ndarray, joints_to_rad: np.ndarray) -> str | None:
        q0, q1 = np.asarray(joints_from_rad, dtype=np.float64), np.asarray(joints_to_rad, dtype=np.float64)
        steps = max(1, int(math.ceil(float(np.abs(q1 - q0).max()) / self.cfg.motion_step_rad)))
        for t in np.linspace(0.0, 1.0, steps + 1)[1:]:
            why = self.pose_reason(q0 + t * (q1 - q0))
            if why is not None:
                return f"{why} {100 * t:.0f} % of the way (joint move)"
        return None
