"""Plain types of tool paths and trajectories.

A :class:`ToolPath` is one continuous pass (one ``segment`` of ``trajectory.json``): arrays of
waypoints in the base frame, each with its speed and contact force. A :class:`Trajectory`
is the ordered list of passes plus the tool's ``tcp2flange``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

#: Waypoint kinds: on the surface under force control, the pose above the first contact
#: point (reached in free motion), and the pose above the last one (left in free motion).
CONTACT, APPROACH, RETRACT = 0, 1, 2
KIND_NAMES = {CONTACT: "contact", APPROACH: "approach", RETRACT: "retract"}


@dataclass(frozen=True, eq=False)
class ToolPath:
    """One continuous pass over the surface.

    Attributes
    ----------
    positions_m : (N, 3) float64, metres, base frame
        TCP targets. Contact waypoints lie on the reconstructed surface.
    normals : (N, 3) float64, unit, base frame
        Outward surface normal at each waypoint (smoothed); the tool z axis is ``-normal``.
    speed_m_s : (N,) float64, m/s
        Speed of the motion that ends at each waypoint.
    force_n : (N,) float64, newtons
        Contact force to hold along tool z; 0 for approach and retract waypoints.
    kind : (N,) int8
        :data:`CONTACT`, :data:`APPROACH` or :data:`RETRACT`.
    rotations : (N, 3, 3) float64 or None
        ``tcp2base`` rotation of each waypoint (columns: tool x, y, z in the base frame);
        None until the orientation modifier has run.
    label : str
        Where the pass came from (``"center"``, ``"edges[2]"``), for messages.
    """

    positions_m: np.ndarray
    normals: np.ndarray
    speed_m_s: np.ndarray
    force_n: np.ndarray
    kind: np.ndarray
    rotations: np.ndarray | None = None
    label: str = ""

    def __len__(self) -> int:
        return len(self.positions_m)

    @classmethod
    def contact_only(cls, positions_m: np.ndarray, normals: np.ndarray, label: str = "") -> ToolPath:
        """A pass of contact waypoints with speed and force still zero (set by a modifier)."""
        p = np.asarray(positions_m, dtype=np.float64).reshape(-1, 3)
        n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
        n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        z = np.zeros(len(p))
        return cls(p, n, z, z.copy(), np.full(len(p), CONTACT, np.int8), None, label)

    def with_(self, **changes: Any) -> ToolPath:
        """A copy with some fields replaced (``dataclasses.replace``)."""
        return replace(self, **changes)

    def subset(self, index: np.ndarray) -> ToolPath:
        """The waypoints selected by an index or mask, in that order."""
        rot = None if self.rotations is None else self.rotations[index]
        return ToolPath(self.positions_m[index], self.normals[index], self.speed_m_s[index],
                        self.force_n[index], self.kind[index], rot, self.label)

    @property
    def contact(self) -> np.ndarray:
        """(N,) bool: which waypoints are contact waypoints."""
        return self.kind == CONTACT

    @property
    def tool_z(self) -> np.ndarray:
        """(N, 3) tool z axes in the base frame (into the surface)."""
        return self.rotations[:, :, 2] if self.rotations is not None else -self.normals

    def length_m(self) -> float:
        """Length of the contact part of the pass, metres."""
        p = self.positions_m[self.contact]
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


@dataclass(frozen=True, eq=False)
class Trajectory:
    """The planned program: passes in execution order, in the base frame.

    Attributes
    ----------
    segments : tuple of ToolPath
        Segment ``i`` of ``trajectory.json`` is ``segments[i]``.
    tcp2flange : (4, 4) float64
        Tool centre point in the flange frame (UR ``set_tcp``).
    payload_kg : float
        Tool mass, kilograms (UR ``set_payload``).
    cog_m : (3,) float64, metres, flange frame
        Tool centre of gravity.
    """

    segments: tuple[ToolPath, ...]
    tcp2flange: np.ndarray
    payload_kg: float = 0.0
    cog_m: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __len__(self) -> int:
        return sum(len(s) for s in self.segments)

    def stacked(self) -> dict[str, np.ndarray]:
        """All waypoints as flat arrays: positions_m, rotations, speed_m_s, force_n, kind, segment."""
        segs = [s for s in self.segments if len(s)]
        if not segs:
            return {"positions_m": np.zeros((0, 3)), "rotations": np.zeros((0, 3, 3)), "speed_m_s": np.zeros(0),
                    "force_n": np.zeros(0), "kind": np.zeros(0, np.int8), "segment": np.zeros(0, int)}
        return {
            "positions_m": np.vstack([s.positions_m for s in segs]),
            "rotations": np.concatenate([s.rotations for s in segs]),
            "speed_m_s": np.concatenate([s.speed_m_s for s in segs]),
            "force_n": np.concatenate([s.force_n for s in segs]),
            "kind": np.concatenate([s.kind for s in segs]),
            "segment": np.concatenate([np.full(len(s), i) for i, s in enumerate(self.segments) if len(s)]),
        }
