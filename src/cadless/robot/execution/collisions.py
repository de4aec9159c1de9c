"""Every contact of the simulated robot with the scene, as the execution runs.

:class:`CollisionMonitor` holds the collision model of :func:`.mjcf.collision_mjcf` (the
arm's capsules, the tool cylinder, its shaft and the camera against the reconstructed
scene of :mod:`.scene`) and, as the physics runs, sets its joints to the simulated ones
and calls MuJoCo's ``mj_collision``. It checks whenever any point of the robot may have
moved ``step_m`` since the last check (the largest joint change times ``lever_m``, the
arm's reach), and at every change of phase, so that an obstacle thinner than
``step_m`` is not stepped over. Only penetrations count (MuJoCo contact distance < 0;
margins are 0).

What is allowed: during a contact phase (from leaving the last approach waypoint down to
the surface, through the pass, to the first retract waypoint) the pad's contact layer (the
first :func:`cadless.robot.cellmodel.contact_layer_m` of the tool cylinder) may touch the
workpiece; the rest of the tool may not. Everything else is a collision: a link, the shaft or the camera against
anything, the tool against the table or the rest of the scene, and the tool against the
workpiece during free motion (approach, travel, retract, home). The physics model's
tip touching the true workpiece during free motion is reported too (``tool tip`` against
``true workpiece``).

Consecutive checks that find the same pair (body, object) make one :class:`Collision`
(start and end time, the deepest penetration and where).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import time

import numpy as np

from cadless.robot.execution.mjcf import ROBOT_BITS, SCENE_BIT, collision_mjcf
from cadless.robot.execution.scene import ExecutionScene
from cadless.robot.kinematics import UR5E, DHRobot

FREE, CONTACT_PHASE = "free", "contact"


@dataclass(frozen=True)
class Where:
    """What the program was doing: the waypoint being approached, its segment, the move."""

    waypoint: int
    segment: int
    label: str
    move: str
    phase: str


@dataclass(frozen=True)
class Collision:
    """One collision: a pair (body, object) in contact over consecutive checks.

    Attributes
    ----------
    body : str
        Robot body (:data:`cadless.robot.cellmodel.BODIES`, or ``tool tip``).
    object : str
        ``workpiece``, ``scene``, ``table``, ``keep-out box <k>`` or ``true workpiece``.
    start_s, end_s : float, seconds of the execution
    depth_m : float, metres
        Deepest penetration found.
    position_m : (3,) tuple of float, metres, base frame
        The contact point at the deepest penetration.
    where : Where
        At the start of the collision.
    """

    body: str
    object: str
    start_s: float
    end_s: float
    depth_m: float
    position_m: tuple[float, float, float]
    where: Where

    def to_json(self) -> dict[str, Any]:
        """The ``metrics.json`` ``execution.collisions`` entry (SI units)."""
        w = self.where
        return {"time_s": round(self.start_s, 4), "end_s": round(self.end_s, 4), "body": self.body,
                "object": self.object, "depth_m": round(self.depth_m, 5),
                "position_m": [round(v, 5) for v in self.position_m], "waypoint": w.waypoint,
                "segment": w.segment, "label": w.label, "move": w.move, "phase": w.phase}



def collision_line(c: dict[str, Any]) -> str:
    """One line for the console and the verdicts, of a :meth:`Collision.to_json` entry."""
    seg = f"segment {c['segment']}" + (f" ({c['label']})" if c.get("label") else "")
    return (f"collision: {c['body']} vs {c['object']} at {c['time_s']:.2f}-{c['end_s']:.2f} s, {seg}, "
            f"{c['move']} (waypoint {c['waypoint']}), depth {c['depth_m'] * 1e3:.1f} mm at "
            f"[{', '.join(f'{v * 1e3:.1f}' for v in c['position_m'])}] mm (base frame)")


class _Events:
    """Open and closed collision events of one source (the collision model, or the physics tip)."""

    def __init__(self) -> None:
        self.open: dict[tuple[str, str], dict[str, Any]] = {}
        self.closed: list[Collision] = []

    def update(self, t: float, found: dict[tuple[str, str], tuple[float, np.ndarray]], where: Where) -> None:
        for key in [k for k in self.open if k not in found]:
            self._close(key)
        for key, (depth, pos) in found.items():
            ev = self.open.setdefault(key, {"start": t, "depth": 0.0, "pos": pos, "where": where})
            ev["end"] = t
            if depth > ev["depth"]:
                ev["depth"], ev["pos"] = depth, pos

    def _close(self, key: tuple[str, str]) -> None:
        ev = self.open.pop(key)
        self.closed.append(Collision(key[0], key[1], ev["start"], ev["end"], float(ev["depth"]),
                                     tuple(float(v) for v in ev["pos"]), ev["where"]))

    def finish(self) -> list[Collision]:
        for key in list(self.open):
            self._close(key)
        return self.closed


class CollisionMonitor:
    """MuJoCo's collision of the robot against the scene along the executed motion.

    Parameters
    ----------
    scene : ExecutionScene
    tcp2flange : (4, 4) float64
    robot : DHRobot
    step_m : float, metres
        Largest motion of any robot point between two checks.
    lever_m : float, metres
        Farthest robot point from a joint axis (UR5e reach plus tool).
    """

    def __init__(self, scene: ExecutionScene, tcp2flange: np.ndarray, robot: DHRobot = UR5E,
                 step_m: float = 0.002, lever_m: float = 1.0) -> None:
        import mujoco  # start-up: MuJoCo only where the execution runs

        self._mj = mujoco
        self.model = mujoco.MjModel.from_xml_string(collision_mjcf(scene, tcp2flange, robot))
        for name, grid in (("workpiece", scene.part), ("scene", scene.other)):
            if grid is not None:
                hid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_HFIELD, name)
                adr = self.model.hfield_adr[hid]
                self.model.hfield_data[adr:adr + grid.heights.size] = grid.normalized()
        self.data = mujoco.MjData(self.model)
        self.scene = scene
        self.step_rad = step_m / lever_m
        self._tool = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "tool|pad")   # may touch the part
        names = [mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_GEOM, g) or "" for g in range(self.model.ngeom)]
        self._robot = np.array(["|" in n for n in names])
        self._label = [n.split("|")[0] for n in names]
        self._last_q: np.ndarray | None = None
        self._last_phase = ""
        self._model_events, self._tip_events = _Events(), _Events()
        self.checks = 0
        self.time_s = 0.0

    def observe(self, t: float, joints_rad: np.ndarray, where: Where) -> None:
        """Check the configuration if the robot moved ``step_m`` or the phase changed since the last check."""
        q = np.asarray(joints_rad, float)
        if (self._last_q is not None and where.phase == self._last_phase
                and np.abs(q - self._last_q).max() < self.step_rad):
            return
        self._last_q, self._last_phase = q.copy(), where.phase
        self._model_events.update(t, self.contacts(q, where.phase == CONTACT_PHASE), where)

    def contacts(self, joints_rad: np.ndarray, tool_may_touch_part: bool
                 ) -> dict[tuple[str, str], tuple[float, np.ndarray]]:
        """The penetrating pairs of one configuration: ``{(body, object): (depth_m, point_m)}``,
        the deepest contact of each pair."""
        t0 = time.perf_counter()
        mj, m, d = self._mj, self.model, self.data
        m.geom_contype[self._tool] = SCENE_BIT if tool_may_touch_part else ROBOT_BITS
        d.qpos[:6] = joints_rad
        mj.mj_kinematics(m, d)
        mj.mj_collision(m, d)
        self.checks += 1
        found: dict[tuple[str, str], tuple[float, np.ndarray]] = {}
        for i in range(d.ncon):
            c = d.contact[i]
            if c.dist >= 0:
                continue
            g1, g2 = int(c.geom1), int(c.geom2)
            robot, other = (g1, g2) if self._robot[g1] else (g2, g1)
            key = (self._label[robot], self._label[other])
            if key not in found or -c.dist > found[key][0]:
                found[key] = (float(-c.dist), np.array(c.pos, dtype=float))
        self.time_s += time.perf_counter() - t0
        return found

    def observe_tip(self, t: float, depth_m: float | None, point_m: np.ndarray, where: Where) -> None:
        """The physics tip against the true workpiece (``depth_m`` None: no contact); a contact
        outside a contact phase is a collision."""
        hit = depth_m is not None and where.phase == FREE
        self._tip_events.update(t, {("tool tip", "true workpiece"): (max(float(depth_m), 0.0), point_m)}
                                if hit else {}, where)

    def finish(self) -> list[Collision]:
        """All collisions, in time order."""
        out = self._model_events.finish() + self._tip_events.finish()
        return sorted(out, key=lambda c: (c.start_s, c.body, c.object))
