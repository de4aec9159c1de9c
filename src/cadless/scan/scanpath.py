"""The papers' scan path: a top view, then "half a rectangle" around the near and lateral sides.

Geometry (base frame, robot base at the origin, table top at z = 0). The *work frame* has
its origin on the table below the working-area centre, ``y_w`` pointing horizontally away
from the robot base ("far"), ``z`` up and ``x_w = y_w x z`` to the right as seen from the
robot. Every camera looks at the *aim point*, the working-area centre at half the object
height.

- View 0, the top view: straight down from ``standoff_m`` above the object's top; image
  "up" is ``+x_w`` so that moving on to the first side view is a pure tilt.
- The side views lie on three sides of a rectangle at one height: the left lateral side
  (from beside the object, ``(-a, 0)``, to the near-left corner ``(-a, -b)``), the near side
  (facing the robot base) and the right lateral side back to ``(+a, 0)``. The far side is
  left out, as in the papers (out of the arm's reach). The rectangle is sized so that the
  mid-side cameras, at elevation ``elevation_rad`` above the aim point, have their nearest
  point of the object's bounding box exactly ``standoff_m`` away; corner views are further.
- Views are spread evenly by arc length along the half rectangle (``n_views - 1`` of them,
  first and last at the lateral mid points).

The path followed by the robot is top view -> left lateral mid point -> near-left corner ->
near-right corner -> right lateral mid point. Stop-and-go captures one frame at each view
after a stop of ``stop_s``; continuous capture samples the same path at equal steps, with
count, step, speed, time and frame rate tied by the papers' Eq. 1 (:func:`solve_eq1`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from cadless.errors import ConfigError, InputError, UnreachableError
from cadless.geometry import check_transform, invert_transform, look_at, make_transform
from cadless.robot.kinematics import UR5E, Reachability

log = logging.getLogger(__name__)

#: Auto standoff = sensor min range + this margin (metres): 0.52 m at 1280x720, 0.38 m at
#: 848x480. The margin absorbs depth noise, pose errors and parts of the object that stick
#: out of its bounding box estimate, and keeps depth noise near its minimum.
AUTO_STANDOFF_MARGIN_M = 0.07
#: Half-size (metres) of the footprint assumed when no object outline is given.
DEFAULT_HALF_EXTENT_M = 0.075
#: Relative tolerance of the consistency check in :func:`solve_eq1`.
EQ1_RTOL = 1e-6


@dataclass(frozen=True)
class ScanPathConfig:
    """Settings of the scan path.

    Attributes
    ----------
    n_views : int
        Stop-and-go views: the top view plus ``n_views - 1`` along the half rectangle
        (8 by default, the papers' 8-image scan; 5 is their minimum).
    elevation_rad : float
        Elevation of the mid-side viewing directions above the horizontal, radians.
        Default 60 deg: with the D415's min range, a UR5e (with the simulator's camera
        mount) reaches every view of all the built-in parts, 40 to 173 mm tall, placed
        0.47 m from its base; at 50 deg the near-side views put the wrist into the
        shoulder singularity wherever the lateral views are still within reach.
    standoff_m : float or None
        Distance from the camera to the nearest point of the object's bounding box for the
        top view and the mid-side views, metres. None: sensor min range +
        :data:`AUTO_STANDOFF_MARGIN_M`.
    speed_m_s : float
        Camera speed along the path between stop-and-go views, m/s (0.15 m/s gives the
        papers' ~14 s for 8 views).
    stop_s : float
        Stop at each stop-and-go view before the image is taken, seconds (papers: 0.5 s).
    table_clearance_m : float
        Smallest height above the table of the camera and of every robot joint frame
        (elbow, wrists, flange), metres.
    """

    n_views: int = 8
    elevation_rad: float = math.radians(60.0)
    standoff_m: float | None = None
    speed_m_s: float = 0.15
    stop_s: float = 0.5
    table_clearance_m: float = 0.05

    def __post_init__(self) -> None:
        if isinstance(self.n_views, bool) or not isinstance(self.n_views, int) or self.n_views < 1:
            raise ConfigError(f"scan path n_views: expected an integer >= 1, got {self.n_views!r}")
        if not (math.radians(10.0) <= self.elevation_rad <= math.radians(85.0)):
            raise ConfigError(f"scan path elevation: expected 10..85 deg, got "
                              f"{math.degrees(self.elevation_rad):.1f} deg")
        if self.standoff_m is not None and not (0.05 <= self.standoff_m <= 3.0):
            raise ConfigError(f"scan path standoff_m: expected 0.05..3 m, got {self.standoff_m!r}")
        if not (math.isfinite(self.speed_m_s) and self.speed_m_s > 0):
            raise ConfigError(f"scan path speed_m_s: expected a positive number, got {self.speed_m_s!r}")
        if not (math.isfinite(self.stop_s) and self.stop_s >= 0):
            raise ConfigError(f"scan path stop_s: expected a number >= 0, got {self.stop_s!r}")
        if not (math.isfinite(self.table_clearance_m) and self.table_clearance_m >= 0):
            raise ConfigError(f"scan path table_clearance_m: expected >= 0, got {self.table_clearance_m!r}")


@dataclass(frozen=True, eq=False)
class ScanPath:
    """The geometric scan path (camera positions and orientations), before robot checks.

    Attributes
    ----------
    work2base : (4, 4) float64
        Work frame (origin on the table under the working-area centre, y away from the
        robot, z up) to base.
    aim_base : (3,) float64, metres, base frame
        Point every camera looks at.
    waypoints_base : (K, 3) float64, metres, base frame
        Camera path polyline. The half rectangle: top view, left lateral mid point,
        near-left corner, near-right corner, right lateral mid point.
    standoff_m : float
        Standoff actually used (see :class:`ScanPathConfig`).
    object_height_m : float
    view_s_m : (N,) float64, metres
        Arc length along the path of each stop-and-go view (0 for the top view).
    first_up_base : (3,) float64 or None, base frame
        The "up" of the cameras on the first segment (from the top view down to the first
        side view): ``-d + z`` where ``d`` is the horizontal direction from the aim point
        to the first side view, so that leaving the top view is a pure tilt. None: the
        half rectangle's ``x_w + z``. Later segments use ``z``.

    Other path families (a ring, views through several heights) use the same polyline
    with more waypoints (see :mod:`cadless.scan.paths`).
    """

    work2base: np.ndarray
    aim_base: np.ndarray
    waypoints_base: np.ndarray
    standoff_m: float
    object_height_m: float
    view_s_m: np.ndarray
    first_up_base: np.ndarray | None = None

    @property
    def segment_lengths_m(self) -> np.ndarray:
        """(K - 1,) float64: lengths of the polyline's segments, metres."""
        return np.linalg.norm(np.diff(self.waypoints_base, axis=0), axis=1)

    @property
    def length_m(self) -> float:
        """Full path length (top view to the last waypoint), metres."""
        return float(self.segment_lengths_m.sum())

    @property
    def stop_and_go_length_m(self) -> float:
        """Path length from the first to the last stop-and-go view, metres."""
        return float(self.view_s_m[-1])

    def cam2base_at(self, s_m: Any) -> np.ndarray:
        """Camera poses at arc lengths ``s_m`` along the path.

        Parameters
        ----------
        s_m : float or (K,) float, metres
            Arc length from the top view, clipped to ``[0, length_m]``.

        Returns
        -------
        cam2base : (K, 4, 4) float64
            Optical frame (x right, y down, z forward) to base; each camera looks at
            :attr:`aim_base`.
        """
        s = np.clip(np.atleast_1d(np.asarray(s_m, dtype=np.float64)), 0.0, self.length_m)
        seg_len = self.segment_lengths_m
        bounds = np.concatenate([[0.0], np.cumsum(seg_len)])
        z_up = np.array([0.0, 0.0, 1.0])
        first_up = self.work2base[:3, 0] + z_up if self.first_up_base is None else np.asarray(self.first_up_base)
        out = np.empty((len(s), 4, 4))
        for k, sk in enumerate(s):
            seg = int(np.clip(np.searchsorted(bounds, sk, side="right") - 1, 0, len(seg_len) - 1))
            t = (sk - bounds[seg]) / max(seg_len[seg], 1e-12)
            eye = (1.0 - t) * self.waypoints_base[seg] + t * self.waypoints_base[seg + 1]
            # The top-to-side segment lies in the vertical plane through the aim point and
            # the first side view, where "up = -d + z" and "up = z" give the same camera;
            # only the former is defined straight above the aim point.
            up = first_up if seg == 0 else z_up
            out[k] = look_at(eye, self.aim_base, up)
        return out

    def view_cam2base(self) -> np.ndarray:
        """(N, 4, 4) float64: camera poses of the stop-and-go views."""
        return self.cam2base_at(self.view_s_m)


@dataclass(frozen=True)
class AcquisitionTiming:
    """Eq. 1 of the papers, solved: ``n = l / dl``, ``V = l / t``, ``fps = n / t``.

    Attributes
    ----------
    path_length_m : float
        ``l``, metres.
    n_frames : float
        ``n``, images in the scan (may be fractional when solved; round to capture).
    step_m : float
        ``dl``, path length between consecutive images, metres.
    speed_m_s : float
        ``V``, camera speed along the path, m/s.
    time_s : float
        ``t``, scanning time, seconds.
    fps : float
        Frame rate, images per second.
    """

    path_length_m: float
    n_frames: float
    step_m: float
    speed_m_s: float
    time_s: float
    fps: float


def solve_eq1(path_length_m: float, *, n_frames: float | None = None, step_m: float | None = None,
              speed_m_s: float | None = None, time_s: float | None = None,
              fps: float | None = None) -> AcquisitionTiming:
    """Solve the papers' Eq. 1 from the path length and any two independent quantities.

    ``n = l / dl``, ``V = l / t``, ``fps = n / t``. With ``l`` known, ``n`` and ``dl``
    fix the same thing, as do ``V`` and ``t``; every other pair determines the rest.

    Parameters
    ----------
    path_length_m : float
        ``l``, metres (> 0).
    n_frames, step_m, speed_m_s, time_s, fps : float or None
        Give two independent ones (more are accepted only if they agree within a relative
        :data:`EQ1_RTOL`).

    Returns
    -------
    AcquisitionTiming

    Raises
    ------
    ConfigError
        If a value is not a positive finite number, the given values do not determine the
        system (fewer than two, or only the dependent pair ``n``/``step_m`` or
        ``speed_m_s``/``time_s``), or they contradict each other.

    Examples
    --------
    The papers' worked example: ``solve_eq1(1.0, n_frames=100, time_s=10)`` gives
    ``step_m = 0.01``, ``speed_m_s = 0.1`` and ``fps = 10``.
    """
    given = {"n_frames": n_frames, "step_m": step_m, "speed_m_s": speed_m_s, "time_s": time_s, "fps": fps}
    given = {k: v for k, v in given.items() if v is not None}
    for k, v in {"path_length_m": path_length_m, **given}.items():
        if isinstance(v, bool) or not isinstance(v, (int, float, np.number)) or not math.isfinite(v) or v <= 0:
            raise ConfigError(f"Eq. 1: {k} must be a positive finite number, got {v!r}")
    length = float(path_length_m)
    g = {k: float(v) for k, v in given.items()}
    # Reduce to the two independent unknowns n and t.
    n = g.get("n_frames", length / g["step_m"] if "step_m" in g else None)
    t = g.get("time_s", length / g["speed_m_s"] if "speed_m_s" in g else None)
    if "fps" in g:
        if n is None and t is not None:
            n = g["fps"] * t
        elif t is None and n is not None:
            t = n / g["fps"]
    if n is None or t is None:
        names = ", ".join(sorted(g)) or "nothing"
        raise ConfigError(
            f"Eq. 1 is under-determined: got {names}; give two independent ones of n_frames, step_m, "
            "speed_m_s, time_s, fps (not only n_frames/step_m or speed_m_s/time_s, which depend on "
            "each other through the path length)")
    out = AcquisitionTiming(length, n, length / n, length / t, t, n / t)
    bad = [f"{k} = {v:g} (implied {getattr(out, k):g})" for k, v in g.items()
           if not math.isclose(v, getattr(out, k), rel_tol=EQ1_RTOL)]
    if bad:
        raise ConfigError(f"Eq. 1 values are inconsistent for path length {length:g} m: " + "; ".join(bad))
    return out


def work_frame(center_base: np.ndarray) -> np.ndarray:
    """Work frame at ``center_base`` (on the table), y_w away from the robot base."""
    radial = np.array([center_base[0], center_base[1], 0.0])
    if np.linalg.norm(radial) < 1e-6:
        raise ConfigError("working-area centre is on the robot base axis; the scan path needs a "
                          "direction away from the robot")
    y_w = radial / np.linalg.norm(radial)
    z = np.array([0.0, 0.0, 1.0])
    x_w = np.cross(y_w, z)
    return make_transform(np.column_stack([x_w, y_w, z]), (center_base[0], center_base[1], 0.0))


def _box_distance(point: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    return float(np.linalg.norm(point - np.clip(point, lo, hi)))


def distance_along(aim: np.ndarray, direction: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                   standoff_m: float) -> float:
    """Smallest D with ``dist(aim + D * direction, box) >= standoff_m`` (bisection)."""
    lo_d, hi_d = 0.0, standoff_m + float(np.linalg.norm(hi - lo)) + 1.0
    for _ in range(60):
        mid = 0.5 * (lo_d + hi_d)
        if _box_distance(aim + mid * direction, lo, hi) >= standoff_m:
            hi_d = mid
        else:
            lo_d = mid
    return hi_d


def object_box_work(work2base: np.ndarray, object_height_m: float, object_xy_base: Any = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The object's bounding box in the work frame, (3,) corners ``lo`` and ``hi``, metres.

    ``object_xy_base``: footprint points (N, 2), base frame; None: a square of half-size
    :data:`DEFAULT_HALF_EXTENT_M` around the work frame's origin.
    """
    if object_xy_base is None:
        lo_xy = np.array([-DEFAULT_HALF_EXTENT_M, -DEFAULT_HALF_EXTENT_M])
        hi_xy = -lo_xy
    else:
        xy = np.asarray(object_xy_base, dtype=np.float64).reshape(-1, 2)
        xy_w = (xy - work2base[:2, 3]) @ work2base[:2, :2]  # rows: R^T (p - t)
        lo_xy, hi_xy = xy_w.min(axis=0), xy_w.max(axis=0)
    return np.array([lo_xy[0], lo_xy[1], 0.0]), np.array([hi_xy[0], hi_xy[1], float(object_height_m)])


def plan_scan_path(center_base: Any, object_height_m: float, min_range_m: float,
                   cfg: ScanPathConfig = ScanPathConfig(), object_xy_base: Any = None) -> ScanPath:
    """Plan the top view and the half-rectangle views around a working area.

    Parameters
    ----------
    center_base : (2,) or (3,) float, metres, base frame
        Working-area centre on the table (z ignored).
    object_height_m : float
        Height of the tallest part of the object above the table, metres.
    min_range_m : float
        Sensor minimum range (:attr:`SensorMode.min_range_m`), metres; sets the auto
        standoff and the near-range warning.
    cfg : ScanPathConfig
    object_xy_base : (N, 2) float, metres, base frame, optional
        Points of the object's footprint (e.g. its vertices' xy); their bounding box in the
        work frame, with ``object_height_m``, is the object's bounding box. Default: a
        square of half-size :data:`DEFAULT_HALF_EXTENT_M` around the centre.

    Returns
    -------
    ScanPath

    Raises
    ------
    ConfigError
        If the centre lies on the robot base axis or the height is not positive.
    """
    c = np.asarray(center_base, dtype=np.float64).ravel()
    if c.shape not in ((2,), (3,)) or not np.all(np.isfinite(c)):
        raise ConfigError(f"scan path centre: expected finite (x, y) metres, got {center_base!r}")
    h = float(object_height_m)
    if not (math.isfinite(h) and 0.0 < h < 2.0):
        raise ConfigError(f"scan path object_height_m: expected 0..2 m, got {object_height_m!r}")
    work2base = work_frame(c)
    lo, hi = object_box_work(work2base, h, object_xy_base)

    auto = cfg.standoff_m is None
    standoff = min_range_m + AUTO_STANDOFF_MARGIN_M if auto else float(cfg.standoff_m)
    if standoff < min_range_m:
        log.warning("scan path standoff %.3f m is below the sensor min range %.3f m: the nearest "
                    "surfaces will have no depth", standoff, min_range_m)
    aim_w = np.array([0.0, 0.0, 0.5 * h])  # the working-area centre, half the object height
    ce, se = math.cos(cfg.elevation_rad), math.sin(cfg.elevation_rad)
    d_left = distance_along(aim_w, np.array([-ce, 0.0, se]), lo, hi, standoff)
    d_right = distance_along(aim_w, np.array([ce, 0.0, se]), lo, hi, standoff)
    d_near = distance_along(aim_w, np.array([0.0, -ce, se]), lo, hi, standoff)
    dist = max(d_left, d_right, d_near)
    a, b, z_c = dist * ce, dist * ce, aim_w[2] + dist * se
    top = np.array([aim_w[0], aim_w[1], h + standoff])
    pts_w = np.array([top,
                      [aim_w[0] - a, aim_w[1], z_c],
                      [aim_w[0] - a, aim_w[1] - b, z_c],
                      [aim_w[0] + a, aim_w[1] - b, z_c],
                      [aim_w[0] + a, aim_w[1], z_c]])
    waypoints = pts_w @ work2base[:3, :3].T + work2base[:3, 3]
    aim = work2base[:3, :3] @ aim_w + work2base[:3, 3]
    seg = np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
    n_side = cfg.n_views - 1
    u_len = float(seg[1:].sum())
    if n_side == 0:
        side_s = np.zeros(0)
    elif n_side == 1:
        side_s = np.array([seg[0] + 0.5 * u_len])
    else:
        side_s = seg[0] + np.linspace(0.0, u_len, n_side)
    view_s = np.concatenate([[0.0], side_s])
    path = ScanPath(work2base, aim, waypoints, standoff, h, view_s)
    log.debug("scan path: standoff %.3f m, half rectangle %.3f x %.3f m at z %.3f m, length %.3f m",
              standoff, a, b, z_c, path.length_m)
    return path


@dataclass(frozen=True, eq=False)
class RobotPoses:
    """Robot flange poses and joints for a sequence of camera poses.

    Attributes
    ----------
    flange2base : (K, 4, 4) float64
    joints_rad : (K, 6) float64, radians
    """

    flange2base: np.ndarray
    joints_rad: np.ndarray


def _first_seed(robot: Any, flange2base: np.ndarray, clearance_m: float) -> np.ndarray | None:
    """Among all IK branches of the first pose, the non-singular one with the highest elbow."""
    best, best_z = None, -math.inf
    for q in robot.inverse(flange2base):
        r = robot.check_reachable(flange2base, q)
        if not r.ok:
            continue
        frames = robot.link_frames(r.joints_rad)
        z_min = float(frames[2:, 2, 3].min())
        z_elbow = float(frames[2, 2, 3]) if z_min >= clearance_m else z_min - 10.0
        if z_elbow > best_z:
            best, best_z = np.array(r.joints_rad), z_elbow
    return best


def _chain(robot: Any, flange2base: np.ndarray, near: np.ndarray) -> list[Reachability]:
    """``check_reachable`` of every pose nearest the previous pose's solution, solved at once
    (what the loop of :func:`plan_robot_poses` asks pose by pose, up to its first failure);
    ``[]`` where a pose or ``near`` is invalid, which the loop then reports at that pose."""
    try:
        return robot.check_reachable_chain(flange2base, near)
    except InputError:
        return []


def plan_robot_poses(cam2base: Any, cam2flange: Any, robot: Any = None,
                     joints_seed_rad: Any = None, table_clearance_m: float = 0.05,
                     what: str = "view", max_joint_step_rad: float | None = None,
                     labels: Sequence[str] | None = None) -> RobotPoses:
    """Flange poses (``cam2base @ inv(cam2flange)``) and IK joints, checked for reachability.

    Parameters
    ----------
    cam2base : (K, 4, 4) float, base frame
        Wanted camera poses, in capture order.
    cam2flange : (4, 4) float
        Hand-eye transform used to command the robot.
    robot : DHRobot, optional
        Default: the UR5e.
    joints_seed_rad : (6,) float, radians, optional
        Joints near which to solve the first pose. Default: the non-singular IK branch with
        the highest elbow that keeps every joint frame above the table clearance.
    table_clearance_m : float
        Smallest height above the table for the camera and every joint frame from the
        elbow on, metres.
    what : str
        What one pose is called in error messages (``"view"``, ``"frame"``).
    max_joint_step_rad : float or None
        For a continuous motion sampled densely: largest accepted change of any joint
        between consecutive poses, radians. A larger step means the nearest IK branch
        flipped (a singularity on the path). None: no check (stop-and-go).
    labels : sequence of str, optional
        Names of the poses for error messages; default ``f"{what} {k}"``.

    Returns
    -------
    RobotPoses
        Each pose is solved near the previous pose's joints, so the arm moves smoothly.

    Raises
    ------
    UnreachableError
        Naming the index and the reason (out of reach, joint limits, singularity, below
        the table clearance).
    """
    robot = UR5E if robot is None else robot
    poses = np.asarray(cam2base, dtype=np.float64).reshape(-1, 4, 4)
    flange2cam = invert_transform(check_transform(cam2flange, "cam2flange"))
    flange2base = poses @ flange2cam
    joints = np.empty((len(poses), 6))
    near = None if joints_seed_rad is None else np.asarray(joints_seed_rad, dtype=np.float64)
    chain = None
    for k, f2b in enumerate(flange2base):
        name = labels[k] if labels is not None else f"{what} {k}"
        if poses[k, 2, 3] < table_clearance_m:
            raise UnreachableError(f"{name}: camera {poses[k, 2, 3]:.3f} m above the table, "
                                   f"below the clearance {table_clearance_m:.3f} m")
        if near is None:
            near = _first_seed(robot, f2b, table_clearance_m)
            if near is None:
                reason = robot.check_reachable(f2b).reason or "no non-singular IK solution"
                raise UnreachableError(f"{name}: flange pose not reachable by {robot.name}: {reason}")
        if chain is None:
            chain = _chain(robot, flange2base, near)
        r = chain[k] if chain else robot.check_reachable(f2b, near)
        if not r.ok:
            p = f2b[:3, 3]
            raise UnreachableError(f"{name}: flange pose at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m "
                                   f"not reachable by {robot.name}: {r.reason}")
        frames = robot.link_frames(r.joints_rad)
        z_min = float(frames[2:, 2, 3].min())
        if z_min < table_clearance_m:
            raise UnreachableError(f"{name}: the arm would dip to {z_min:.3f} m above the table "
                                   f"(clearance {table_clearance_m:.3f} m) in the IK solution "
                                   "nearest the previous pose")
        joints[k] = r.joints_rad
        if max_joint_step_rad is not None and k > 0:
            step = float(np.abs(joints[k] - joints[k - 1]).max())
            if step > max_joint_step_rad:
                raise UnreachableError(
                    f"{name}: joints jump by {math.degrees(step):.0f} deg from the previous pose "
                    f"(limit {math.degrees(max_joint_step_rad):.0f} deg): the path passes a singularity "
                    "or an IK branch change")
        near = joints[k]
    return RobotPoses(flange2base, joints)


def stop_and_go_times(path: ScanPath, cfg: ScanPathConfig) -> np.ndarray:
    """Capture time of each stop-and-go view, seconds from the start at the top view.

    Each image is taken at the end of its ``stop_s`` stop; moving at ``speed_m_s`` between
    views. The last time is the estimated acquisition time
    ``path length / speed + n_views * stop_s``.
    """
    return path.view_s_m / cfg.speed_m_s + cfg.stop_s * np.arange(1, len(path.view_s_m) + 1)


#: Arc-length step (metres) at which a continuous path is checked for reachability.
CONTINUOUS_CHECK_STEP_M = 0.005
#: Largest joint change between two checks of a continuous path (radians, 15 deg).
CONTINUOUS_MAX_JOINT_STEP_RAD = math.radians(15.0)


@dataclass(frozen=True, eq=False)
class ContinuousPlan:
    """Frames of a continuous capture along the whole scan path.

    Attributes
    ----------
    timing : AcquisitionTiming
        Eq. 1, solved for the path length.
    s_m : (n,) float64, metres
        Arc length of each frame, ``k * step`` for ``k = 0 .. n - 1``.
    time_s : (n,) float64, seconds
        Capture time of each frame, ``k / fps``.
    cam2base : (n, 4, 4) float64
    robot : RobotPoses
        Flange poses and joints of the frames (checked on a 5 mm sampling of the path).
    """

    timing: AcquisitionTiming
    s_m: np.ndarray
    time_s: np.ndarray
    cam2base: np.ndarray
    robot: RobotPoses


def plan_continuous(path: ScanPath, cam2flange: Any, robot: Any = None, *, n_frames: float | None = None,
                    step_m: float | None = None, speed_m_s: float | None = None,
                    time_s: float | None = None, fps: float | None = None,
                    table_clearance_m: float = 0.05) -> ContinuousPlan:
    """Continuous capture along the whole path, Eq. 1 tying count, step, speed, time and rate.

    Parameters
    ----------
    path : ScanPath
    cam2flange : (4, 4) float
        Hand-eye transform used to command the robot.
    robot : DHRobot, optional
        Default: the UR5e.
    n_frames, step_m, speed_m_s, time_s, fps : float or None
        Two independent ones (see :func:`solve_eq1`); ``l`` is ``path.length_m``.
    table_clearance_m : float
        See :func:`plan_robot_poses`.

    Returns
    -------
    ContinuousPlan
        ``round(n)`` frames (at least 1).

    Raises
    ------
    ConfigError
        If Eq. 1 is under-determined or inconsistent.
    UnreachableError
        If a point of the path (checked every 5 mm) cannot be reached or the joints jump
        there; the message gives the arc length.
    """
    timing = solve_eq1(path.length_m, n_frames=n_frames, step_m=step_m, speed_m_s=speed_m_s,
                       time_s=time_s, fps=fps)
    n = max(1, int(round(timing.n_frames)))
    s = np.arange(n) * (path.length_m / n)
    dense = np.linspace(0.0, path.length_m, max(2, int(math.ceil(path.length_m / CONTINUOUS_CHECK_STEP_M)) + 1))
    all_s = np.unique(np.concatenate([dense, s]))
    cams = path.cam2base_at(all_s)
    labels = [f"continuous path at s = {v:.3f} m of {path.length_m:.3f} m" for v in all_s]
    poses = plan_robot_poses(cams, cam2flange, robot, table_clearance_m=table_clearance_m,
                             labels=labels, max_joint_step_rad=CONTINUOUS_MAX_JOINT_STEP_RAD)
    idx = np.searchsorted(all_s, s)
    robot_poses = RobotPoses(poses.flange2base[idx], poses.joints_rad[idx])
    return ContinuousPlan(timing, s, s / timing.speed_m_s, cams[idx], robot_poses)
