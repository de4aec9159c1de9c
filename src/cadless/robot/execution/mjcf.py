"""MJCF of the simulated cell: the physics model (arm, compliant tool, sensor, true workpiece)
and the collision model (arm capsules, tool, camera, reconstructed scene), and the
simulation's settings (:class:`MujocoConfig`).

Both chains are built from the DH table of :mod:`cadless.robot.kinematics` (link ``i``
rotates about the previous DH frame's z axis; the next link sits at
``Tz(d_i) Tx(a_i) Rx(alpha_i)``), so the flange of either model is the flange of
:meth:`DHRobot.forward`, and the joint angles of one are the joint angles of the other.

The collision model (:func:`collision_mjcf`) has no dynamics: the backend sets its joints
to the simulated ones and asks MuJoCo's collision (``mj_collision``) which of its geoms
penetrate the scene. Contact filtering is by bit masks (MuJoCo collides two geoms when
``contype1 & conaffinity2`` or ``contype2 & conaffinity1``): the robot's geoms have
``conaffinity 0`` (no robot-robot pairs), the scene's ``contype 0`` (no scene-scene pairs);
the workpiece answers to :data:`PART_BIT`, everything else to :data:`SCENE_BIT`, so that
clearing the pad's :data:`PART_BIT` lets the pad's contact layer (geom ``tool|pad``) touch the workpiece during a contact pass.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from cadless.errors import InputError
from cadless.geometry import matrix_to_rotvec, rotvec_to_matrix
from cadless.robot.cellmodel import UR5E_CAPSULES, contact_layer_m
from cadless.robot.mount import CAMERA_HALF_SIZE_M
from cadless.robot.execution.heightfield import HeightField
from cadless.robot.frames import HOME_JOINTS_RAD
from cadless.robot.kinematics import UR5E, DHRobot

if TYPE_CHECKING:
    from cadless.robot.execution.scene import ExecutionScene

#: UR5e link masses (kg), Universal Robots' published dynamics parameters.
UR5E_LINK_MASSES_KG = (3.761, 8.058, 2.846, 1.37, 1.3, 0.365)
#: Collision bit of the workpiece, and of the rest of the scene (table, other objects, boxes).
PART_BIT, SCENE_BIT = 4, 2
#: Robot geoms touch both.
ROBOT_BITS = PART_BIT | SCENE_BIT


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
    home_joints_rad : (6,) float, radians, or None
        The safe home the program starts and ends at (``movej``, as the generated
        URScript); the first waypoint is reached at its solution nearest the home. None:
        start at the first waypoint (solution nearest ``joints_near_rad``), no home moves.
    joints_near_rad : (6,) float, radians
        Preferred first configuration without a home.
    joint_speed_rad_s, joint_accel_rad_s2 : float
        Speed and acceleration of the ``movej`` moves (the program's, ``URScriptConfig``).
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
    home_joints_rad: tuple[float, ...] | None = HOME_JOINTS_RAD
    joints_near_rad: tuple[float, ...] = ELBOW_UP_WRIST_DOWN_RAD
    joint_speed_rad_s: float = 0.5
    joint_accel_rad_s2: float = 0.8

    def check(self) -> MujocoConfig:
        """Return self or raise :class:`InputError` for a non-positive setting."""
        for name in ("timestep_s", "control_period_s", "tool_stiffness_n_m", "tool_mass_kg", "tip_radius_m",
                     "force_gain_m_s_n", "max_compliant_speed_m_s", "approach_speed_m_s", "joint_kp",
                     "joint_speed_rad_s", "joint_accel_rad_s2"):
            if not getattr(self, name) > 0:
                raise InputError(f"MujocoConfig.{name}: expected > 0, got {getattr(self, name)}")
        if self.control_period_s < self.timestep_s:
            raise InputError("MujocoConfig: control_period_s must be >= timestep_s")
        return self


def quat(rot: np.ndarray) -> str:
    """MuJoCo quaternion (w x y z) of a 3x3 rotation."""
    rv = matrix_to_rotvec(rot)
    angle = float(np.linalg.norm(rv))
    if angle < 1e-12:
        return "1 0 0 0"
    axis = rv / angle
    w, s = math.cos(angle / 2), math.sin(angle / 2)
    return " ".join(f"{x:.12g}" for x in (w, *(axis * s)))


def vec(v: Any) -> str:
    """Numbers as an MJCF attribute value."""
    return " ".join(f"{float(x):.12g}" for x in v)


def _rx(alpha: float) -> np.ndarray:
    ca, sa = math.cos(alpha), math.sin(alpha)
    return np.array([[1, 0, 0], [0, ca, -sa], [0, sa, ca]])


def arm_chain(robot: DHRobot, link_lines: Callable[[int, str], list[str]],
              flange_lines: Callable[[str], list[str]]) -> list[str]:
    """The six link bodies and the flange body, nested, as MJCF lines.

    ``link_lines(i, indent)`` gives the content of link ``i + 1`` (its joint ``j{i+1}``
    and geoms), ``flange_lines(indent)`` the content of the flange body (DH frame 6).
    """
    lines: list[str] = []
    indent = "    "
    pos, rot = np.zeros(3), np.eye(3)
    for i in range(6):
        lines.append(f'{indent}<body name="link{i + 1}" pos="{vec(pos)}" quat="{quat(rot)}" gravcomp="1">')
        lines += link_lines(i, indent + "  ")
        pos, rot = np.array([robot.a_m[i], 0.0, robot.d_m[i]]), _rx(robot.alpha_rad[i])
        indent += "  "
    lines.append(f'{indent}<body name="flange" pos="{vec(pos)}" quat="{quat(rot)}" gravcomp="1">')
    lines += flange_lines(indent + "  ")
    lines.append(f'{indent}</body>')
    for _ in range(6):
        indent = indent[:-2]
        lines.append(f"{indent}</body>")
    return lines


def build_mjcf(tcp2flange: np.ndarray, heightfield: HeightField, cfg: MujocoConfig = MujocoConfig(),
               robot: DHRobot = UR5E) -> str:
    """The MJCF physics model of the cell: arm from the DH table, compliant tool, F/T sensor, workpiece.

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

    def link(i: int, ind: str) -> list[str]:
        out = [f'{ind}<inertial pos="0 0 0" mass="{UR5E_LINK_MASSES_KG[i]}" diaginertia="0.02 0.02 0.02"/>',
               f'{ind}<joint name="j{i + 1}" axis="0 0 1" damping="5" armature="0.5"/>']
        # Visual link: from this joint to the next one (no collisions: only the tip touches).
        a, d = robot.a_m[i], robot.d_m[i]
        if abs(a) + abs(d) > 1e-9:
            out.append(f'{ind}<geom type="capsule" fromto="0 0 0 {a:.6g} 0 {d:.6g}" size="{0.05 if i < 3 else 0.04}" '
                       'contype="0" conaffinity="0" mass="0"/>')
        return out

    lines += arm_chain(robot, link, lambda ind: _compliant_tool(ind, tcp2flange, cfg, solref))
    lines += ['  </worldbody>', '  <actuator>']
    lines += [f'    <position name="a{i + 1}" joint="j{i + 1}" kp="{cfg.joint_kp}" kv="{cfg.joint_kv}"/>'
              for i in range(6)]
    lines += ['  </actuator>', '  <sensor><force name="ft_force" site="ft"/></sensor>', '</mujoco>']
    return "\n".join(lines)


def _compliant_tool(indent: str, tcp2flange: np.ndarray, cfg: MujocoConfig, solref: str) -> list[str]:
    """The flange's content in the physics model: F/T site, shaft, the tip on its spring."""
    k = cfg.tool_stiffness_n_m
    c = 2 * cfg.tool_damping_ratio * math.sqrt(k * (cfg.tool_mass_kg + cfg.tool_armature_kg))
    t_rot, t_pos = tcp2flange[:3, :3], tcp2flange[:3, 3]
    return [
        f'{indent}<inertial pos="0 0 0" mass="0.001" diaginertia="1e-6 1e-6 1e-6"/>',
        f'{indent}<site name="ft" pos="0 0 0" quat="{quat(t_rot)}"/>',
        (f'{indent}<geom name="tool_shaft" type="capsule" fromto="0 0 0 {vec(t_pos * 0.9)}" size="0.008" '
         'contype="0" conaffinity="0" mass="0.15"/>') if np.linalg.norm(t_pos) > 0.002 else
        f'{indent}<geom name="tool_shaft" type="sphere" size="0.01" contype="0" conaffinity="0" mass="0.15"/>',
        f'{indent}<body name="tip" pos="{vec(t_pos)}" quat="{quat(t_rot)}">',
        f'{indent}  <joint name="tool_spring" type="slide" axis="0 0 1" stiffness="{k}" damping="{c:.6g}" '
        f'armature="{cfg.tool_armature_kg}" range="{-cfg.tool_travel_m} 0.002" limited="true"/>',
        f'{indent}  <geom name="tip" type="sphere" pos="0 0 {-cfg.tip_radius_m}" size="{cfg.tip_radius_m}" '
        f'mass="{cfg.tool_mass_kg}" friction="{cfg.friction} 0.005 0.0001" solref="{solref}" '
        'contype="1" conaffinity="1" condim="3"/>',
        f'{indent}  <site name="tcp" pos="0 0 0"/>',
        f'{indent}</body>',
    ]


# ------------------------------------------------------------------------------ collision model

def _robot_geom(name: str, body: str, shape: str) -> str:
    """One robot geom of the collision model; ``body`` (a :data:`cellmodel.BODIES` name) is in its name."""
    return f'<geom name="{body}|{name}" {shape} contype="{ROBOT_BITS}" conaffinity="0"/>'


def _links_of_collision_model(robot: DHRobot) -> Callable[[int, str], list[str]]:
    def link(i: int, ind: str) -> list[str]:
        out = [f'{ind}<inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>',
               f'{ind}<joint name="j{i + 1}" axis="0 0 1"/>']
        caps = [c for c in UR5E_CAPSULES if c[0] == i + 1]
        if caps:   # DH frame i + 1 is fixed in link i + 1 at the next link's placement
            out.append(f'{ind}<body name="dh{i + 1}" pos="{vec([robot.a_m[i], 0.0, robot.d_m[i]])}" '
                       f'quat="{quat(_rx(robot.alpha_rad[i]))}">')
            for n, (_, body, p0, p1, r) in enumerate(caps):
                out.append(f'{ind}  ' + _robot_geom(f"{i + 1}.{n}", body,
                                                    f'type="capsule" fromto="{vec(p0)} {vec(p1)}" size="{r}"'))
            out.append(f'{ind}</body>')
        return out
    return link


#: Sides of the tool's prism (a cylinder as a convex mesh; see :func:`tool_prism`).
TOOL_PRISM_SIDES = 24


def tool_prism(radius_m: float, length_m: float, sides: int = TOOL_PRISM_SIDES, start_m: float = 0.0) -> np.ndarray:
    """(2 * sides, 3) vertices (TCP frame, metres) of a prism around the tool cylinder:
    the polygon circumscribes the circle (no point of the cylinder lies outside it; the
    prism sticks out by at most ``radius (1 / cos(pi / sides) - 1)``, 0.17 mm at 20 mm),
    from ``z = -start`` (0: the TCP) back to ``z = -length``.

    A mesh, not MuJoCo's cylinder: its plane contact reported 25 mm for a pad 10 mm into
    the table when the tool axis is exactly normal to it (MuJoCo 4.0.1).
    """
    ang = (np.arange(sides) + 0.5) * 2 * math.pi / sides
    r = radius_m / math.cos(math.pi / sides)
    ring = np.column_stack([r * np.cos(ang), r * np.sin(ang)])
    return np.vstack([np.column_stack([ring, np.full(sides, -start_m)]),
                      np.column_stack([ring, np.full(sides, -length_m)])])


def _tool_and_camera(indent: str, tcp2flange: np.ndarray, scene: ExecutionScene) -> list[str]:
    """The flange's content in the collision model: tool prism behind the TCP, shaft, camera box."""
    tool = scene.tool
    t_rot, t_pos = tcp2flange[:3, :3], tcp2flange[:3, 3]
    place = f'pos="{vec(t_pos)}" quat="{quat(t_rot)}"'
    out = [f'{indent}<inertial pos="0 0 0" mass="0.1" diaginertia="1e-4 1e-4 1e-4"/>',
           indent + _robot_geom("pad", "tool", f'type="mesh" mesh="tool_pad" {place}'),
           indent + _robot_geom("cylinder", "tool", f'type="mesh" mesh="tool" {place}')]
    back = t_pos - tool.length_m * t_rot[:, 2]
    if np.linalg.norm(back) > tool.shaft_radius_m:
        out.append(indent + _robot_geom("shaft", "tool_shaft",
                                        f'type="capsule" fromto="0 0 0 {vec(back)}" size="{tool.shaft_radius_m}"'))
    if scene.cam2flange is not None:
        cam = scene.cam2flange
        centre = cam[:3, 3] - CAMERA_HALF_SIZE_M[2] * cam[:3, 2]   # the front glass at the optical centre
        out.append(indent + _robot_geom("housing", "camera", f'type="box" pos="{vec(centre)}" '
                                        f'quat="{quat(cam[:3, :3])}" size="{vec(CAMERA_HALF_SIZE_M)}"'))
    return out


def _scene_geoms(scene: ExecutionScene) -> tuple[list[str], list[str]]:
    """(asset lines, worldbody lines) of the scene: height maps, table plane, keep-out boxes."""
    assets, geoms = [], []
    for name, grid, bit in (("workpiece", scene.part, PART_BIT), ("scene", scene.other, SCENE_BIT)):
        if grid is None:
            continue
        rows, cols = grid.heights.shape
        rx, ry = (cols - 1) * grid.cell_m / 2, (rows - 1) * grid.cell_m / 2
        centre = grid.origin_m + [rx, ry]
        assets.append(f'<hfield name="{name}" nrow="{rows}" ncol="{cols}" '
                      f'size="{rx:.9g} {ry:.9g} {grid.elevation_m:.9g} 0.01"/>')
        geoms.append(f'<geom name="{name}" type="hfield" hfield="{name}" pos="{centre[0]:.9g} {centre[1]:.9g} '
                     f'{grid.floor_m:.9g}" contype="0" conaffinity="{bit}"/>')
    if scene.table_plane is not None:
        n, d = scene.table_plane[:3], float(scene.table_plane[3])
        z = np.array([0.0, 0.0, 1.0])
        axis = np.cross(z, n)
        angle = math.atan2(float(np.linalg.norm(axis)), float(z @ n))
        rv = axis / max(float(np.linalg.norm(axis)), 1e-12) * angle
        geoms.append(f'<geom name="table" type="plane" size="0 0 0.01" pos="{vec(-d * n)}" '
                     f'quat="{quat(rotvec_to_matrix(rv))}" contype="0" conaffinity="{SCENE_BIT}"/>')
    for k, (lo, hi) in enumerate(scene.keepout_boxes_m):
        geoms.append(f'<geom name="keep-out box {k}" type="box" pos="{vec((lo + hi) / 2)}" '
                     f'size="{vec(np.maximum((hi - lo) / 2, 1e-4))}" contype="0" conaffinity="{SCENE_BIT}"/>')
    return assets, geoms


def collision_mjcf(scene: ExecutionScene, tcp2flange: np.ndarray, robot: DHRobot = UR5E) -> str:
    """The MJCF collision model: the arm's capsules (:data:`cadless.robot.cellmodel.UR5E_CAPSULES`),
    the tool cylinder and shaft, the camera box, and the scene (see the module docstring).

    Robot geoms are named ``"<body>|<part>"`` with ``<body>`` one of
    :data:`cadless.robot.cellmodel.BODIES`; scene geoms ``workpiece``, ``scene``, ``table``,
    ``keep-out box <k>``. Heights are loaded by :func:`load_scene_heights`.
    """
    assets, geoms = _scene_geoms(scene)
    # The pad's contact layer (it may touch the workpiece in a contact pass) and the tool's body.
    r, length = scene.tool.radius_m, scene.tool.length_m
    pad = contact_layer_m(scene.tool, scene.part.cell_m if scene.part is not None else 0.0)
    assets.append(f'<mesh name="tool_pad" vertex="{vec(tool_prism(r, pad).ravel())}"/>')
    assets.append(f'<mesh name="tool" vertex="{vec(tool_prism(r, length, start_m=pad).ravel())}"/>')
    lines = ['<mujoco model="cadless_ur5e_collision">', '  <compiler angle="radian"/>',
             '  <option><flag gravity="disable"/></option>']
    lines += ['  <asset>'] + [f'    {a}' for a in assets] + ['  </asset>']
    lines += ['  <worldbody>'] + [f'    {g}' for g in geoms]
    lines += arm_chain(robot, _links_of_collision_model(robot), lambda ind: _tool_and_camera(ind, tcp2flange, scene))
    lines += ['  </worldbody>', '</mujoco>']
    return "\n".join(lines)
