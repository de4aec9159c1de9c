"""The planned program as arrays, and ``trajectory.json`` (contracts section 2), read and written.

A :class:`Trajectory` is what planning produces and what the exporters, the safety checks,
the evaluation and the execution backends consume: one row per waypoint (base frame, SI
units) with the waypoint's kind and the continuous pass (``segment``) it belongs to. It is
array-first (as trimesh's geometry): the per-pass view :meth:`Trajectory.split` is for
reading, not for building.

This module is a leaf: it imports no stage, so every stage may use it.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from cadless import __version__
from cadless.errors import InputError
from cadless.geometry import check_transform, continuous_rotvecs, rotvec_to_matrix
from cadless.jsonio import read_json
from cadless.safeio import short

TRAJECTORY_FORMAT = "cadless-trajectory"
TRAJECTORY_VERSION = 1
#: Waypoint kinds: on the surface under force control, the pose above the first contact
#: point (reached in free motion), and the pose above the last one (left in free motion).
CONTACT, APPROACH, RETRACT = 0, 1, 2
KIND_NAMES = {CONTACT: "contact", APPROACH: "approach", RETRACT: "retract"}
#: Most waypoints a trajectory file may hold (a program of a few MB).
MAX_READ_WAYPOINTS = 1_000_000


class Pass(Protocol):
    """What :meth:`Trajectory.from_passes` reads of one pass (a planner's ``ToolPath``)."""

    positions_m: np.ndarray
    rotations: np.ndarray | None
    speed_m_s: np.ndarray
    force_n: np.ndarray
    kind: np.ndarray
    label: str


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Waypoints of a force-controlled program in execution order, base frame.

    Attributes
    ----------
    positions_m : (N, 3) float64, metres, base frame
        TCP targets; contact waypoints lie on the reconstructed surface.
    rotations : (N, 3, 3) float64
        ``tcp2base`` rotation of each waypoint (columns: tool x, y, z in the base frame;
        tool z points into the surface).
    speed_m_s : (N,) float64, m/s
        Speed of the motion that ends at each waypoint.
    force_n : (N,) float64, newtons
        Contact force to hold along tool z; 0 for approach and retract waypoints.
    kind : (N,) int8
        :data:`CONTACT`, :data:`APPROACH` or :data:`RETRACT`.
    segment : (N,) int64
        The continuous pass of each waypoint, ``0 .. len(labels) - 1``, non-decreasing.
    tcp2flange : (4, 4) float64
        Tool centre point in the flange frame (UR ``set_tcp``).
    payload_kg : float
        Tool mass, kilograms (UR ``set_payload``).
    cog_m : (3,) float64, metres, flange frame
        Tool centre of gravity.
    labels : tuple of str
        One per segment: where the pass came from (``"center"``, ``"edges[2]"``).
    clearance_m : (N,) float64, metres, or None
        Clearance of the move that ends at each waypoint (the collision check's).
    entry_joints_rad : (S, 6) float64, radians, or None
        Per segment: the configuration its first waypoint is reached in by a joint move
        (``movej`` to the pose's inverse kinematics nearest to it), NaN where the segment is
        entered by a linear move from the previous one (:mod:`cadless.robot.configuration`).
    via_joints_rad : (S, 6) float64, radians, or None
        Per segment with an entry: a configuration the program moves to by a joint move
        (``movej`` to these joints) before that entry, from where the previous segment
        ended (a route through a posture clear of the scene, :mod:`cadless.robot.collision`);
        NaN where there is none.
    """

    positions_m: np.ndarray
    rotations: np.ndarray
    speed_m_s: np.ndarray
    force_n: np.ndarray
    kind: np.ndarray
    segment: np.ndarray
    tcp2flange: np.ndarray
    payload_kg: float = 0.0
    cog_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    labels: tuple[str, ...] = ()
    clearance_m: np.ndarray | None = None
    entry_joints_rad: np.ndarray | None = None
    via_joints_rad: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.positions_m)
        object.__setattr__(self, "positions_m", np.asarray(self.positions_m, dtype=np.float64).reshape(n, 3))
        object.__setattr__(self, "rotations", np.asarray(self.rotations, dtype=np.float64).reshape(n, 3, 3))
        for name in ("speed_m_s", "force_n"):
            object.__setattr__(self, name, np.asarray(getattr(self, name), dtype=np.float64).reshape(n))
        object.__setattr__(self, "kind", np.asarray(self.kind).astype(np.int8).reshape(n))
        object.__setattr__(self, "segment", np.asarray(self.segment).astype(np.int64).reshape(n))
        if self.clearance_m is not None:
            object.__setattr__(self, "clearance_m", np.asarray(self.clearance_m, dtype=np.float64).reshape(n))
        if not self.labels:
            count = int(self.segment.max()) + 1 if n else 0
            object.__setattr__(self, "labels", ("",) * count)
        if self.entry_joints_rad is not None:
            entry = np.asarray(self.entry_joints_rad, dtype=np.float64).reshape(-1, 6)
            if len(entry) != len(self.labels):
                raise InputError(f"trajectory: entry_joints_rad has {len(entry)} rows for {len(self.labels)} segments")
            object.__setattr__(self, "entry_joints_rad", None if np.isnan(entry).all() else entry)
        if self.via_joints_rad is not None:
            via = np.asarray(self.via_joints_rad, dtype=np.float64).reshape(-1, 6)
            if len(via) != len(self.labels):
                raise InputError(f"trajectory: via_joints_rad has {len(via)} rows for {len(self.labels)} segments")
            object.__setattr__(self, "via_joints_rad", None if np.isnan(via).all() else via)

    @classmethod
    def from_passes(cls, passes: Sequence[Pass], tcp2flange: np.ndarray, payload_kg: float = 0.0,
                    cog_m: np.ndarray | None = None) -> Trajectory:
        """The trajectory of oriented passes in execution order; pass ``i`` is segment ``i``."""
        full = [p for p in passes if len(p.positions_m)]
        if not full:
            e = np.zeros(0)
            stacked = (np.zeros((0, 3)), np.zeros((0, 3, 3)), e, e, np.zeros(0, np.int8), np.zeros(0, np.int64))
        else:
            stacked = (np.vstack([p.positions_m for p in full]), np.concatenate([p.rotations for p in full]),
                       np.concatenate([p.speed_m_s for p in full]), np.concatenate([p.force_n for p in full]),
                       np.concatenate([p.kind for p in full]),
                       np.concatenate([np.full(len(p.positions_m), i) for i, p in enumerate(passes)
                                       if len(p.positions_m)]))
        cog = np.zeros(3) if cog_m is None else cog_m
        return cls(*stacked, tcp2flange, payload_kg, cog, tuple(p.label for p in passes))

    def __len__(self) -> int:
        return len(self.positions_m)

    @property
    def contact(self) -> np.ndarray:
        """(N,) bool: which waypoints are contact waypoints."""
        return self.kind == CONTACT

    @property
    def tool_z(self) -> np.ndarray:
        """(N, 3) float64 unit vectors: tool z (into the surface) in the base frame."""
        return self.rotations[:, :, 2]

    @property
    def n_segments(self) -> int:
        return len(self.labels)

    def segment_indices(self) -> list[np.ndarray]:
        """The waypoint indices of each segment, in segment order (empty for a pass without any)."""
        return [np.flatnonzero(self.segment == i) for i in range(self.n_segments)]

    def split(self) -> tuple[Trajectory, ...]:
        """One single-segment trajectory per segment (for reading a pass at a time)."""
        return tuple(replace(self.subset(idx, (label,)), entry_joints_rad=self.entry_joint(k)[None],
                             via_joints_rad=self.via_joint(k)[None])
                     for k, (idx, label) in enumerate(zip(self.segment_indices(), self.labels)))

    def entry_joint(self, segment: int) -> np.ndarray:
        """(6,) float64: the joint-move entry configuration of ``segment``, NaN when it has none."""
        if self.entry_joints_rad is None:
            return np.full(6, np.nan)
        return self.entry_joints_rad[segment]

    def via_joint(self, segment: int) -> np.ndarray:
        """(6,) float64: the via configuration before ``segment``'s entry, NaN when it has none."""
        if self.via_joints_rad is None:
            return np.full(6, np.nan)
        return self.via_joints_rad[segment]

    def subset(self, index: np.ndarray, labels: tuple[str, ...] | None = None) -> Trajectory:
        """The waypoints selected by an index, renumbered as segment 0 when ``labels`` has one entry."""
        seg = np.zeros(len(index), np.int64) if labels is not None and len(labels) == 1 else self.segment[index]
        return Trajectory(self.positions_m[index], self.rotations[index], self.speed_m_s[index],
                          self.force_n[index], self.kind[index], seg, self.tcp2flange, self.payload_kg,
                          self.cog_m, self.labels if labels is None else labels,
                          None if self.clearance_m is None else self.clearance_m[index],
                          self.entry_joints_rad if labels is None else None,
                          self.via_joints_rad if labels is None else None)

    @property
    def label(self) -> str:
        """The label of a single-segment trajectory (:meth:`split`); the labels joined otherwise."""
        return ", ".join(self.labels)

    def contact_length_m(self) -> list[float]:
        """Length of the contact part of each segment, metres."""
        out = []
        for idx in self.segment_indices():
            p = self.positions_m[idx][self.contact[idx]]
            out.append(float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0)
        return out

    def with_force(self, force_n: float) -> Trajectory:
        """The same path with every contact waypoint's force set to ``force_n`` newtons."""
        if not force_n > 0:
            raise InputError(f"with_force: expected a positive force in newtons, got {force_n}")
        return replace(self, force_n=np.where(self.contact, float(force_n), 0.0))


# ------------------------------------------------------------------------------ writing


def rounded(x: float, nd: int = 9) -> float:
    """``x`` rounded to ``nd`` decimals, with no negative zero (stable, diffable files)."""
    v = round(float(x), nd)
    return 0.0 if v == 0 else v


def trajectory_to_json(traj: Trajectory) -> str:
    """``trajectory.json`` text (contracts section 2, plus ``kind`` per waypoint and a
    ``segments`` summary, which the contract allows); rotation vectors are continuous
    along the path (:func:`cadless.geometry.continuous_rotvecs`)."""
    rvs = continuous_rotvecs(traj.rotations)
    wps = [{"position_m": [rounded(v) for v in traj.positions_m[i]], "rotvec_rad": [rounded(v) for v in rvs[i]],
            "speed_m_s": rounded(traj.speed_m_s[i]), "force_n": rounded(traj.force_n[i], 6),
            "segment": int(traj.segment[i]), "kind": KIND_NAMES[int(traj.kind[i])]}
           for i in range(len(traj))]
    if traj.clearance_m is not None:   # issue 14: clearance of the move that ends at each waypoint
        for w, c in zip(wps, traj.clearance_m):
            w["clearance_m"] = rounded(min(c, 1.0), 6) if np.isfinite(c) else None
    lengths = traj.contact_length_m()
    doc = {"format": TRAJECTORY_FORMAT, "version": TRAJECTORY_VERSION, "frame": "base",
           "tcp2flange": [[rounded(v) for v in row] for row in traj.tcp2flange],
           "payload_kg": rounded(traj.payload_kg), "cog_m": [rounded(v) for v in traj.cog_m],
           "generator": f"cadless {__version__}",
           "segments": [_segment_summary(traj, i, label, idx, lengths[i])
                        for i, (label, idx) in enumerate(zip(traj.labels, traj.segment_indices()))],
           }
    # One waypoint per line: readable and diffable, and written by json's C encoder (an
    # indented dump goes through the pure-Python one, ~4x slower on a few hundred points).
    head = json.dumps(doc, indent=1)[:-2]   # without the closing "\n}"
    body = ",\n".join("  " + json.dumps(w) for w in wps)
    return head + ',\n "waypoints": [' + (f"\n{body}\n ]" if wps else "]") + "\n}\n"


def _segment_summary(traj: Trajectory, i: int, label: str, idx: np.ndarray, length_m: float) -> dict[str, Any]:
    out: dict[str, Any] = {"segment": i, "label": label, "waypoints": len(idx),
                           "contact_waypoints": int(traj.contact[idx].sum()), "length_m": rounded(length_m, 6)}
    q = traj.entry_joint(i)
    if np.isfinite(q).all():   # entered by a joint move in this configuration (robot.configuration)
        out["entry_joints_rad"] = [rounded(v) for v in q]
        via = traj.via_joint(i)
        if np.isfinite(via).all():   # through this configuration first (robot.collision)
            out["via_joints_rad"] = [rounded(v) for v in via]
    return out


def write_trajectory(path: str | os.PathLike, traj: Trajectory) -> Path:
    """Write ``trajectory.json`` (:func:`trajectory_to_json`); returns the path."""
    p = Path(path)
    p.write_text(trajectory_to_json(traj))
    return p


# ------------------------------------------------------------------------------ reading


def read_trajectory(path: str | os.PathLike) -> Trajectory:
    """Read ``trajectory.json`` (contracts section 2).

    Raises
    ------
    InputError
        Naming the file and the field (and the waypoint) of anything malformed.
    """
    p = Path(path)
    return trajectory_from_dict(read_json(p, "trajectory file not found"), str(p))


def trajectory_from_dict(doc: object, where: str = "trajectory.json") -> Trajectory:
    """Build a :class:`Trajectory` from the parsed JSON of contracts section 2.

    Waypoints are grouped by ``segment`` (in order of the segment numbers, renumbered
    ``0 .. S-1``); a waypoint without ``kind`` is a contact waypoint when it has a force,
    else an approach. Labels are read from cadless's ``segments`` summary (other writers
    may omit it: empty labels).

    Raises
    ------
    InputError
        If the format, version, frame, ``tcp2flange``, ``payload_kg``, ``cog_m`` or a
        waypoint field is wrong; the message names the waypoint and the field.
    """
    if not isinstance(doc, dict):
        raise InputError(f"{where}: expected a JSON object")
    if doc.get("format") != TRAJECTORY_FORMAT or doc.get("version") != TRAJECTORY_VERSION:
        raise InputError(f"{where}: expected format {TRAJECTORY_FORMAT!r} version {TRAJECTORY_VERSION}")
    if doc.get("frame") != "base":
        raise InputError(f"{where} frame: expected 'base', got {short(doc.get('frame'))}")
    tcp2flange = check_transform(doc.get("tcp2flange"), f"{where} tcp2flange")
    waypoints = doc.get("waypoints", [])
    if not isinstance(waypoints, list) or len(waypoints) > MAX_READ_WAYPOINTS:
        raise InputError(f"{where} waypoints: expected a list of at most {MAX_READ_WAYPOINTS} waypoints")
    segs: dict[int, list[tuple[list[float], list[float], float, float, int]]] = {}
    for i, w in enumerate(waypoints):
        seg, row = _waypoint(w, f"{where} waypoints[{i}]")
        segs.setdefault(seg, []).append(row)
    rows = [row for k in sorted(segs) for row in segs[k]]
    number = np.concatenate([np.full(len(segs[k]), i) for i, k in enumerate(sorted(segs))]) if rows else []
    pos, rv, speed, force, kind = (list(col) for col in zip(*rows)) if rows else ([], [], [], [], [])
    rot = np.array([rotvec_to_matrix(r) for r in rv]).reshape(-1, 3, 3)
    payload = doc.get("payload_kg", 0.0)
    if isinstance(payload, bool) or not isinstance(payload, (int, float)) or not 0 <= payload < 1e3:
        raise InputError(f"{where} payload_kg: expected a number >= 0, got {short(payload)}")
    cog = _numbers(doc.get("cog_m", [0.0, 0.0, 0.0]), 3, f"{where} cog_m")
    # cadless's own "segments" summary names each pass (other writers may omit it)
    summary = doc.get("segments") if isinstance(doc.get("segments"), list) else []
    numbered = [(k, s) for k, s in enumerate(summary) if isinstance(s, dict) and isinstance(s.get("segment"), int)
                and not isinstance(s.get("segment"), bool)]
    labels = {s["segment"]: s["label"][:80] for _, s in numbered if isinstance(s.get("label"), str)}
    entries = {s["segment"]: _numbers(s["entry_joints_rad"], 6, f"{where} segments[{k}].entry_joints_rad")
               for k, s in numbered if s.get("entry_joints_rad") is not None and s["segment"] in segs}
    vias = {s["segment"]: _numbers(s["via_joints_rad"], 6, f"{where} segments[{k}].via_joints_rad")
            for k, s in numbered if s.get("via_joints_rad") is not None and s["segment"] in entries}
    return Trajectory(np.array(pos).reshape(-1, 3), rot, np.array(speed), np.array(force), np.array(kind),
                      np.asarray(number), tcp2flange, float(payload), np.asarray(cog),
                      tuple(labels.get(k, "") for k in sorted(segs)), None,
                      np.array([entries.get(k, [np.nan] * 6) for k in sorted(segs)]).reshape(-1, 6) if entries else None,
                      np.array([vias.get(k, [np.nan] * 6) for k in sorted(segs)]).reshape(-1, 6) if vias else None)


def _numbers(v: object, n: int, where: str) -> list[float]:
    if not isinstance(v, list) or len(v) != n or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x) for x in v):
        raise InputError(f"{where}: expected {n} finite numbers, got {short(v)}")
    return [float(x) for x in v]


def _waypoint(w: object, where: str) -> tuple[int, tuple[list[float], list[float], float, float, int]]:
    """(segment, (position, rotvec, speed, force, kind)) of one waypoint object."""
    names = {v: k for k, v in KIND_NAMES.items()}
    if not isinstance(w, dict):
        raise InputError(f"{where}: expected an object, got {short(w)}")
    seg = w.get("segment")
    if isinstance(seg, bool) or not isinstance(seg, int) or not 0 <= seg < MAX_READ_WAYPOINTS:
        raise InputError(f"{where}.segment: expected an integer >= 0, got {short(seg)}")
    pos = _numbers(w.get("position_m"), 3, f"{where}.position_m")
    rv = _numbers(w.get("rotvec_rad"), 3, f"{where}.rotvec_rad")
    speed, force = (_numbers([w.get(k)], 1, f"{where}.{k}")[0] for k in ("speed_m_s", "force_n"))
    if speed < 0 or force < 0:
        raise InputError(f"{where}: speed_m_s and force_n must be >= 0, got {speed:g}, {force:g}")
    kind = w.get("kind")
    if kind is None:
        kind_id = CONTACT if force > 0 else APPROACH
    elif isinstance(kind, str) and kind in names:
        kind_id = names[kind]
    else:
        raise InputError(f"{where}.kind: expected one of {', '.join(names)}, got {short(kind)}")
    return seg, (pos, rv, speed, force, kind_id)
