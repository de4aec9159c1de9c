"""``cadless plan-scan``: a scan path for a part on the table, written as a scan plan (contracts section 6).

The path is the simulator's (:func:`cadless.scan.paths.plan_views`: the papers' half
rectangle, a ring or two rings around the part's bounds), so a plan that ``cadless
capture --plan`` drives on the robot is the path ``cadless simulate`` renders. The part's
bounds are given in the robot base frame; their bottom is the table top. The path
planner works with the table at base ``z = 0``: a table at another height is handled by
planning at zero and lifting every camera pose by it, then solving the arm again with
the table clearance above that height (never below the base plane).

Every view is checked before anything is written: reachable by the UR5e (IK, joint
limits, singularities, table clearance) on one IK branch along the path, and clear
(:class:`~cadless.robot.clearance.ClearanceSpheres`: the camera and arm spheres against
the part's box surface, the table plane and the robot's own base; the stand-in for the
cell model of the collision-checking work). ``expected_gain_m2`` is 0 in such a plan (a
first scan: nothing is known to gain) and ``reason`` names the view of the path.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cadless.errors import InputError, UnreachableError
from cadless.scan.plan import PlanView, ScanPlan, write_scan_plan
from cadless.jsonio import read_matrix_file
from cadless.robot.clearance import ClearanceSpheres
from cadless.scan.paths import PathOptions, ViewRequest, plan_views
from cadless.scan.scanpath import ScanPathConfig, plan_robot_poses
from cadless.scan.sensor import get_mode
from cadless.scan.simulate import DEFAULT_CAM2FLANGE

#: Path families a plan can be written for (stop-and-go).
PLAN_SCAN_PATHS = ("half_rectangle", "ring", "two_rings")


@dataclass(frozen=True)
class PlanScanRequest:
    """What ``cadless plan-scan`` is asked for (SI units, base frame).

    Attributes
    ----------
    box_min_m, box_max_m : (3,) float
        The part's bounds; ``box_min_m[2]`` is the table top.
    views : int
        Stop-and-go views.
    path : str
        One of :data:`PLAN_SCAN_PATHS`.
    cam2flange : (4, 4) float
        Hand-eye the robot is commanded with.
    sensor : str
        A key of :data:`cadless.scan.sensor.SENSORS`.
    resolution : (int, int) or None
        The sensor mode (sets the minimum range); None: the sensor's default.
    standoff_m : float or None
        Camera to the part's bounds; None: the scan path's rule (min range + 70 mm).
    elevation_rad : float
        Side views' elevation.
    calibration_views : bool
        Add the hand-eye calibration views (:func:`cadless.scan.paths.add_calibration_views`).
    table_clearance_m : float
        Camera and joint frames at least this far above the table.
    """

    box_min_m: tuple[float, float, float]
    box_max_m: tuple[float, float, float]
    cam2flange: Any
    views: int = 8
    path: str = "half_rectangle"
    sensor: str = "d415"
    resolution: tuple[int, int] | None = None
    standoff_m: float | None = None
    elevation_rad: float = math.radians(60.0)
    calibration_views: bool = False
    table_clearance_m: float = 0.05

    def check(self) -> PlanScanRequest:
        lo, hi = np.asarray(self.box_min_m, float), np.asarray(self.box_max_m, float)
        if lo.shape != (3,) or hi.shape != (3,) or not np.all(np.isfinite(lo)) or not np.all(hi - lo > 0):
            raise InputError(f"--workpiece-box: expected min < max on every axis, got {lo.tolist()} / {hi.tolist()}")
        if float(np.max(hi - lo)) > 1.0:
            raise InputError(f"--workpiece-box: a part over 1 m across ({(hi - lo).tolist()} m): give millimetres")
        if self.path not in PLAN_SCAN_PATHS:
            raise InputError(f"--path: expected one of {', '.join(PLAN_SCAN_PATHS)}, got {self.path!r}")
        if isinstance(self.views, bool) or not isinstance(self.views, int) or not 1 <= self.views <= 64:
            raise InputError(f"--views: expected an integer 1-64, got {self.views!r}")
        return self


def _box_points(lo: np.ndarray, hi: np.ndarray, step_m: float = 0.01) -> np.ndarray:
    """(N, 3) points on the box's surface, about ``step_m`` apart (obstacles for the clearance check)."""
    axes = [np.linspace(lo[k], hi[k], max(2, int(math.ceil((hi[k] - lo[k]) / step_m)) + 1)) for k in range(3)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    on = np.any(np.isclose(g, lo) | np.isclose(g, hi), axis=1)
    return g[on]


def plan_scan(req: PlanScanRequest) -> ScanPlan:
    """The scan path of ``req`` as a checked scan plan (see the module docstring).

    Raises
    ------
    InputError
        A bad request.
    UnreachableError
        A view out of reach or not clear (naming it and why).
    """
    req = req.check()
    lo, hi = np.asarray(req.box_min_m, float), np.asarray(req.box_max_m, float)
    mode = get_mode(req.resolution, req.sensor)
    c2f = np.asarray(req.cam2flange, dtype=np.float64)
    footprint = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    centre = 0.5 * (lo[:2] + hi[:2])
    vr = ViewRequest(req.path, "stop_and_go", ScanPathConfig(n_views=req.views, elevation_rad=req.elevation_rad,
                                                             standoff_m=req.standoff_m,
                                                             table_clearance_m=req.table_clearance_m),
                     PathOptions(), req.calibration_views)
    z0 = float(lo[2])
    try:
        pv = plan_views(vr, centre, float(hi[2] - lo[2]), footprint, mode.min_range_m, mode.max_range_m, c2f)
        cams, labels = pv.cam2base.copy(), list(pv.labels)
        cams[:, 2, 3] += z0
        robot = plan_robot_poses(cams, c2f, table_clearance_m=max(0.0, z0 + req.table_clearance_m), labels=labels)
    except UnreachableError as exc:
        raise UnreachableError(f"plan-scan: {exc} (move the part nearer the robot, or change --elevation-deg, "
                               "--standoff-mm or --views)") from None
    checker = ClearanceSpheres(_box_points(lo, hi), (0.0, 0.0, 1.0), -z0, c2f)
    for k, q in enumerate(robot.joints_rad):
        why = checker.pose_reason(q) or (checker.motion_reason(robot.joints_rad[k - 1], q) if k else None)
        if why is not None:
            raise UnreachableError(f"plan-scan: {labels[k]}: {why}")
    views = tuple(PlanView(f, q, 0.0, f"scan path ({req.path}): {name}")
                  for f, q, name in zip(robot.flange2base, robot.joints_rad, labels))
    return ScanPlan(views, c2f)


def _floats(text: str, n: int, what: str) -> list[float]:
    try:
        vals = [float(v) for v in str(text).replace(" ", ",").split(",") if v]
    except ValueError:
        raise InputError(f"{what}: expected {n} comma-separated numbers, got {text!r}") from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise InputError(f"{what}: expected {n} comma-separated numbers, got {text!r}")
    return vals


def request_from_options(args: Any) -> PlanScanRequest:
    """The request of ``cadless plan-scan``'s options (millimetres and degrees converted here)."""
    text = args.workpiece_box if isinstance(args.workpiece_box, str) else ",".join(args.workpiece_box)
    box = np.array(_floats(text, 6, "--workpiece-box")) * 1e-3
    c2f = DEFAULT_CAM2FLANGE
    if args.cam2flange:
        c2f = read_matrix_file(args.cam2flange)
    res = None
    if args.resolution:
        w, h = _floats(args.resolution.lower().replace("x", ","), 2, "--resolution")
        res = (int(w), int(h))
    return PlanScanRequest(tuple(box[:3]), tuple(box[3:]), c2f, args.views, args.path, args.sensor, res,
                           None if args.standoff_mm is None else args.standoff_mm * 1e-3,
                           math.radians(args.elevation_deg), bool(args.calibration_views))


def plan_scan_from_options(args: Any) -> tuple[Path, ScanPlan]:
    """Backend of ``cadless plan-scan``: the plan written to ``args.out`` (nothing written on error)."""
    target = Path(args.out)
    if target.exists() and not args.overwrite:
        raise InputError(f"{target}: exists; pass --overwrite to replace it")
    if not target.parent.is_dir():
        raise InputError(f"{target}: folder {target.parent} does not exist")
    plan = plan_scan(request_from_options(args))
    return write_scan_plan(os.fspath(target), plan), plan
