"""The planner's working type: one pass being planned.

A :class:`ToolPath` is one continuous pass (one ``segment`` of ``trajectory.json``): arrays of
waypoints in the base frame with their outward surface normals, speeds and contact forces.
Planners make them, modifiers map them to new ones; :func:`cadless.toolpath.plan.plan_trajectory`
stacks the finished passes into the one program type, :class:`cadless.trajectory.Trajectory`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import numpy as np

from cadless.trajectory import APPROACH, CONTACT, KIND_NAMES, RETRACT

__all__ = ["APPROACH", "CONTACT", "KIND_NAMES", "RETRACT", "Chart", "ToolPath", "reference_x"]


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
    tags : tuple of str
        What modifiers have added (``"leads"``: :class:`~cadless.toolpath.modifiers.LeadArcs`).
    """

    positions_m: np.ndarray
    normals: np.ndarray
    speed_m_s: np.ndarray
    force_n: np.ndarray
    kind: np.ndarray
    rotations: np.ndarray | None = None
    label: str = ""
    tags: tuple[str, ...] = ()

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

    def with_(self, **changes: np.ndarray | str | tuple[str, ...] | None) -> ToolPath:
        """A copy with some fields replaced (``dataclasses.replace``)."""
        return replace(self, **changes)

    def subset(self, index: np.ndarray) -> ToolPath:
        """The waypoints selected by an index or mask, in that order."""
        rot = None if self.rotations is None else self.rotations[index]
        return ToolPath(self.positions_m[index], self.normals[index], self.speed_m_s[index],
                        self.force_n[index], self.kind[index], rot, self.label, self.tags)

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


def reference_x(mean_tool_z: np.ndarray) -> np.ndarray:
    """A tool-x reference for a pass: base +x, or base -z when tool z is nearly along x.

    With the tool pointing down this gives ``rotvec [pi, 0, 0]`` (tool x = base x, tool y = -base y)
    for a side face facing +-x the tool x points down.
    """
    z = np.asarray(mean_tool_z, dtype=np.float64)
    z = z / np.linalg.norm(z)
    return np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.8 else np.array([0.0, 0.0, -1.0])


@dataclass(frozen=True, eq=False)
class Chart:
    """A 2D chart of a region: ``p = origin + u e_u + v e_v + w normal``."""

    origin: np.ndarray
    e_u: np.ndarray
    e_v: np.ndarray
    normal: np.ndarray

    def to_uvw(self, p: np.ndarray) -> np.ndarray:
        d = p - self.origin
        return np.stack([d @ self.e_u, d @ self.e_v, d @ self.normal], axis=1)

    def to_xyz(self, uvw: np.ndarray) -> np.ndarray:
        return self.origin + uvw[:, :1] * self.e_u + uvw[:, 1:2] * self.e_v + uvw[:, 2:3] * self.normal
