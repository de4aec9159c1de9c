"""URScript for a UR e-Series controller: a force-controlled program from a trajectory.

Per segment (pass) the program

1. moves in free motion to the approach pose above the first contact waypoint;
2. zeroes the force/torque sensor there (``zero_ftsensor``: the tool is unloaded);
3. touch-stop: moves along tool z at the approach speed until ``tool_contact`` reports
   contact (at most twice the approach distance; no contact stops the program);
4. enters ``force_mode`` compliant along tool z only, pushing with the job's force, with
   the speed limit on that axis and deviation limits on the others always set (the task
   frame follows the surface normal: it is re-issued when tool z turns by more than
   2 degrees);
5. follows the contact waypoints with ``movep`` at the job's speed, blend radius below
   0.4 times the shorter neighbouring step (so always less than half a segment);
6. ``end_force_mode`` and retracts along tool z.

:func:`trajectory_to_dryrun_urscript` writes the dry run of :mod:`cadless.robot.dryrun`
from the same helpers: the same structure without force mode, touch-stop or sensor zeroing.

``set_tcp`` (``tcp2flange``), ``set_payload``, ``force_mode_set_damping`` and
``force_mode_set_gain_scaling`` are set explicitly at the start (their defaults differ
between controller versions). Poses are ``p[x, y, z, rx, ry, rz]`` in the base frame,
metres and rotation vectors.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cadless import __version__
from cadless.geometry import continuous_rotvecs, matrix_to_rotvec
from cadless.robot.frames import HOME_JOINTS_RAD
from cadless.robot.safety import SafetyLimits
from cadless.trajectory import APPROACH, CONTACT, RETRACT, Trajectory


@dataclass(frozen=True)
class URScriptConfig:
    """Settings of the generated program (SI units).

    Attributes
    ----------
    damping : float
        ``force_mode_set_damping``, 0..1 (0 no damping, 1 full).
    gain_scaling : float
        ``force_mode_set_gain_scaling``, 0..2.
    accel_m_s2 : float
        Tool acceleration of ``movel``/``movep``.
    blend_fraction : float
        Blend radius as a fraction of the shorter neighbouring step (< 0.5).
    max_blend_m : float
        Largest blend radius.
    rotation_deviation_rad : float
        Force-mode deviation limit about the non-compliant rotation axes.
    retask_rad : float
        Re-issue ``force_mode`` with a new task frame when tool z has turned this much.
    home_joints_rad : (6,) float, radians, or None
        The safe home (``movej``) the program starts and ends at, and from which the first
        approach is reached in joint space (the solution nearest to it), as the collision
        check (:mod:`cadless.robot.collision`) measured; None: no home moves.
    joint_speed_rad_s, joint_accel_rad_s2 : float
        Speed and acceleration of the ``movej`` moves.
    """

    damping: float = 0.1
    gain_scaling: float = 1.0
    accel_m_s2: float = 0.5
    blend_fraction: float = 0.4
    max_blend_m: float = 0.002
    rotation_deviation_rad: float = 0.17
    retask_rad: float = math.radians(2.0)
    home_joints_rad: tuple[float, ...] | None = HOME_JOINTS_RAD
    joint_speed_rad_s: float = 0.5
    joint_accel_rad_s2: float = 0.8


def _f(x: float) -> str:
    s = f"{x:.6f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def _pose(p: np.ndarray, r: np.ndarray | None = None, rv: np.ndarray | None = None) -> str:
    rv = matrix_to_rotvec(r) if rv is None else rv
    return "p[" + ", ".join(_f(v) for v in (*p, *rv)) + "]"


def blend_radii(positions_m: np.ndarray, fraction: float, max_m: float) -> np.ndarray:
    """Blend radius per waypoint: ``fraction`` x the shorter neighbouring step, 0 at the ends."""
    n = len(positions_m)
    r = np.zeros(n)
    if n < 3:
        return r
    step = np.linalg.norm(np.diff(positions_m, axis=0), axis=1)
    r[1:-1] = np.minimum(np.minimum(step[:-1], step[1:]) * fraction, max_m)
    return r


def trajectory_to_urscript(traj: Trajectory, limits: SafetyLimits = SafetyLimits(),
                           cfg: URScriptConfig = URScriptConfig(), name: str = "cadless_program") -> str:
    """The URScript program for ``traj`` (see the module docstring).

    Parameters
    ----------
    traj : Trajectory
        Segments of approach, contact and retract waypoints (base frame).
    limits : SafetyLimits
        Deviation limit and compliant-axis speed limit of ``force_mode``.
    cfg : URScriptConfig
    name : str
        Name of the top-level ``def``.

    Returns
    -------
    str
        The program text, ending in a newline.
    """
    t = traj.tcp2flange
    tcp = _pose(t[:3, 3], t[:3, :3])
    out = [f"# cadless {__version__}: force-controlled program, {traj.n_segments} segment(s), "
           f"{len(traj)} waypoints",
           "# frame: UR base; poses p[x, y, z, rx, ry, rz] in metres and rotation vectors (radians)",
           f"# limits: force <= {_f(limits.max_force_n)} N, contact speed <= {_f(limits.max_speed_m_s)} m/s, "
           f"touch-stop <= {_f(limits.max_approach_speed_m_s)} m/s, deviation <= {_f(limits.max_deviation_m)} m",
           f"def {name}():",
           f"  set_tcp({tcp})",
           f"  set_payload({_f(traj.payload_kg)}, [{', '.join(_f(v) for v in traj.cog_m)}])",
           f"  force_mode_set_damping({_f(cfg.damping)})",
           f"  force_mode_set_gain_scaling({_f(cfg.gain_scaling)})",
           ""]
    out += _TOUCH_STOP
    home = None if cfg.home_joints_rad is None else "[" + ", ".join(_f(v) for v in cfg.home_joints_rad) + "]"
    jv = f"a={_f(cfg.joint_accel_rad_s2)}, v={_f(cfg.joint_speed_rad_s)}"
    if home is not None:
        out += ["  # safe home: every move of this program was collision-checked from and back to it",
                f"  movej({home}, {jv})"]
    for si, seg in enumerate(traj.split()):
        out += _segment(si, seg, limits, cfg, home if si == 0 else None)
    if home is not None:   # the home pose, in the configuration nearest to where the program ended
        out.append(f"  movej(get_inverse_kin(get_forward_kin({home}), qnear=get_actual_joint_positions()), {jv})")
    out.append("  textmsg(\"cadless: done\")")
    out.append("end")
    return "\n".join(out) + "\n"


#: The touch-stop helper ``def`` of every program (URScript lines).
_TOUCH_STOP = [
    "  # Touch-stop: move along the unit direction d (base frame) at speed v until the tool",
    "  # touches, at most max_travel metres; then go back to the first contact pose.",
    "  def cadless_touch_stop(d, v, max_travel):",
    "    local xd = [d[0] * v, d[1] * v, d[2] * v, 0, 0, 0]",
    "    local t = 0",
    "    local steps = 0",
    "    while steps == 0:",
    "      if t > max_travel / v:",
    "        stopl(1.0)",
    "        popup(\"cadless: no contact within the touch-stop travel\", title=\"cadless\", error=True, blocking=True)",
    "        halt",
    "      end",
    "      speedl(xd, 0.5, 0.008)",
    "      t = t + 0.008",
    "      steps = tool_contact(xd)",
    "    end",
    "    stopl(3.0)",
    "    movel(get_forward_kin(get_actual_joint_positions_history(steps)), a=0.1, v=v)",
    "  end",
    "",
]


def _segment(si: int, seg: Trajectory, limits: SafetyLimits, cfg: URScriptConfig, home: str | None = None
             ) -> list[str]:
    """The program lines of segment ``si`` (a single-segment trajectory): approach (through
    every approach waypoint: over the scene when the travel was re-routed), zero the sensor,
    touch-stop, force mode along the contact waypoints, retract (through every retract
    waypoint); none without contact. ``home``: the first approach is a ``movej`` to the
    solution nearest to these joints (the program's first move, from home); so is the first
    approach of a segment with an entry configuration (``entry_joints_rad``)."""
    out: list[str] = []
    c = np.flatnonzero(seg.kind == CONTACT)
    if len(c) == 0:
        return []
    a = np.flatnonzero(seg.kind == APPROACH)
    rt = np.flatnonzero(seg.kind == RETRACT)
    p, rot = seg.positions_m, seg.rotations
    rvs = continuous_rotvecs(rot)
    force = float(seg.force_n[c].max())
    first = c[0]
    out.append(f"  # segment {si}: {seg.label or 'pass'}, {len(c)} contact waypoints, {_f(force)} N")
    out.append(f"  textmsg(\"cadless: segment {si}\")")
    jv = f"a={_f(cfg.joint_accel_rad_s2)}, v={_f(cfg.joint_speed_rad_s)}"
    out += _approach_lines(seg, rvs, home, jv, _f(cfg.accel_m_s2),
                           "  # entered in another arm configuration: a joint move (collision-checked as such)")
    dist = float(np.linalg.norm(p[first] - p[a[-1]])) if len(a) else 0.02
    out.append("  sleep(0.2)")
    out.append("  zero_ftsensor()")
    z = rot[first][:, 2]
    v_touch = min(float(seg.speed_m_s[first]), limits.max_approach_speed_m_s)
    out.append(f"  cadless_touch_stop([{', '.join(_f(v) for v in z)}], {_f(v_touch)}, {_f(2 * dist)})")
    lim = (f"[{_f(limits.max_deviation_m)}, {_f(limits.max_deviation_m)}, {_f(limits.max_approach_speed_m_s)}, "
           f"{_f(cfg.rotation_deviation_rad)}, {_f(cfg.rotation_deviation_rad)}, {_f(cfg.rotation_deviation_rad)}]")

    def fm(i: int) -> str:
        return (f"  force_mode({_pose(p[i], rv=rvs[i])}, [0, 0, 1, 0, 0, 0], [0, 0, {_f(seg.force_n[i])}, 0, 0, 0], "
                f"2, {lim})")

    out.append(fm(first))
    task_z = z
    radii = blend_radii(p[c], cfg.blend_fraction, cfg.max_blend_m)
    for k, i in enumerate(c[1:], start=1):
        zi = rot[i][:, 2]
        if math.acos(max(-1.0, min(1.0, float(zi @ task_z)))) > cfg.retask_rad:
            out.append(fm(i))
            task_z = zi
        out.append(f"  movep({_pose(p[i], rv=rvs[i])}, a={_f(cfg.accel_m_s2)}, v={_f(seg.speed_m_s[i])}, "
                   f"r={_f(radii[k])})")
    out.append("  end_force_mode()")
    for k in rt:
        out.append(f"  movel({_pose(p[k], rv=rvs[k])}, a={_f(cfg.accel_m_s2)}, v={_f(seg.speed_m_s[k])})")
    out.append("")
    return out


def _approach_lines(seg: Trajectory, rvs: np.ndarray, home: str | None, jv: str, acc: str,
                    entry_note: str | None = None) -> list[str]:
    """The approach moves of a segment, as program.script and the dry run both make them: the
    first one a ``movej`` to the solution nearest ``home`` (the program's first move) or nearest
    the segment's entry configuration (``entry_joints_rad``, after its via posture), the
    others ``movel`` at their speeds; ``rvs`` the segment's rotation vectors."""
    p = seg.positions_m
    entry = seg.entry_joint(0)
    qnear = "[" + ", ".join(_f(v) for v in entry) + "]" if np.isfinite(entry).all() else home
    out: list[str] = []
    for j, k in enumerate(np.flatnonzero(seg.kind == APPROACH)):
        if j == 0 and qnear is not None:  # from home, or into another arm configuration (robot.configuration)
            if qnear is not home:
                out += ([entry_note] if entry_note else []) + _via_lines(seg, jv)
            out.append(f"  movej(get_inverse_kin({_pose(p[k], rv=rvs[k])}, qnear={qnear}), {jv})")
        else:
            out.append(f"  movel({_pose(p[k], rv=rvs[k])}, a={acc}, v={_f(seg.speed_m_s[k])})")
    return out


def _via_lines(seg: Trajectory, jv: str) -> list[str]:
    """The ``movej`` to the segment's via configuration (``via_joints_rad``) before its entry; none
    without one."""
    via = seg.via_joint(0)
    if not np.isfinite(via).all():
        return []
    return ["  # through a posture clear of the scene first (collision-checked)",
            "  movej([" + ", ".join(_f(v) for v in via) + f"], {jv})"]


def trajectory_to_dryrun_urscript(dry: Trajectory, cfg: URScriptConfig = URScriptConfig(),
                                  joint_speed_factor: float = 0.5,
                                  note: str = "", name: str = "cadless_dryrun") -> str:
    """The dry-run program of ``dry`` (:func:`cadless.robot.dryrun.dryrun_trajectory`): free motion only.

    The same structure as :func:`trajectory_to_urscript` without the process: per segment
    ``movel`` through the approach poses (the first one from home by ``movej``), ``movel``
    to the first contact pose, ``movep`` through the others (blended as in the program),
    ``movel`` through the retract poses; no ``force_mode``, touch-stop or ``zero_ftsensor``.

    Parameters
    ----------
    dry : Trajectory
        The offset waypoints, speeds already reduced (base frame).
    cfg : URScriptConfig
        Accelerations, blends and the safe home of the program.
    joint_speed_factor : float
        The ``movej`` speed is ``cfg.joint_speed_rad_s`` times this.
    note : str
        One line for the header (how the path was offset and slowed).
    name : str
        Name of the top-level ``def``.

    Returns
    -------
    str
        The program text, ending in a newline.
    """
    t = dry.tcp2flange
    out = [f"# cadless {__version__}: DRY RUN, no contact and no force mode, {dry.n_segments} segment(s), "
           f"{len(dry)} waypoints",
           f"# {note or 'the path of program.script offset away from the surface along tool z'}",
           "# frame: UR base; poses p[x, y, z, rx, ry, rz] in metres and rotation vectors (radians)",
           f"def {name}():",
           f"  set_tcp({_pose(t[:3, 3], t[:3, :3])})",
           f"  set_payload({_f(dry.payload_kg)}, [{', '.join(_f(v) for v in dry.cog_m)}])",
           "  textmsg(\"cadless: dry run, the tool stays off the part\")"]
    jv = f"a={_f(cfg.joint_accel_rad_s2)}, v={_f(cfg.joint_speed_rad_s * joint_speed_factor)}"
    home = None if cfg.home_joints_rad is None else "[" + ", ".join(_f(v) for v in cfg.home_joints_rad) + "]"
    if home is not None:
        out += ["  # safe home, as in program.script", f"  movej({home}, {jv})"]
    for si, seg in enumerate(dry.split()):
        out += _dry_segment(si, seg, cfg, jv, home if si == 0 else None)
    if home is not None:
        out.append(f"  movej(get_inverse_kin(get_forward_kin({home}), qnear=get_actual_joint_positions()), {jv})")
    out += ["  textmsg(\"cadless: dry run done\")", "end"]
    return "\n".join(out) + "\n"


def _dry_segment(si: int, seg: Trajectory, cfg: URScriptConfig, jv: str, home: str | None) -> list[str]:
    """The dry-run lines of segment ``si``; ``home``: the first approach by ``movej`` from it; so is
    the first approach of a segment with an entry configuration (``entry_joints_rad``)."""
    c = np.flatnonzero(seg.kind == CONTACT)
    if len(c) == 0:
        return []
    p, v, rvs = seg.positions_m, seg.speed_m_s, continuous_rotvecs(seg.rotations)
    acc = _f(cfg.accel_m_s2)
    out = [f"  # segment {si}: {seg.label or 'pass'}, {len(c)} waypoints off the surface",
           f"  textmsg(\"cadless dry run: segment {si}\")"]
    out += _approach_lines(seg, rvs, home, jv, acc)   # entered as in program.script
    out.append(f"  movel({_pose(p[c[0]], rv=rvs[c[0]])}, a={acc}, v={_f(v[c[0]])})")
    radii = blend_radii(p[c], cfg.blend_fraction, cfg.max_blend_m)
    for k, i in enumerate(c[1:], start=1):
        out.append(f"  movep({_pose(p[i], rv=rvs[i])}, a={acc}, v={_f(v[i])}, r={_f(radii[k])})")
    for k in np.flatnonzero(seg.kind == RETRACT):
        out.append(f"  movel({_pose(p[k], rv=rvs[k])}, a={acc}, v={_f(v[k])})")
    out.append("")
    return out
