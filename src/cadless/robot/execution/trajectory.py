"""The trajectory as execution backends see it: ``trajectory.json`` (contracts section 2).

:func:`read_trajectory` / :func:`write_trajectory` read and write the fixed format;
:class:`Trajectory` holds it as arrays (SI units, base frame). :func:`zigzag_trajectory`
builds a synthetic zigzag for tests and benchmarks (a planner's output is the real input).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cadless.errors import InputError
from cadless.jsonio import read_json
from cadless.geometry import check_transform, make_transform, matrix_to_rotvec, rotvec_to_matrix

TRAJECTORY_FORMAT = "cadless-trajectory"
TRAJECTORY_VERSION = 1


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Waypoints of a force-controlled tool path, base frame.

    Attributes
    ----------
    positions_m : (N, 3) float64, metres, base frame
        TCP targets on the (reconstructed) surface.
    rotvecs_rad : (N, 3) float64, radians
        TCP orientation as rotation vectors; tool z points into the surface.
    speeds_m_s : (N,) float64, metres per second
    forces_n : (N,) float64, newtons
        Contact force to hold along tool z; 0 for approach/retract moves.
    segments : (N,) int64
        Continuous pass of each waypoint.
    tcp2flange : (4, 4) float64
        Tool centre point in the flange frame.
    """

    positions_m: np.ndarray
    rotvecs_rad: np.ndarray
    speeds_m_s: np.ndarray
    forces_n: np.ndarray
    segments: np.ndarray
    tcp2flange: np.ndarray

    def __post_init__(self) -> None:
        p = np.asarray(self.positions_m, dtype=np.float64)
        n = len(p)
        if p.ndim != 2 or p.shape[1] != 3 or n == 0:
            raise InputError(f"trajectory: expected (N, 3) positions with N > 0, got shape {p.shape}")
        r = np.asarray(self.rotvecs_rad, dtype=np.float64).reshape(n, 3)
        s = np.asarray(self.speeds_m_s, dtype=np.float64).reshape(n)
        f = np.asarray(self.forces_n, dtype=np.float64).reshape(n)
        g = np.asarray(self.segments).reshape(n).astype(np.int64)
        for name, arr in (("position_m", p), ("rotvec_rad", r), ("speed_m_s", s), ("force_n", f)):
            if not np.all(np.isfinite(arr)):
                raise InputError(f"trajectory: non-finite {name}")
        if np.any(s <= 0):
            raise InputError(f"trajectory: speed_m_s must be > 0, waypoint {int(np.argmax(s <= 0))} has {s.min()}")
        if np.any(f < 0):
            raise InputError(f"trajectory: force_n must be >= 0, waypoint {int(np.argmax(f < 0))} has {f.min()}")
        for name, arr in (("positions_m", p), ("rotvecs_rad", r), ("speeds_m_s", s), ("forces_n", f),
                          ("segments", g)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "tcp2flange", check_transform(self.tcp2flange, "trajectory tcp2flange"))

    def __len__(self) -> int:
        return len(self.positions_m)

    @property
    def rotations(self) -> np.ndarray:
        """(N, 3, 3) float64: tcp2base rotations."""
        return np.stack([rotvec_to_matrix(r) for r in self.rotvecs_rad])

    @property
    def tool_z_base(self) -> np.ndarray:
        """(N, 3) float64 unit vectors: tool z (into the surface) in the base frame."""
        return self.rotations[:, :, 2]

    @property
    def contact(self) -> np.ndarray:
        """(N,) bool: waypoints with a contact force (``force_n > 0``)."""
        return self.forces_n > 0

    def with_force(self, force_n: float) -> Trajectory:
        """The same path with every contact waypoint's force set to ``force_n`` newtons."""
        if not force_n > 0:
            raise InputError(f"with_force: expected a positive force in newtons, got {force_n}")
        f = np.where(self.contact, float(force_n), 0.0)
        return Trajectory(self.positions_m, self.rotvecs_rad, self.speeds_m_s, f, self.segments, self.tcp2flange)


def trajectory_from_dict(doc: Any, where: str = "trajectory.json") -> Trajectory:
    """Build a :class:`Trajectory` from the parsed JSON of contracts section 2.

    Raises
    ------
    InputError
        If the format, version, frame or a waypoint field is wrong; the message names the
        waypoint and the field.
    """
    if not isinstance(doc, dict):
        raise InputError(f"{where}: expected a JSON object")
    if doc.get("format") != TRAJECTORY_FORMAT:
        raise InputError(f"{where} format: expected {TRAJECTORY_FORMAT!r}, got {doc.get('format')!r}")
    if doc.get("version") != TRAJECTORY_VERSION:
        raise InputError(f"{where} version: unsupported {doc.get('version')!r} (expected {TRAJECTORY_VERSION})")
    if doc.get("frame", "base") != "base":
        raise InputError(f"{where} frame: expected 'base', got {doc.get('frame')!r}")
    wps = doc.get("waypoints")
    if not isinstance(wps, list) or not wps:
        raise InputError(f"{where} waypoints: expected a non-empty list")
    cols: dict[str, list[Any]] = {k: [] for k in ("position_m", "rotvec_rad", "speed_m_s", "force_n", "segment")}
    for i, wp in enumerate(wps):
        if not isinstance(wp, dict):
            raise InputError(f"{where} waypoints[{i}]: expected an object")
        for k in cols:
            if k not in wp:
                raise InputError(f"{where} waypoints[{i}]: missing {k}")
            cols[k].append(wp[k])
    try:
        p = np.asarray(cols["position_m"], dtype=np.float64)
        r = np.asarray(cols["rotvec_rad"], dtype=np.float64)
        s = np.asarray(cols["speed_m_s"], dtype=np.float64)
        f = np.asarray(cols["force_n"], dtype=np.float64)
        g = np.asarray(cols["segment"], dtype=np.int64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{where} waypoints: expected numbers ({exc})") from None
    if p.shape != (len(wps), 3) or r.shape != (len(wps), 3):
        raise InputError(f"{where} waypoints: position_m and rotvec_rad must have 3 numbers each")
    try:
        return Trajectory(p, r, s, f, g, doc.get("tcp2flange", np.eye(4).tolist()))
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None


def read_trajectory(path: str | os.PathLike) -> Trajectory:
    """Read ``trajectory.json`` (contracts section 2).

    Raises
    ------
    InputError
        If the file is missing, not JSON, or breaks the format.
    """
    p = Path(path)
    return trajectory_from_dict(read_json(p, "trajectory file not found"), str(p))


def trajectory_to_dict(traj: Trajectory) -> dict[str, Any]:
    """The JSON document of contracts section 2."""
    return {
        "format": TRAJECTORY_FORMAT, "version": TRAJECTORY_VERSION, "frame": "base",
        "tcp2flange": traj.tcp2flange.tolist(),
        "waypoints": [{"position_m": p.tolist(), "rotvec_rad": r.tolist(), "speed_m_s": float(s),
                       "force_n": float(f), "segment": int(g)}
                      for p, r, s, f, g in zip(traj.positions_m, traj.rotvecs_rad, traj.speeds_m_s,
                                               traj.forces_n, traj.segments)],
    }


def write_trajectory(path: str | os.PathLike, traj: Trajectory) -> None:
    """Write ``trajectory.json``."""
    Path(path).write_text(json.dumps(trajectory_to_dict(traj), indent=1))


#: A straight 150 mm tool along the flange z axis (a 3D-printed probe like the papers').
DEFAULT_TCP2FLANGE = make_transform(None, (0.0, 0.0, 0.150))


def zigzag_trajectory(center_m: Any, size_m: tuple[float, float] = (0.060, 0.040), stepover_m: float = 0.005,
                      spacing_m: float = 0.002, speed_m_s: float = 0.020, force_n: float = 10.0,
                      height_noise_m: float = 0.0, approach_m: float = 0.010,
                      tcp2flange: np.ndarray = DEFAULT_TCP2FLANGE,
                      rng: np.random.Generator | int | None = None) -> Trajectory:
    """A synthetic zigzag on a horizontal plane, tool z pointing down (for tests and benchmarks).

    Parameters
    ----------
    center_m : (3,) float, metres, base frame
        Centre of the zigzag; its z is the surface height.
    size_m : (2,) float, metres
        Extent along base x (the passes) and base y (the stepover).
    stepover_m, spacing_m : float, metres
        Distance between passes, and between waypoints along a pass.
    speed_m_s, force_n : float
    height_noise_m : float, metres
        Standard deviation of Gaussian noise added to each contact waypoint's z, as a
        reconstruction error.
    approach_m : float, metres
        Height of the approach and retract waypoints above the first and last contact.
    tcp2flange : (4, 4) float64
    rng : numpy.random.Generator, int or None

    Returns
    -------
    Trajectory
        Approach waypoint (force 0), the contact zigzag, retract waypoint (force 0).
    """
    gen = np.random.default_rng(rng)
    c = np.asarray(center_m, dtype=np.float64)
    nx = max(2, int(round(size_m[0] / spacing_m)) + 1)
    ny = max(1, int(round(size_m[1] / stepover_m)) + 1)
    xs = np.linspace(-size_m[0] / 2, size_m[0] / 2, nx)
    pts = []
    for j in range(ny):
        y = -size_m[1] / 2 + j * stepover_m
        row = xs if j % 2 == 0 else xs[::-1]
        pts.extend([(x, y) for x in row])
    xy = np.asarray(pts) + c[:2]
    z = c[2] + gen.normal(0.0, height_noise_m, len(xy)) if height_noise_m > 0 else np.full(len(xy), c[2])
    contact = np.column_stack([xy, z])
    p = np.vstack([contact[0] + [0, 0, approach_m], contact, contact[-1] + [0, 0, approach_m]])
    rot = np.diag([1.0, -1.0, -1.0])  # tool z = -base z (down), tool x = base x
    r = np.tile(matrix_to_rotvec(rot), (len(p), 1))
    f = np.r_[0.0, np.full(len(contact), force_n), 0.0]
    s = np.r_[min(speed_m_s, 0.010), np.full(len(contact), speed_m_s), min(speed_m_s, 0.010)]
    return Trajectory(p, r, s, f, np.zeros(len(p), dtype=np.int64), tcp2flange)
