"""The dry run (``program-dryrun.script``): the program's path in the air, for a first try on a real cell.

An integrator's first run of a new program is without the process: the same motion, away
from the part, slower, watched from close by with a hand on the stop. The dry run is that
program:

* every waypoint is moved ``offset_m`` (default 20 mm) against its own tool z, i.e. away
  from the surface along the tool axis: the contact waypoints lie 20 mm above the surface
  they would touch, the approach, retract and travel poses 20 mm beyond where they were;
  orientations are unchanged;
* no force mode, no touch-stop, no ``zero_ftsensor``: ``movel`` through the approach
  poses and down to the first offset contact pose, ``movep`` through the offset contact
  waypoints (blended as in ``program.script``), ``movel`` through the retract poses;
* reduced speed: every linear speed of the program times ``speed_factor`` (default 0.5)
  and at most ``max_speed_m_s`` (default 100 mm/s, well under the 250 mm/s of ISO
  10218-1's reduced speed, as a person stands next to the arm), the joint speed of the
  ``movej`` times ``speed_factor``;
* the same safe home ``movej`` at the start and the end.

It is checked before it is written: the safety limits (:func:`cadless.robot.safety.check_trajectory`),
the URScript lint, and the collision check of every move (:func:`cadless.robot.collision.check_motion`
on the offset waypoints, plus the whole robot *with* the tool against the workpiece at
every offset contact pose, since nothing may touch in a dry run): the offset passes and
the moves down to and up from them must clear the scene by ``contact_clearance_m`` (the
clearance the real passes keep from the table and the rest of the scene), every other
move by ``min_clearance_m``. A dry run that fails is not written, and the run says so
(:attr:`DryRun.problem`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from cadless.robot.cellmodel import BODIES, OBJECTS, CellModel, ToolGeometry, cell_model
from cadless.robot.collision import CellScene, CollisionConfig, chained_joints, check_motion, motion_of, waypoints_of
from cadless.robot.cycletime import CycleTime, MotionParams, cycle_time
from cadless.robot.dryrun_config import DryRunConfig
from cadless.robot.frames import (HOME_JOINTS_RAD, MAX_JOINT_STEP_RAD, flange2base_from_tcp,
                                  tcp2base_matrices)
from cadless.robot.kinematics import Reachability
from cadless.robot.safety import SafetyLimitError, SafetyLimits, check_trajectory
from cadless.trajectory import CONTACT, Trajectory

#: The file the dry run is written to, next to ``program.script``.
DRYRUN_FILE = "program-dryrun.script"
#: A dry-run waypoint's joints farther than this from the program's (any joint, radians) are
#: another arm configuration (20 mm off the pose moves the joints a few degrees).
SAME_CONFIGURATION_RAD = 0.5


def dryrun_trajectory(traj: Trajectory, cfg: DryRunConfig = DryRunConfig()) -> Trajectory:
    """The dry run's waypoints: ``traj`` moved ``cfg.dryrun_offset_m`` against each tool z, slower.

    Parameters
    ----------
    traj : Trajectory
        The planned (collision-checked) program, base frame.
    cfg : DryRunConfig

    Returns
    -------
    Trajectory
        Same kinds, segments, orientations and forces (the dry run ignores them); positions
        ``p - offset * tool_z``; speeds ``min(v * speed_factor, max_speed)``.
    """
    positions = traj.positions_m - cfg.dryrun_offset_m * traj.tool_z
    speed = np.minimum(traj.speed_m_s * cfg.dryrun_speed_factor, cfg.dryrun_max_speed_m_s)
    return replace(traj, positions_m=positions, speed_m_s=speed, clearance_m=None)


@dataclass(frozen=True, eq=False)
class DryRun:
    """The dry run of a program, checked.

    Attributes
    ----------
    trajectory : Trajectory or None
        The offset waypoints (None when the check failed: nothing is written).
    joints_rad : (N, 6) float64 or None
        Joints of every waypoint.
    cycle : CycleTime or None
    problem : str or None
        Why the dry run is not written (one line), None when it is.
    min_clearance_m : float or None
        Smallest clearance of any move of the dry run (the whole robot, tool included).
    closest : str
        Which body came closest to which object, where.
    cfg : DryRunConfig
    """

    trajectory: Trajectory | None
    joints_rad: np.ndarray | None
    cycle: CycleTime | None
    problem: str | None
    min_clearance_m: float | None
    closest: str
    cfg: DryRunConfig

    def to_json(self) -> dict[str, Any]:
        """``metrics.json`` ``planning.dryrun``."""
        out: dict[str, Any] = {"file": DRYRUN_FILE if self.problem is None else None,
                               "written": self.problem is None, "offset_m": self.cfg.dryrun_offset_m,
                               "speed_factor": self.cfg.dryrun_speed_factor,
                               "max_speed_m_s": self.cfg.dryrun_max_speed_m_s}
        if self.min_clearance_m is not None:
            out["min_clearance_m"] = round(self.min_clearance_m, 5)
            out["closest"] = self.closest
        if self.cycle is not None:
            out["cycle_time_s"] = round(self.cycle.total_s, 3)
        if self.problem is not None:
            out["problem"] = self.problem
        return out


def _pass_moves(kind: np.ndarray, segment: np.ndarray) -> np.ndarray:
    """(N + 1,) bool: the moves (ending at waypoint i) along and next to an offset pass: between
    two contact waypoints, down to the first (from the approach pose) and up from the last."""
    near = np.zeros(len(kind) + 1, bool)
    same = segment[1:] == segment[:-1]
    near[1:len(kind)] = same & ((kind[1:] == CONTACT) | (kind[:-1] == CONTACT))
    return near


def _joints(traj: Trajectory, cell: CellModel, home_rad: np.ndarray, program_joints_rad: np.ndarray | None
            ) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(joints (N, 6), reachable (N,), why not) of every waypoint, each nearest to the one before.

    With the program's joints, each waypoint is solved nearest to the program's configuration
    at the same waypoint (the dry run is 20 mm from it: the same arm configuration, which the
    program was checked in); else the chain starts at home."""
    flange2base = flange2base_from_tcp(tcp2base_matrices(traj.positions_m, traj.rotations), traj.tcp2flange)
    if program_joints_rad is None:   # as the program executes: chained, a segment with an entry from it
        q, ok = chained_joints(cell, waypoints_of(traj), traj.tcp2flange, home_rad)
        res = [Reachability(bool(k), v, "" if k else "no inverse kinematics solution") for k, v in zip(ok, q)]
    else:
        qp = np.asarray(program_joints_rad, dtype=np.float64)
        res = []
        for idx in traj.segment_indices():   # a chain per segment from the program's configuration (fast) ...
            res += cell.robot.check_reachable_chain(flange2base[idx], qp[idx[0]]) if len(idx) else []
        for i, r in enumerate(res):          # ... and a waypoint where it left the program's solved on its own
            if not r.ok or np.abs(np.asarray(r.joints_rad) - qp[i]).max() > SAME_CONFIGURATION_RAD:
                res[i] = cell.robot.check_reachable(flange2base[i], qp[i])
    ok = np.array([r.ok for r in res], bool)
    q = np.array([r.joints_rad if r.ok else np.full(6, np.nan) for r in res]).reshape(-1, 6)
    why = [r.reason for r in res]
    # A configuration change inside a pass: the controller cannot follow it with movep.
    pair = np.r_[False, (traj.segment[1:] == traj.segment[:-1]) & (traj.kind[1:] == CONTACT)
                 & (traj.kind[:-1] == CONTACT)]
    jump = pair & ok & np.r_[False, ok[:-1]] & (np.abs(np.diff(q, axis=0, prepend=q[:1])).max(axis=1)
                                                  > MAX_JOINT_STEP_RAD)
    for i in np.flatnonzero(jump):
        ok[i], why[i] = False, "a configuration change from the waypoint before"
    return q, ok, why


def _where(traj: Trajectory, move: int) -> str:
    n = len(traj)
    if move == 0:
        return "the move from home to the first pass"
    if move >= n:
        return "the move back home"
    s = int(traj.segment[move])
    return f"segment {s} ({traj.labels[s] or 'pass'}), waypoint {move}"


@dataclass(frozen=True, eq=False)
class DryRunCheck:
    """What :func:`check_dryrun` found.

    Attributes
    ----------
    problem : str or None
        The failed check, one line naming the move, the body and the object (None: the dry
        run may be written).
    min_clearance_m : float or None
        Smallest clearance of any move (None when a check before the collision check failed).
    closest : str
        The body, object and move of that smallest clearance.
    joints_rad : (N, 6) float64, radians
    """

    problem: str | None
    min_clearance_m: float | None = None
    closest: str = ""
    joints_rad: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))


def check_dryrun(dry: Trajectory, cell: CellModel, limits: SafetyLimits = SafetyLimits(),
                 collision: CollisionConfig = CollisionConfig(), program_joints_rad: np.ndarray | None = None
                 ) -> DryRunCheck:
    """Check the dry run's waypoints: safety limits, reach, and the clearance of every move
    (see the module docstring).

    Parameters
    ----------
    dry : Trajectory
        :func:`dryrun_trajectory` of the program.
    cell : CellModel
    limits : SafetyLimits
    collision : CollisionConfig
        ``min_clearance_m`` for free moves, ``contact_clearance_m`` along the offset passes.
    program_joints_rad : (N, 6) float64, radians, optional
        The program's joints (its collision check's): each segment of the dry run is solved in
        the same arm configuration. None: every waypoint nearest to the one before, from home.

    Returns
    -------
    DryRunCheck
    """
    try:
        check_trajectory(dry, limits)
    except SafetyLimitError as exc:
        return DryRunCheck(f"{DRYRUN_FILE}: {exc}")
    home = np.asarray(collision.home_joints_rad if collision.home_joints_rad is not None else HOME_JOINTS_RAD, float)
    q, ok, why = _joints(dry, cell, home, program_joints_rad)
    if not ok.all():
        i = int(np.flatnonzero(~ok)[0])
        return DryRunCheck(f"{DRYRUN_FILE}: {_where(dry, i)} is not reachable by the {cell.robot.name} ({why[i]})",
                           joints_rad=q)
    report = check_motion(motion_of(waypoints_of(dry), q), cell, dry.tcp2flange, collision)
    near = _pass_moves(dry.kind, dry.segment) | (report.leg if report.leg is not None else False)
    clear, body, obj = report.clearance_m.copy(), report.body.copy(), report.obj.copy()
    # Nothing may touch in a dry run: the offset contact poses with the tool against the workpiece too.
    c = np.flatnonzero(dry.kind == CONTACT)
    if len(c):
        full, b, o = cell.clearance(q[c])
        full = full - cell.model_error_m
        worse = full < clear[c]
        clear[c[worse]], body[c[worse]], obj[c[worse]] = full[worse], b[worse], o[worse]

    def what(i: int) -> str:
        return f"the {BODIES[int(body[i])]} to the {OBJECTS[int(obj[i])]} at {_where(dry, i)}"

    need = np.where(near, collision.contact_clearance_m, collision.min_clearance_m)
    low, worst = int(np.argmin(clear)), int(np.argmin(clear - need))
    problem = None
    if clear[worst] < need[worst] - 1e-9:
        problem = (f"{DRYRUN_FILE}: {_where(dry, worst)} brings the {BODIES[int(body[worst])]} within "
                   f"{1e3 * clear[worst]:.1f} mm of the {OBJECTS[int(obj[worst])]} (at least "
                   f"{1e3 * need[worst]:.0f} mm asked)")
    return DryRunCheck(problem, float(clear[low]), what(low), q)


def plan_dryrun(traj: Trajectory, cell: CellModel, program: MotionParams, limits: SafetyLimits = SafetyLimits(),
                cfg: DryRunConfig = DryRunConfig(), collision: CollisionConfig = CollisionConfig(),
                program_joints_rad: np.ndarray | None = None) -> DryRun:
    """The checked dry run of a planned program (:func:`dryrun_trajectory`, :func:`check_dryrun`).

    Parameters
    ----------
    traj : Trajectory
        The program's (repaired) trajectory.
    cell : CellModel
        The cell the program was checked against.
    program : MotionParams
        The program's speeds (:func:`cadless.robot.cycletime.program_params`).
    limits : SafetyLimits
    cfg : DryRunConfig
    collision : CollisionConfig
    program_joints_rad : (N, 6) float64, radians, optional
        The program's joints (:func:`check_dryrun`).

    Returns
    -------
    DryRun
        With ``problem`` set (and no trajectory) when a check failed.
    """
    dry = dryrun_trajectory(traj, cfg)
    chk = check_dryrun(dry, cell, limits, collision, program_joints_rad)
    if chk.problem is not None:
        return DryRun(None, None, None, chk.problem, chk.min_clearance_m, chk.closest, cfg)
    q = chk.joints_rad
    return DryRun(dry, q, cycle_time(dry, q, cfg.motion(program), cell.robot), None, chk.min_clearance_m,
                  chk.closest, cfg)


def dryrun_in_scene(traj: Trajectory, workpiece_points_m: np.ndarray, scene: CellScene | None, tool: ToolGeometry,
                    program: MotionParams, limits: SafetyLimits = SafetyLimits(), cfg: DryRunConfig = DryRunConfig(),
                    collision: CollisionConfig = CollisionConfig(), program_joints_rad: np.ndarray | None = None
                    ) -> DryRun:
    """:func:`plan_dryrun` in the cell model of the scene the program was checked in
    (built as :func:`cadless.robot.collision.repair_trajectory` builds it).

    Parameters
    ----------
    traj : Trajectory
    workpiece_points_m : (N, 3) float64, metres, base frame
    scene : CellScene or None
        Table, fused scene, camera and keep-out boxes (None: the workpiece alone).
    tool : ToolGeometry
    program, limits, cfg, collision, program_joints_rad
        As :func:`plan_dryrun`.
    """
    sc = scene or CellScene()
    cell = cell_model(workpiece_points_m, traj.tcp2flange, scene_points_m=sc.scene_points_m,
                      table_plane=sc.table_plane, cam2flange=sc.cam2flange, keepout_boxes_m=sc.keepout_boxes_m,
                      tool=tool)
    return plan_dryrun(traj, cell, program, limits, cfg, collision, program_joints_rad)


__all__ = ["DRYRUN_FILE", "DryRun", "DryRunCheck", "DryRunConfig", "check_dryrun", "dryrun_in_scene",
           "dryrun_trajectory", "plan_dryrun"]
