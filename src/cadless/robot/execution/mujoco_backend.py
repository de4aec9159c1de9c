"""The simulated robot: a UR5e in MuJoCo running a whole program, in force mode along tool z on the passes.

The physics model (:func:`.mjcf.build_mjcf`): the six links built from the DH table of
:mod:`cadless.robot.kinematics`, so the flange of the model is the flange of
:meth:`DHRobot.forward`. The joints are stiff position servos (a UR arm is position
controlled) with gravity compensation. At the flange a force sensor (the e-Series
built-in F/T sensor) carries the tool: a housing and a tip on a slide joint along tool z
with a spring of a few kN/m (the compliant pad; a rigid tip on a stiff arm chatters), its
sphere touching at the TCP of ``tcp2flange``. The workpiece is a heightfield ray-cast
from the true CAD (a mesh would collide as its convex hull).

The program (:class:`_Execution`), as the generated URScript runs it: a ``movej`` from the
safe home to the first waypoint's solution nearest it, a ``movel`` (positions linear,
orientation slerped) to every approach, travel and retract waypoint, each contact pass
in force mode, and a ``movej`` back to the home pose. The controller behaves like UR
``force_mode`` with one compliant axis (tool z): on the other axes the TCP follows the
waypoints at their speed; along tool z an admittance law moves the TCP at
``gain * (F_set - F_measured)``, limited to ``max_compliant_speed_m_s``, on top of the
waypoint height (the papers: the force loop "adjusts the z-axis value for each point of
the trajectory"). Before each contact pass the sensor is zeroed in free air
(``zero_ftsensor()``), the tool moves in position mode to a clearance above the first
contact waypoint and comes down in force mode at no more than ``approach_speed_m_s``;
after the pass it leaves force mode and moves to the next (non-contact) waypoint.
Inverse kinematics: Newton steps from the last solution at the 500 Hz control rate, the
closed form of :meth:`DHRobot.inverse` as fallback.

One execution is three objects with one job each: :class:`_Model` (the MuJoCo model and
its ids), :class:`_Execution` (the controller: ticks, moves, touch-down, following) and
:class:`_Recorder` (the samples that become the :class:`ExecutionLog`); with a scene, a
:class:`~cadless.robot.execution.collisions.CollisionMonitor` checks every tick's joints
against the reconstructed cell.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from cadless.errors import StageError, UnreachableError
from cadless.geometry import invert_transform, matrix_to_rotvec, rotvec_to_matrix
from cadless.robot.execution.backend import ExecutionLog, check_executable
from cadless.robot.execution.collisions import CONTACT_PHASE, FREE, CollisionMonitor, Where
from cadless.robot.execution.heightfield import HeightField
from cadless.robot.execution.mjcf import ELBOW_UP_WRIST_DOWN_RAD, MujocoConfig, build_mjcf
from cadless.robot.execution.scene import ExecutionScene
from cadless.robot.kinematics import UR5E, DHRobot
from cadless.trajectory import APPROACH, Trajectory

log = logging.getLogger(__name__)

__all__ = ["ELBOW_UP_WRIST_DOWN_RAD", "MujocoBackend", "MujocoConfig", "build_mjcf", "mujoco_backend",
           "trapezoid_fractions"]


#: A ``movel`` whose continuous joints end farther than this from the target's solution
#: nearest its start is noted (``info["configuration_changes"]``), radians.
CONFIGURATION_GAP_RAD = 0.5


def _interp_rot(r0: np.ndarray, r1: np.ndarray, t: float) -> np.ndarray:
    return r0 @ rotvec_to_matrix(t * matrix_to_rotvec(r0.T @ r1))


def trapezoid_fractions(distance: float, speed: float, accel: float, dt: float) -> np.ndarray:
    """Fractions 0 < s <= 1 of a move of ``distance`` at each control tick, trapezoidal
    speed profile (``speed``, ``accel``; a triangle when the move is too short), as a UR ``movej``."""
    if distance <= 0:
        return np.ones(1)
    t_acc = min(speed / accel, math.sqrt(distance / accel))
    v_top = accel * t_acc
    total = 2 * t_acc + (distance - accel * t_acc ** 2) / v_top
    t = np.arange(1, int(math.ceil(total / dt)) + 1) * dt
    t = np.minimum(t, total)
    up = 0.5 * accel * np.minimum(t, t_acc) ** 2
    cruise = v_top * np.clip(t - t_acc, 0.0, total - 2 * t_acc)
    down_t = np.clip(t - (total - t_acc), 0.0, t_acc)
    down = v_top * down_t - 0.5 * accel * down_t ** 2
    return np.clip((up + cruise + down) / distance, 0.0, 1.0)


def entry_configurations(traj: Trajectory) -> dict[int, np.ndarray]:
    """``{waypoint: joints}``: the first approach waypoint of each segment that the program
    enters by a ``movej`` to the pose's solution nearest ``entry_joints_rad`` (another arm
    configuration, :mod:`cadless.robot.configuration`), as the URScript does."""
    out = {}
    for s, idx in enumerate(traj.segment_indices()):
        q = traj.entry_joint(s)
        first = idx[traj.kind[idx] == APPROACH][:1]
        if len(first) and np.isfinite(q).all():
            out[int(first[0])] = q
    return out


def via_configurations(traj: Trajectory) -> dict[int, np.ndarray]:
    """``{waypoint: joints}``: for the entries of :func:`entry_configurations` that have one,
    the configuration the program moves to first (``movej(via)``, ``via_joints_rad``)."""
    out = {}
    for s, idx in enumerate(traj.segment_indices()):
        q, v = traj.entry_joint(s), traj.via_joint(s)
        first = idx[traj.kind[idx] == APPROACH][:1]
        if len(first) and np.isfinite(q).all() and np.isfinite(v).all():
            out[int(first[0])] = v
    return out


class _Recorder:
    """The samples of one execution at the control rate (the columns of :class:`ExecutionLog`)."""

    def __init__(self) -> None:
        self.time_s: list[float] = []
        self.tcp_m: list[np.ndarray] = []
        self.force_n: list[float] = []
        self.setpoint_n: list[float] = []
        self.following: list[bool] = []
        self.path_s_m: list[float] = []
        self.waypoint: list[int] = []
        self.contact: list[bool] = []
        self.joints_rad: list[np.ndarray] = []

    def add(self, t: float, tcp: np.ndarray, force: float, setpoint: float, following: bool, s: float,
            wp: int, contact: bool, joints_rad: np.ndarray) -> None:
        self.time_s.append(t)
        self.tcp_m.append(tcp)
        self.force_n.append(force)
        self.setpoint_n.append(setpoint)
        self.following.append(following)
        self.path_s_m.append(s)
        self.waypoint.append(wp)
        self.contact.append(contact)
        self.joints_rad.append(joints_rad)

    def __len__(self) -> int:
        return len(self.time_s)

    def log(self, info: dict[str, Any]) -> ExecutionLog:
        return ExecutionLog(np.asarray(self.time_s), np.asarray(self.tcp_m).reshape(-1, 3),
                            np.asarray(self.force_n), np.asarray(self.setpoint_n),
                            np.asarray(self.following, dtype=bool), np.asarray(self.path_s_m),
                            np.asarray(self.waypoint, dtype=np.int64), info,
                            contact=np.asarray(self.contact, dtype=bool),
                            joints_rad=np.asarray(self.joints_rad).reshape(-1, 6))


class _Model:
    """The physics model of one execution, its ids, and a second data for the IK's kinematics."""

    def __init__(self, backend: MujocoBackend, tcp2flange: np.ndarray) -> None:
        import mujoco  # start-up: MuJoCo only where the execution runs

        self.mj = mujoco
        self.model, self.data = backend._model(tcp2flange)
        self.kin = mujoco.MjData(self.model)   # kinematics of the reference joints (not the simulated ones)
        ids = mujoco.mj_name2id
        self.flange = ids(self.model, mujoco.mjtObj.mjOBJ_BODY, "flange")
        self.tip = ids(self.model, mujoco.mjtObj.mjOBJ_GEOM, "tip")
        self.workpiece = ids(self.model, mujoco.mjtObj.mjOBJ_GEOM, "workpiece")
        self.tcp = ids(self.model, mujoco.mjtObj.mjOBJ_SITE, "tcp")
        self.sensor = self.model.sensor_adr[ids(self.model, mujoco.mjtObj.mjOBJ_SENSOR, "ft_force")]

    def tip_contact(self) -> tuple[float, np.ndarray] | None:
        """(penetration depth, point) of the tip on the workpiece now, or None."""
        d = self.data
        best = None
        for i in range(d.ncon):
            c = d.contact[i]
            if {c.geom1, c.geom2} == {self.tip, self.workpiece} and (best is None or -c.dist > best[0]):
                best = (float(-c.dist), np.array(c.pos, dtype=float))
        return best


class _Execution:
    """One run of a trajectory: the controller (ticks, moves, force mode), the recorder, the monitor."""

    def __init__(self, backend: MujocoBackend, traj: Trajectory, progress: Callable[[float], None] | None) -> None:
        self.cfg, self.robot, self.traj, self.progress = backend.cfg, backend.robot, traj, progress
        self.m = _Model(backend, traj.tcp2flange)
        self.tcp2flange_inv = invert_transform(traj.tcp2flange)
        self.steps_per_tick = max(1, int(round(self.cfg.control_period_s / self.cfg.timestep_s)))
        self.dt = self.steps_per_tick * self.cfg.timestep_s
        self.alpha = self.dt / (self.cfg.force_filter_s + self.dt)
        self.cell_m = backend.heightfield.cell_m
        self.rec = _Recorder()
        self.monitor = None if backend.scene is None else \
            CollisionMonitor(backend.scene, traj.tcp2flange, backend.robot)
        self.t = self.f_filt = self.bias = self.s = 0.0
        self.where = Where(0, 0, "", "start", FREE)
        legs = np.linalg.norm(np.diff(traj.positions_m, axis=0), axis=1)
        self.expected_s = float(np.sum(legs / traj.speed_m_s[1:])) + 1.0 + 2 * self.cfg.settle_s
        self.q_ref = np.zeros(6)
        self.entries = entry_configurations(traj)
        self.vias = via_configurations(traj)
        self.configuration_notes: list[dict[str, Any]] = []

    # ---------------------------------------------------------------- ticks

    def at(self, wp: int, move: str, phase: str) -> None:
        """Note what the program does from now on (for the collision report)."""
        seg = int(self.traj.segment[min(wp, len(self.traj) - 1)])
        self.where = Where(wp, seg, self.traj.labels[seg] if seg < len(self.traj.labels) else "", move, phase)

    def tick_joints(self, q: np.ndarray, wp: int, setpoint: float = 0.0, following: bool = False) -> float:
        """One control period with the joint reference ``q``; returns the filtered force."""
        mj, m, d = self.m.mj, self.m.model, self.m.data
        self.q_ref = q
        d.ctrl[:6] = q
        touching = None
        for _ in range(self.steps_per_tick):
            mj.mj_step(m, d)
            touching = touching or self.m.tip_contact()
        self.t += self.dt
        raw = float(d.sensordata[self.m.sensor + 2]) - self.bias
        self.f_filt += self.alpha * (raw - self.f_filt)
        self.rec.add(self.t, d.site_xpos[self.m.tcp].copy(), self.f_filt, setpoint, following, self.s, wp,
                     touching is not None, d.qpos[:6].copy())
        if self.monitor is not None:
            self.monitor.observe(self.t, d.qpos[:6], self.where)
            self.monitor.observe_tip(self.t, None if touching is None else touching[0],
                                     d.site_xpos[self.m.tcp] if touching is None else touching[1], self.where)
        if self.progress is not None and len(self.rec) % 500 == 0:
            self.progress(min(0.99, self.t / self.expected_s))
        return self.f_filt

    def tick(self, p_ref: np.ndarray, r_ref: np.ndarray, wp: int, setpoint: float = 0.0,
             following: bool = False) -> float:
        """One control period with the TCP reference (``p_ref``, ``r_ref``), through the IK."""
        return self.tick_joints(self.ik(p_ref, r_ref, self.q_ref, wp), wp, setpoint, following)

    # ---------------------------------------------------------------- moves

    def move_linear(self, p0: np.ndarray, r0: np.ndarray, p1: np.ndarray, r1: np.ndarray, speed: float,
                    wp: int) -> None:
        """Position-mode ``movel``: positions linear, orientation slerped, at ``speed``; the
        joints follow continuously, as a UR controller's (no change of arm configuration)."""
        q_start = self.q_ref.copy()
        n = max(1, int(math.ceil(np.linalg.norm(p1 - p0) / (speed * self.dt))))
        for j in range(1, n + 1):
            t = j / n
            self.tick(p0 + t * (p1 - p0), _interp_rot(r0, r1, t), wp)
        self._note_configuration(q_start, p1, r1, wp)

    def _note_configuration(self, q_start: np.ndarray, p: np.ndarray, r: np.ndarray, wp: int) -> None:
        """Note a ``movel`` that ends in another configuration than its target's inverse
        kinematics nearest the start (what a planner that chains nearest solutions assumes);
        joints that differ by whole turns are the same arm shape and do not count."""
        nearest = self.ik(p, r, q_start, wp, closed_form=True)
        gap = float(np.abs((nearest - self.q_ref + math.pi) % (2 * math.pi) - math.pi).max())  # full turns: same arm
        if gap > CONFIGURATION_GAP_RAD:
            self.configuration_notes.append(
                {"waypoint": wp, "segment": self.where.segment, "label": self.where.label, "move": self.where.move,
                 "max_joint_difference_rad": round(gap, 3), "executed_joints_rad": np.round(self.q_ref, 4).tolist(),
                 "nearest_joints_rad": np.round(nearest, 4).tolist()})

    def move_joints(self, q0: np.ndarray, q1: np.ndarray, wp: int) -> None:
        """``movej``: joints linear, trapezoidal on the leading joint."""
        for f in trapezoid_fractions(float(np.abs(q1 - q0).max()), self.cfg.joint_speed_rad_s,
                                     self.cfg.joint_accel_rad_s2, self.dt):
            self.tick_joints(q0 + f * (q1 - q0), wp)

    def zero_sensor(self, p: np.ndarray, r: np.ndarray, wp: int) -> None:
        """Hold still 0.1 s and take the mean of the second half as the bias (``zero_ftsensor``)."""
        vals = []
        for _ in range(int(0.1 / self.dt)):
            self.tick(p, r, wp)
            vals.append(float(self.m.data.sensordata[self.m.sensor + 2]))
        self.bias = float(np.mean(vals[len(vals) // 2:]))
        self.f_filt = 0.0

    def touch_down(self, j: int) -> float:
        """Force-mode descent onto waypoint ``j`` and settling; returns the offset along tool z
        from the nominal waypoint (negative = above it)."""
        cfg, pos, rots = self.cfg, self.traj.positions_m, self.traj.rotations
        f_set = float(self.traj.force_n[j])
        z_off = -cfg.clearance_m
        t0, reached = self.t, None
        while True:
            f = self.tick(pos[j] + z_off * rots[j][:, 2], rots[j], j, f_set)
            z_off += float(np.clip(cfg.force_gain_m_s_n * (f_set - f), -cfg.max_compliant_speed_m_s,
                                   cfg.approach_speed_m_s)) * self.dt
            if reached is None and f >= 0.9 * f_set:
                reached = self.t
            if reached is not None and self.t - reached >= cfg.settle_s:
                return z_off
            if self.t - t0 > cfg.touch_timeout_s:
                raise StageError(f"execution: no contact found below waypoint {j} within "
                                 f"{cfg.touch_timeout_s:.0f} s ({cfg.approach_speed_m_s * 1e3:.0f} mm/s, "
                                 f"{-z_off * 1e3:.1f} mm past it)")

    def follow(self, j: int, k: int, z_off: float) -> np.ndarray:
        """Force mode along the contact waypoints ``j..k``; returns the TCP reference at the end."""
        cfg, traj = self.cfg, self.traj
        pos, rots = traj.positions_m, traj.rotations
        for w in range(j, k):
            self.at(w + 1, "contact pass", CONTACT_PHASE)
            seg = pos[w + 1] - pos[w]
            length = float(np.linalg.norm(seg))
            steps = max(1, int(math.ceil(length / (float(traj.speed_m_s[w + 1]) * self.dt))))
            s0 = self.s
            for m in range(1, steps + 1):
                t = m / steps
                r = _interp_rot(rots[w], rots[w + 1], t)
                f_set = float(traj.force_n[w] + t * (traj.force_n[w + 1] - traj.force_n[w]))
                self.s = s0 + t * length
                f = self.tick(pos[w] + t * seg + z_off * r[:, 2], r, w + 1, f_set, True)
                z_off += float(np.clip(cfg.force_gain_m_s_n * (f_set - f), -cfg.max_compliant_speed_m_s,
                                       cfg.max_compliant_speed_m_s)) * self.dt
        return pos[k] + z_off * rots[k][:, 2]

    # ---------------------------------------------------------------- the program

    def start(self) -> tuple[np.ndarray, np.ndarray]:
        """From home (``movej`` to the first waypoint's solution nearest it) or at the first waypoint."""
        pos, rots, home = self.traj.positions_m, self.traj.rotations, self.cfg.home_joints_rad
        near = np.asarray(self.cfg.joints_near_rad if home is None else home, float)
        q0 = self.ik(pos[0], rots[0], self.entries.get(0, near), 0, closed_form=True)
        d = self.m.data
        d.qpos[:6] = d.ctrl[:6] = self.q_ref = q0 if home is None else np.asarray(home, float)
        self.m.mj.mj_forward(self.m.model, d)
        if home is not None:
            self.at(0, "move from home", FREE)
            self.move_joints(np.asarray(home, float), q0, 0)
        self.at(0, "settle at the first waypoint", FREE)
        for _ in range(int(0.1 / self.dt)):   # settle at the first waypoint
            self.tick(pos[0], rots[0], 0)
        return pos[0].copy(), rots[0].copy()

    def run(self) -> ExecutionLog:
        """The whole program: home, approach, each pass, travel, retract, home."""
        traj, cfg = self.traj, self.cfg
        pos, rots, contact = traj.positions_m, traj.rotations, traj.contact
        t_wall = time.perf_counter()
        cur_p, cur_r = self.start()
        i, n = 0, len(traj)
        while i < n - 1:
            if not contact[i + 1] and i + 1 in self.entries:   # into another arm configuration: movej
                self.at(i + 1, "joint move into another arm configuration", FREE)
                q1 = self.ik(pos[i + 1], rots[i + 1], self.entries[i + 1], i + 1, closed_form=True)
                if i + 1 in self.vias:   # through a posture clear of the scene first, as the URScript
                    self.move_joints(self.q_ref.copy(), np.asarray(self.vias[i + 1], float), i + 1)
                self.move_joints(self.q_ref.copy(), q1, i + 1)
                cur_p, cur_r, i = pos[i + 1].copy(), rots[i + 1].copy(), i + 1
                continue
            if not contact[i + 1]:   # a position move (leaving force mode if in it)
                self.at(i + 1, "retract" if contact[i] else "approach/travel", CONTACT_PHASE if contact[i] else FREE)
                self.move_linear(cur_p, cur_r, pos[i + 1], rots[i + 1], float(traj.speed_m_s[i + 1]), i + 1)
                cur_p, cur_r, i = pos[i + 1].copy(), rots[i + 1].copy(), i + 1
                continue
            j = i + 1 if not contact[i] else i   # a contact pass starts at waypoint j
            k = j
            while k + 1 < n and contact[k + 1] and traj.segment[k + 1] == traj.segment[j]:
                k += 1
            self.at(j, "descent to the surface", CONTACT_PHASE)
            above = pos[j] - cfg.clearance_m * rots[j][:, 2]
            self.move_linear(cur_p, cur_r, above, rots[j], min(cfg.approach_speed_m_s * 4, 0.05), j)
            self.zero_sensor(above, rots[j], j)
            cur_p, cur_r, i = self.follow(j, k, self.touch_down(j)), rots[k].copy(), k
        if cfg.home_joints_rad is not None:
            self.at(n - 1, "move back home", FREE)
            home = self.robot.forward(np.asarray(cfg.home_joints_rad, float))
            sols = self.robot.inverse(home, self.q_ref)
            self.move_joints(self.q_ref.copy(), sols[0] if len(sols) else np.asarray(cfg.home_joints_rad), n - 1)
        if self.progress is not None:
            self.progress(1.0)
        return self.rec.log(self.info(time.perf_counter() - t_wall))

    def info(self, wall: float) -> dict[str, Any]:
        cfg = self.cfg
        out = {"backend": "mujoco", "timestep_s": cfg.timestep_s, "control_period_s": self.dt,
               "tool_stiffness_n_m": cfg.tool_stiffness_n_m, "force_gain_m_s_n": cfg.force_gain_m_s_n,
               "sim_time_s": self.t, "wall_time_s": wall,
               "real_time_factor": self.t / wall if wall > 0 else math.inf,
               "heightfield_cell_m": self.cell_m, "home_moves": cfg.home_joints_rad is not None,
               "configuration_changes": self.configuration_notes}
        if self.monitor is not None:
            out["collisions"] = [c.to_json() for c in self.monitor.finish()]
            out["collision_checks"] = self.monitor.checks
            out["collision_time_s"] = round(self.monitor.time_s, 4)
        return out

    # ---------------------------------------------------------------- inverse kinematics

    def ik(self, p: np.ndarray, r: np.ndarray, near: np.ndarray, wp: int, closed_form: bool = False) -> np.ndarray:
        """Joints of the TCP pose (``p``, ``r``) nearest to ``near``.

        The reference moves a fraction of a millimetre per control tick: Newton steps on the
        DH Jacobian from the last solution converge in one or two iterations (about 20 times
        cheaper than the closed form); the closed form when they do not (or ``closed_form``).

        Raises
        ------
        UnreachableError
            If the pose has no solution.
        """
        tcp2base = np.eye(4)
        tcp2base[:3, :3], tcp2base[:3, 3] = r, p
        target = tcp2base @ self.tcp2flange_inv
        if not closed_form:
            q = self._newton(target, near)
            if q is not None:
                return q
        sols = self.robot.inverse(target, near)
        if len(sols) == 0:
            raise UnreachableError(f"execution: waypoint {wp} at {np.round(p, 4).tolist()} m is out of reach")
        return sols[0]

    def _newton(self, target: np.ndarray, near: np.ndarray) -> np.ndarray | None:
        mj, model, kd, flange = self.m.mj, self.m.model, self.m.kin, self.m.flange
        q = np.array(near, dtype=np.float64)
        jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
        for it in range(4):
            kd.qpos[:6] = q
            mj.mj_kinematics(model, kd)
            pe, re = kd.xpos[flange], kd.xmat[flange].reshape(3, 3)
            err = np.r_[target[:3, 3] - pe, matrix_to_rotvec(target[:3, :3] @ re.T)]
            if np.abs(err).max() < 1e-10 or it == 3:
                break
            mj.mj_comPos(model, kd)
            mj.mj_jacBody(model, kd, jacp, jacr, flange)
            try:
                q = q + np.linalg.solve(np.vstack([jacp[:, :6], jacr[:, :6]]), err)
            except np.linalg.LinAlgError:
                break
        return q if np.abs(err).max() < 1e-9 and np.abs(q - near).max() < 0.2 else None


class MujocoBackend:
    """The simulated UR5e (see the module docstring); implements ``ExecutionBackend``.

    Parameters
    ----------
    heightfield : HeightField
        The true workpiece (see :func:`~cadless.robot.execution.heightfield.heightfield_from_mesh`).
    cfg : MujocoConfig
    robot : DHRobot
    scene : ExecutionScene, optional
        The reconstructed cell as collision geometry (:mod:`.scene`); with it every contact
        other than the tool on the workpiece in a contact phase is reported
        (:mod:`.collisions`). None: no collision check.
    """

    name = "mujoco"

    def __init__(self, heightfield: HeightField, cfg: MujocoConfig = MujocoConfig(), robot: DHRobot = UR5E,
                 scene: ExecutionScene | None = None) -> None:
        self.heightfield = heightfield
        self.cfg = cfg.check()
        self.robot = robot
        self.scene = scene

    def _model(self, tcp2flange: np.ndarray) -> tuple[Any, Any]:
        """The physics model and its data, the heights loaded."""
        import mujoco  # start-up: MuJoCo only where the execution runs

        model = mujoco.MjModel.from_xml_string(build_mjcf(tcp2flange, self.heightfield, self.cfg, self.robot))
        hf = self.heightfield
        elev = max(float(hf.heights_m.max() - hf.table_z_m), 1e-4)
        model.hfield_data[:] = np.clip((hf.heights_m - hf.table_z_m) / elev, 0.0, 1.0).ravel()
        return model, mujoco.MjData(model)

    def execute(self, trajectory: Trajectory, progress: Callable[[float], None] | None = None) -> ExecutionLog:
        """Follow ``trajectory`` (see :class:`ExecutionBackend`), the whole program.

        Parameters
        ----------
        trajectory : Trajectory
        progress : callable, optional
            Called with the fraction done, once a simulated second.

        Returns
        -------
        ExecutionLog
            ``info`` holds ``sim_time_s``, ``wall_time_s`` and ``real_time_factor``; with a
            scene, ``collisions`` (:meth:`Collision.to_json` each) and ``collision_checks``.

        Raises
        ------
        UnreachableError
            If a pose along the path has no inverse-kinematics solution.
        StageError
            If the tool finds no surface below a pass's first waypoint within
            ``touch_timeout_s``. (The sensor is zeroed ``clearance_m`` above that
            waypoint: a trajectory more than that far below the true surface zeroes it
            in contact, as a real robot would.)
        """
        return _Execution(self, check_executable(trajectory), progress).run()


def mujoco_backend(heightfield: HeightField, cfg: MujocoConfig | None = None, **kwargs: Any) -> MujocoBackend:
    """Factory for the registry: ``get_backend("mujoco", heightfield=..., cfg=..., scene=...)``
    (None: the default config)."""
    return MujocoBackend(heightfield, cfg or MujocoConfig(), **kwargs)
