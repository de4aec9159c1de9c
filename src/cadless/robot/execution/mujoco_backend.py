"""The simulated robot: a UR5e in MuJoCo following a trajectory in force mode along tool z.

The model (:func:`build_mjcf`): the six links built from the DH table of
:mod:`cadless.robot.kinematics` (link ``i`` rotates about the previous DH frame's z axis;
the next link sits at ``Tz(d_i) Tx(a_i) Rx(alpha_i)``), so the flange of the model is the
flange of :meth:`DHRobot.forward`. The joints are stiff position servos (a UR arm is
position controlled) with gravity compensation. At the flange a force sensor (the e-Series
built-in F/T sensor) carries the tool: a housing and a tip on a slide joint along tool z
with a spring of a few kN/m (the compliant pad; a rigid tip on a stiff arm chatters), its
sphere touching at the TCP of ``tcp2flange``. The workpiece is a heightfield ray-cast
from the true CAD (a mesh would collide as its convex hull).

The controller (:class:`MujocoBackend`) behaves like UR ``force_mode`` with one compliant
axis (tool z): on the other axes the TCP follows the waypoints at their speed; along tool
z an admittance law moves the TCP at ``gain * (F_set - F_measured)``, limited to
``max_compliant_speed_m_s``, on top of the waypoint height (the papers: the force loop
"adjusts the z-axis value for each point of the trajectory"). Before each contact pass the
sensor is zeroed in free air (``zero_ftsensor()``), the tool moves in position mode to a
clearance above the first contact waypoint and comes down in force mode at no more than
``approach_speed_m_s``; after the pass it leaves force mode and moves to the next
(non-contact) waypoint. Inverse kinematics is the closed form of
:meth:`DHRobot.inverse`, nearest to the current joints, at the 500 Hz control rate.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from cadless.errors import InputError, StageError, UnreachableError
from cadless.geometry import invert_transform, matrix_to_rotvec, rotvec_to_matrix
from cadless.robot.execution.backend import ExecutionLog, check_executable
from cadless.robot.execution.heightfield import HeightField
from cadless.robot.kinematics import UR5E, DHRobot
from cadless.trajectory import Trajectory

log = logging.getLogger(__name__)

#: UR5e link masses (kg), Universal Robots' published dynamics parameters.
UR5E_LINK_MASSES_KG = (3.761, 8.058, 2.846, 1.37, 1.3, 0.365)
#: A joint configuration with the elbow up and the wrist pointing down (IK preference).
ELBOW_UP_WRIST_DOWN_RAD = (-math.pi / 2, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)


@dataclass(frozen=True)
class MujocoConfig:
    """Simulation and controller settings (SI units).

    Attributes
    ----------
    timestep_s : float, seconds
        Physics step.
    control_period_s : float, seconds
        Controller period (the UR controller runs at 500 Hz).
    tool_stiffness_n_m : float, newtons per metre
        Spring of the compliant tool along tool z.
    tool_damping_ratio : float
    tool_mass_kg : float
        Moving mass of the tool tip (plus ``tool_armature_kg`` of reflected mass).
    tool_armature_kg : float
    tool_travel_m : float, metres
        Compression the tool allows before it bottoms out.
    tip_radius_m : float, metres
    friction : float
        Sliding friction coefficient of the tip on the workpiece (MuJoCo combines as max).
    contact_timeconst_s : float, seconds
        MuJoCo ``solref`` time constant of the tip-workpiece contact (its softness; a
        stiffer contact makes the tip chatter on the heightfield's cells).
    force_gain_m_s_n : float, metres per second per newton
        Admittance gain along tool z (UR: damping / gain scaling).
    max_compliant_speed_m_s : float, metres per second
        Speed limit along the compliant axis (force_mode ``limits``).
    approach_speed_m_s : float, metres per second
        Speed limit while coming down onto the surface (<= 10 mm/s).
    clearance_m : float, metres
        Height above the first contact waypoint where force mode starts.
    settle_s : float, seconds
        Time held at the first contact point once the force is reached, before moving.
    touch_timeout_s : float, seconds
        Give up if no contact is found within this time of coming down.
    force_filter_s : float, seconds
        Time constant of the first-order filter on the measured force.
    joint_kp : float, newton-metres per radian
    joint_kv : float, newton-metre-seconds per radian
    contact_lost_n : float, newtons
        For real robots: force below which contact counts as lost (the simulation also
        knows it physically).
    """

    timestep_s: float = 0.001
    control_period_s: float = 0.002
    tool_stiffness_n_m: float = 3000.0
    tool_damping_ratio: float = 0.7
    tool_mass_kg: float = 0.05
    tool_armature_kg: float = 0.2
    tool_travel_m: float = 0.015
    tip_radius_m: float = 0.005
    friction: float = 0.2
    contact_timeconst_s: float = 0.02
    force_gain_m_s_n: float = 0.004
    max_compliant_speed_m_s: float = 0.02
    approach_speed_m_s: float = 0.005
    clearance_m: float = 0.005
    settle_s: float = 0.3
    touch_timeout_s: float = 10.0
    force_filter_s: float = 0.004
    joint_kp: float = 20000.0
    joint_kv: float = 400.0
    contact_lost_n: float = 0.2

    def check(self) -> MujocoConfig:
        """Return self or raise :class:`InputError` for a non-positive setting."""
        for name in ("timestep_s", "control_period_s", "tool_stiffness_n_m", "tool_mass_kg", "tip_radius_m",
                     "force_gain_m_s_n", "max_compliant_speed_m_s", "approach_speed_m_s", "joint_kp"):
            if not getattr(self, name) > 0:
                raise InputError(f"MujocoConfig.{name}: expected > 0, got {getattr(self, name)}")
        if self.control_period_s < self.timestep_s:
            raise InputError("MujocoConfig: control_period_s must be >= timestep_s")
        return self


def _quat(rot: np.ndarray) -> str:
    """MuJoCo quaternion (w x y z) of a 3x3 rotation."""
    rv = matrix_to_rotvec(rot)
    angle = float(np.linalg.norm(rv))
    if angle < 1e-12:
        return "1 0 0 0"
    axis = rv / angle
    w, s = math.cos(angle / 2), math.sin(angle / 2)
    return " ".join(f"{x:.12g}" for x in (w, *(axis * s)))


def _vec(v: Any) -> str:
    return " ".join(f"{float(x):.12g}" for x in v)


def build_mjcf(tcp2flange: np.ndarray, heightfield: HeightField, cfg: MujocoConfig = MujocoConfig(),
               robot: DHRobot = UR5E) -> str:
    """The MJCF model of the cell: arm from the DH table, compliant tool, F/T sensor, workpiece.

    Parameters
    ----------
    tcp2flange : (4, 4) float64
        TCP in the flange frame (from ``trajectory.json``).
    heightfield : HeightField
        The true workpiece and table, base frame.
    cfg : MujocoConfig
    robot : DHRobot

    Returns
    -------
    str
        MJCF XML. Heights are loaded by :class:`MujocoBackend` into ``hfield_data``.
    """
    hf = heightfield
    rx = (hf.xs_m[-1] - hf.xs_m[0]) / 2
    ry = (hf.ys_m[-1] - hf.ys_m[0]) / 2
    elev = max(float(hf.heights_m.max() - hf.table_z_m), 1e-4)
    cx, cy = (hf.xs_m[-1] + hf.xs_m[0]) / 2, (hf.ys_m[-1] + hf.ys_m[0]) / 2
    k = cfg.tool_stiffness_n_m
    m_eff = cfg.tool_mass_kg + cfg.tool_armature_kg
    c = 2 * cfg.tool_damping_ratio * math.sqrt(k * m_eff)
    solref = f"{cfg.contact_timeconst_s:.6g} 1"
    lines = [
        '<mujoco model="cadless_ur5e">',
        f'  <option timestep="{cfg.timestep_s}" integrator="implicitfast"/>',
        '  <compiler angle="radian"/>',
        f'  <asset><hfield name="workpiece" nrow="{len(hf.ys_m)}" ncol="{len(hf.xs_m)}" '
        f'size="{rx:.9g} {ry:.9g} {elev:.9g} 0.01"/></asset>',
        '  <worldbody>',
        f'    <geom name="workpiece" type="hfield" hfield="workpiece" pos="{cx:.9g} {cy:.9g} {hf.table_z_m:.9g}" '
        f'friction="{cfg.friction} 0.005 0.0001" solref="{solref}" contype="1" conaffinity="1"/>',
    ]
    indent = "    "
    pos, quat = np.zeros(3), np.eye(3)
    for i in range(6):
        r = 0.05 if i < 3 else 0.04
        lines.append(f'{indent}<body name="link{i + 1}" pos="{_vec(pos)}" quat="{_quat(quat)}" gravcomp="1">')
        lines.append(f'{indent}  <inertial pos="0 0 0" mass="{UR5E_LINK_MASSES_KG[i]}" '
                     f'diaginertia="0.02 0.02 0.02"/>')
        lines.append(f'{indent}  <joint name="j{i + 1}" axis="0 0 1" damping="5" armature="0.5"/>')
        # Visual link: from this joint to the next one (no collisions: only the tip touches).
        a, d = robot.a_m[i], robot.d_m[i]
        if abs(a) + abs(d) > 1e-9:
            lines.append(f'{indent}  <geom type="capsule" fromto="0 0 0 {a:.6g} 0 {d:.6g}" size="{r}" '
                         'contype="0" conaffinity="0" mass="0"/>')
        pos = np.array([robot.a_m[i], 0.0, robot.d_m[i]])
        ca, sa = math.cos(robot.alpha_rad[i]), math.sin(robot.alpha_rad[i])
        quat = np.array([[1, 0, 0], [0, ca, -sa], [0, sa, ca]])
        indent += "  "
    t_rot, t_pos = tcp2flange[:3, :3], tcp2flange[:3, 3]
    lines += [
        f'{indent}<body name="flange" pos="{_vec(pos)}" quat="{_quat(quat)}" gravcomp="1">',
        f'{indent}  <inertial pos="0 0 0" mass="0.001" diaginertia="1e-6 1e-6 1e-6"/>',
        f'{indent}  <site name="ft" pos="0 0 0" quat="{_quat(t_rot)}"/>',
        (f'{indent}  <geom name="tool_shaft" type="capsule" fromto="0 0 0 {_vec(t_pos * 0.9)}" size="0.008" '
         'contype="0" conaffinity="0" mass="0.15"/>') if np.linalg.norm(t_pos) > 0.002 else
        f'{indent}  <geom name="tool_shaft" type="sphere" size="0.01" contype="0" conaffinity="0" mass="0.15"/>',
        f'{indent}  <body name="tip" pos="{_vec(t_pos)}" quat="{_quat(t_rot)}">',
        f'{indent}    <joint name="tool_spring" type="slide" axis="0 0 1" stiffness="{k}" damping="{c:.6g}" '
        f'armature="{cfg.tool_armature_kg}" range="{-cfg.tool_travel_m} 0.002" limited="true"/>',
        f'{indent}    <geom name="tip" type="sphere" pos="0 0 {-cfg.tip_radius_m}" size="{cfg.tip_radius_m}" '
        f'mass="{cfg.tool_mass_kg}" friction="{cfg.friction} 0.005 0.0001" solref="{solref}" '
        'contype="1" conaffinity="1" condim="3"/>',
        f'{indent}    <site name="tcp" pos="0 0 0"/>',
        f'{indent}  </body>',
        f'{indent}</body>',
    ]
    for i in range(6):
        indent = indent[:-2]
        lines.append(f"{indent}</body>")
    lines += ['  </worldbody>', '  <actuator>']
    lines += [f'    <position name="a{i + 1}" joint="j{i + 1}" kp="{cfg.joint_kp}" kv="{cfg.joint_kv}"/>'
              for i in range(6)]
    lines += ['  </actuator>', '  <sensor><force name="ft_force" site="ft"/></sensor>', '</mujoco>']
    return "\n".join(lines)


def _interp_rot(r0: np.ndarray, r1: np.ndarray, t: float) -> np.ndarray:
    return r0 @ rotvec_to_matrix(t * matrix_to_rotvec(r0.T @ r1))


class MujocoBackend:
    """The simulated UR5e (see the module docstring); implements ``ExecutionBackend``.

    Parameters
    ----------
    heightfield : HeightField
        The true workpiece (see :func:`~cadless.robot.execution.heightfield.heightfield_from_mesh`).
    cfg : MujocoConfig
    robot : DHRobot
    joints_near_rad : (6,) float, radians
        Preferred configuration for the first inverse-kinematics solution.
    """

    name = "mujoco"

    def __init__(self, heightfield: HeightField, cfg: MujocoConfig = MujocoConfig(), robot: DHRobot = UR5E,
                 joints_near_rad: Any = ELBOW_UP_WRIST_DOWN_RAD) -> None:
        self.heightfield = heightfield
        self.cfg = cfg.check()
        self.robot = robot
        self.joints_near_rad = np.asarray(joints_near_rad, dtype=np.float64)

    # ------------------------------------------------------------------ model

    def _model(self, tcp2flange: np.ndarray) -> tuple[Any, Any]:
        import mujoco

        model = mujoco.MjModel.from_xml_string(build_mjcf(tcp2flange, self.heightfield, self.cfg, self.robot))
        hf = self.heightfield
        elev = max(float(hf.heights_m.max() - hf.table_z_m), 1e-4)
        model.hfield_data[:] = np.clip((hf.heights_m - hf.table_z_m) / elev, 0.0, 1.0).ravel()
        return model, mujoco.MjData(model)

    # ------------------------------------------------------------------ execution

    def execute(self, trajectory: Trajectory, progress: Callable[[float], None] | None = None) -> ExecutionLog:
        """Follow ``trajectory`` (see :class:`ExecutionBackend`).

        Parameters
        ----------
        trajectory : Trajectory
        progress : callable, optional
            Called with the fraction done, once a simulated second.

        Returns
        -------
        ExecutionLog
            ``info`` holds ``sim_time_s``, ``wall_time_s`` and ``real_time_factor``.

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
        import mujoco

        cfg = self.cfg
        traj = check_executable(trajectory)
        model, data = self._model(traj.tcp2flange)
        self._tcp2flange_inv = invert_transform(traj.tcp2flange)
        # Kinematics of the reference joints (not the simulated ones), for the IK steps.
        self._kin = (model, mujoco.MjData(model))
        self._flange_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "flange")
        tip_geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "tip")
        wp_geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "workpiece")
        tcp_site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tcp")
        sensor_adr = model.sensor_adr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, "ft_force")]
        steps_per_tick = max(1, int(round(cfg.control_period_s / cfg.timestep_s)))
        dt = steps_per_tick * cfg.timestep_s
        rots = traj.rotations
        pos = traj.positions_m
        q_ref = self._ik(pos[0], rots[0], self.joints_near_rad, 0)
        data.qpos[:6] = q_ref
        data.ctrl[:6] = q_ref
        mujoco.mj_forward(model, data)

        legs = np.linalg.norm(np.diff(pos, axis=0), axis=1)
        expected_s = float(np.sum(legs / traj.speed_m_s[1:])) + 1.0 + 2 * cfg.settle_s
        rec: dict[str, list[Any]] = {k: [] for k in ("t", "p", "f", "sp", "fol", "s", "wp", "c")}
        state = {"t": 0.0, "f_filt": 0.0, "bias": 0.0, "s": 0.0}
        alpha = dt / (cfg.force_filter_s + dt)

        def contact_now() -> bool:
            for i in range(data.ncon):
                g1, g2 = data.contact[i].geom1, data.contact[i].geom2
                if (g1 == tip_geom and g2 == wp_geom) or (g2 == tip_geom and g1 == wp_geom):
                    return True
            return False

        def tick(p_ref: np.ndarray, r_ref: np.ndarray, wp: int, setpoint: float, following: bool) -> float:
            nonlocal q_ref
            q_ref = self._ik(p_ref, r_ref, q_ref, wp)
            data.ctrl[:6] = q_ref
            touching = False
            for _ in range(steps_per_tick):
                mujoco.mj_step(model, data)
                touching = touching or contact_now()
            state["t"] += dt
            raw = float(data.sensordata[sensor_adr + 2]) - state["bias"]
            state["f_filt"] += alpha * (raw - state["f_filt"])
            rec["t"].append(state["t"])
            rec["p"].append(data.site_xpos[tcp_site].copy())
            rec["f"].append(state["f_filt"])
            rec["sp"].append(setpoint)
            rec["fol"].append(following)
            rec["s"].append(state["s"])
            rec["wp"].append(wp)
            rec["c"].append(touching)
            if progress is not None and len(rec["t"]) % 500 == 0:
                progress(min(0.99, state["t"] / expected_s))
            return state["f_filt"]

        def move_position(p0: np.ndarray, r0: np.ndarray, p1: np.ndarray, r1: np.ndarray, speed: float,
                          wp: int) -> None:
            n = max(1, int(math.ceil(np.linalg.norm(p1 - p0) / (speed * dt))))
            for j in range(1, n + 1):
                t = j / n
                tick(p0 + t * (p1 - p0), _interp_rot(r0, r1, t), wp, 0.0, False)

        def zero_sensor(p: np.ndarray, r: np.ndarray, wp: int) -> None:
            vals = []
            for _ in range(int(0.1 / dt)):
                tick(p, r, wp, 0.0, False)
                vals.append(float(data.sensordata[sensor_adr + 2]))
            state["bias"] = float(np.mean(vals[len(vals) // 2:]))
            state["f_filt"] = 0.0

        # Settle at the first waypoint.
        for _ in range(int(0.1 / dt)):
            tick(pos[0], rots[0], 0, 0.0, False)
        cur_p, cur_r = pos[0].copy(), rots[0].copy()
        contact = traj.contact
        i = 0
        n = len(traj)
        t_wall = time.perf_counter()
        while i < n - 1:
            if not (contact[i + 1]):
                # Position move to the next waypoint (leaving force mode if in it).
                move_position(cur_p, cur_r, pos[i + 1], rots[i + 1], float(traj.speed_m_s[i + 1]), i + 1)
                cur_p, cur_r = pos[i + 1].copy(), rots[i + 1].copy()
                i += 1
                continue
            # A contact pass starts at waypoint j = i + 1 (or i if i is itself contact).
            j = i + 1 if not contact[i] else i
            k = j
            while k + 1 < n and contact[k + 1] and traj.segment[k + 1] == traj.segment[j]:
                k += 1
            z_j = rots[j][:, 2]
            above = pos[j] - cfg.clearance_m * z_j
            move_position(cur_p, cur_r, above, rots[j], min(cfg.approach_speed_m_s * 4, 0.05), j)
            zero_sensor(above, rots[j], j)
            self._pass(traj, j, k, tick, dt, state)
            cur_p, cur_r = state["p_end"], rots[k].copy()
            i = k
        if progress is not None:
            progress(1.0)
        wall = time.perf_counter() - t_wall
        sim_t = state["t"]
        info = {"backend": self.name, "timestep_s": cfg.timestep_s, "control_period_s": dt,
                "tool_stiffness_n_m": cfg.tool_stiffness_n_m, "force_gain_m_s_n": cfg.force_gain_m_s_n,
                "sim_time_s": sim_t, "wall_time_s": wall,
                "real_time_factor": sim_t / wall if wall > 0 else math.inf,
                "heightfield_cell_m": self.heightfield.cell_m}
        return ExecutionLog(np.asarray(rec["t"]), np.asarray(rec["p"]).reshape(-1, 3), np.asarray(rec["f"]),
                            np.asarray(rec["sp"]), np.asarray(rec["fol"], dtype=bool), np.asarray(rec["s"]),
                            np.asarray(rec["wp"], dtype=np.int64), info,
                            contact=np.asarray(rec["c"], dtype=bool))

    def _pass(self, traj: Trajectory, j: int, k: int, tick: Any, dt: float, state: dict[str, Any]) -> None:
        """Force-mode touch-down at waypoint ``j``, then follow waypoints ``j..k``."""
        cfg = self.cfg
        pos, rots = traj.positions_m, traj.rotations
        f_set = float(traj.force_n[j])
        # Offset along tool z from the nominal waypoint (negative = above it).
        z_off = -cfg.clearance_m
        t0 = state["t"]
        reached = None
        while True:
            f = tick(pos[j] + z_off * rots[j][:, 2], rots[j], j, f_set, False)
            v = float(np.clip(cfg.force_gain_m_s_n * (f_set - f), -cfg.max_compliant_speed_m_s,
                              cfg.approach_speed_m_s))
            z_off += v * dt
            if reached is None and f >= 0.9 * f_set:
                reached = state["t"]
            if reached is not None and state["t"] - reached >= cfg.settle_s:
                break
            if state["t"] - t0 > cfg.touch_timeout_s:
                raise StageError(f"execution: no contact found below waypoint {j} within "
                                 f"{cfg.touch_timeout_s:.0f} s ({cfg.approach_speed_m_s * 1e3:.0f} mm/s, "
                                 f"{-z_off * 1e3:.1f} mm past it)")
        for w in range(j, k):
            seg = pos[w + 1] - pos[w]
            length = float(np.linalg.norm(seg))
            speed = float(traj.speed_m_s[w + 1])
            steps = max(1, int(math.ceil(length / (speed * dt))))
            s0 = state["s"]
            for m in range(1, steps + 1):
                t = m / steps
                r = _interp_rot(rots[w], rots[w + 1], t)
                f_set = float(traj.force_n[w] + t * (traj.force_n[w + 1] - traj.force_n[w]))
                state["s"] = s0 + t * length
                f = tick(pos[w] + t * seg + z_off * r[:, 2], r, w + 1, f_set, True)
                v = float(np.clip(cfg.force_gain_m_s_n * (f_set - f), -cfg.max_compliant_speed_m_s,
                                  cfg.max_compliant_speed_m_s))
                z_off += v * dt
        state["p_end"] = pos[k] + z_off * rots[k][:, 2]

    def _ik(self, p: np.ndarray, r: np.ndarray, near: np.ndarray, wp: int) -> np.ndarray:
        tcp2base = np.eye(4)
        tcp2base[:3, :3], tcp2base[:3, 3] = r, p
        target = tcp2base @ self._tcp2flange_inv
        # The reference moves a fraction of a millimetre per control tick: Newton steps on the
        # DH Jacobian from the last solution converge in one or two iterations (about 20 times
        # cheaper than the closed form); fall back to the closed form if they do not.
        import mujoco

        model, kd = self._kin
        q = np.array(near, dtype=np.float64)
        jacp, jacr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
        for it in range(4):
            kd.qpos[:6] = q
            mujoco.mj_kinematics(model, kd)
            pe, re = kd.xpos[self._flange_body], kd.xmat[self._flange_body].reshape(3, 3)
            err = np.r_[target[:3, 3] - pe, matrix_to_rotvec(target[:3, :3] @ re.T)]
            if np.abs(err).max() < 1e-10 or it == 3:
                break
            mujoco.mj_comPos(model, kd)
            mujoco.mj_jacBody(model, kd, jacp, jacr, self._flange_body)
            try:
                q = q + np.linalg.solve(np.vstack([jacp[:, :6], jacr[:, :6]]), err)
            except np.linalg.LinAlgError:
                break
        if np.abs(err).max() < 1e-9 and np.abs(q - near).max() < 0.2:
            return q
        sols = self.robot.inverse(target, near)
        if len(sols) == 0:
            raise UnreachableError(f"execution: waypoint {wp} at {np.round(p, 4).tolist()} m is out of reach")
        return sols[0]



def mujoco_backend(heightfield: HeightField, cfg: MujocoConfig | None = None, **kwargs: Any) -> MujocoBackend:
    """Factory for the registry: ``get_backend("mujoco", heightfield=..., cfg=...)`` (None: the default config)."""
    return MujocoBackend(heightfield, cfg or MujocoConfig(), **kwargs)
