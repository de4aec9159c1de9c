"""Rigid transforms and the ``check_*`` validators used at the public boundary.

Conventions (see ``docs/architecture.md``): a transform named ``a2b`` maps coordinates in
frame ``a`` to frame ``b``: ``p_b = a2b @ p_a``. Matrices are 4x4 homogeneous, float64.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from cadless.errors import InputError

#: Tolerance on ``R.T @ R - I`` and ``det(R) - 1`` when checking a rotation.
RIGID_TOLERANCE = 1e-5


def check_transform(value: Any, name: str = "transform", tol: float = RIGID_TOLERANCE) -> np.ndarray:
    """Return ``value`` as a rigid 4x4 float64 matrix or raise.

    Parameters
    ----------
    value : array_like, (4, 4)
        Candidate homogeneous transform.
    name : str
        What the value is, for the error message (a field path such as
        ``"scan.json frames[3].flange2base"``).
    tol : float
        Allowed deviation of the rotation block from orthonormal.

    Returns
    -------
    (4, 4) float64
        The validated matrix (a copy).

    Raises
    ------
    InputError
        If the shape is not 4x4, an entry is not finite, the last row is not
        ``[0, 0, 0, 1]`` or the rotation block is not a proper rotation.
    """
    try:
        m = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected a 4x4 matrix of numbers, got {_short(value)}") from None
    if m.shape != (4, 4):
        raise InputError(f"{name}: expected a 4x4 matrix, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise InputError(f"{name}: matrix has non-finite entries")
    if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise InputError(f"{name}: last row must be [0, 0, 0, 1], got {m[3].tolist()}")
    r = m[:3, :3]
    ortho_err = float(np.abs(r.T @ r - np.eye(3)).max())
    det = float(np.linalg.det(r))
    if ortho_err > tol or abs(det - 1.0) > tol:
        raise InputError(
            f"{name}: not a rigid transform (|R^T R - I| = {ortho_err:.2e}, det(R) = {det:.6f}; "
            f"expected orthonormal rotation with det 1)"
        )
    return m


def check_points(value: Any, name: str = "points") -> np.ndarray:
    """Return ``value`` as an (N, 3) finite float64 array or raise :class:`InputError`."""
    p = np.asarray(value, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"{name}: expected an (N, 3) array, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise InputError(f"{name}: contains non-finite coordinates")
    return p


def check_positive(value: Any, name: str) -> float:
    """Return ``value`` as a finite float > 0 or raise :class:`InputError`."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected a positive number, got {_short(value)}") from None
    if not np.isfinite(v) or v <= 0:
        raise InputError(f"{name}: expected a positive number, got {v}")
    return v


def invert_transform(a2b: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform: returns ``b2a`` for ``a2b`` (4x4)."""
    r = a2b[:3, :3]
    t = a2b[:3, 3]
    b2a = np.eye(4)
    b2a[:3, :3] = r.T
    b2a[:3, 3] = -r.T @ t
    return b2a


def transform_points(a2b: np.ndarray, points_a: np.ndarray) -> np.ndarray:
    """Apply ``a2b`` (4x4) to ``points_a`` (N, 3); returns ``points_b`` (N, 3)."""
    return points_a @ a2b[:3, :3].T + a2b[:3, 3]


def rotate_vectors(a2b: np.ndarray, vectors_a: np.ndarray) -> np.ndarray:
    """Rotate direction vectors (N, 3) by the rotation part of ``a2b``."""
    return vectors_a @ a2b[:3, :3].T


def make_transform(rotation: np.ndarray | None = None, translation: Any = (0.0, 0.0, 0.0)) -> np.ndarray:
    """Build a 4x4 transform from a 3x3 rotation and a translation (metres)."""
    m = np.eye(4)
    if rotation is not None:
        m[:3, :3] = rotation
    m[:3, 3] = np.asarray(translation, dtype=np.float64)
    return m


def rotvec_to_matrix(rotvec: Any) -> np.ndarray:
    """Rotation vector (3,) in radians -> 3x3 rotation matrix (Rodrigues)."""
    w = np.asarray(rotvec, dtype=np.float64)
    theta = float(np.linalg.norm(w))
    if theta < 1e-12:
        return np.eye(3)
    k = w / theta
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(theta) * kx + (1.0 - np.cos(theta)) * (kx @ kx)


def matrix_to_rotvec(rotation: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix -> rotation vector (3,), radians, angle in [0, pi]."""
    r = np.asarray(rotation, dtype=np.float64)
    cos_t = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    theta = float(np.arccos(cos_t))
    if theta < 1e-9:
        return np.zeros(3)
    if np.pi - theta < 1e-6:
        # Near pi the antisymmetric part vanishes: take the axis from R + I.
        m = (r + np.eye(3)) / 2.0
        axis = m[int(np.argmax(np.diag(m)))]
        axis = axis / np.linalg.norm(axis)
        return axis * theta
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / (2.0 * np.sin(theta))
    return w * theta


def matrix_to_quaternion(rotation: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix -> unit Hamilton quaternion ``(qx, qy, qz, qw)``, ``qw >= 0``.

    Shepperd's method (the largest of the four squared components first: stable for
    every rotation).
    """
    r = np.asarray(rotation, dtype=np.float64)[:3, :3]
    t = float(np.trace(r))
    diag = np.diag(r)
    k = int(np.argmax([t, *diag]))
    if k == 0:
        w = 0.5 * np.sqrt(max(1.0 + t, 0.0))
        q = np.array([(r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w), (r[1, 0] - r[0, 1]) / (4 * w), w])
    else:
        i = k - 1
        j, m = (i + 1) % 3, (i + 2) % 3
        v = 0.5 * np.sqrt(max(1.0 + 2 * diag[i] - t, 0.0))
        q = np.empty(4)
        q[i] = v
        q[j] = (r[j, i] + r[i, j]) / (4 * v)
        q[m] = (r[m, i] + r[i, m]) / (4 * v)
        q[3] = (r[m, j] - r[j, m]) / (4 * v)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def continuous_rotvecs(rotations: np.ndarray) -> np.ndarray:
    """Rotation vectors (N, 3) of a sequence of rotations, without sign flips near pi.

    A rotation by about pi about ``k`` is both ``pi k`` and ``-pi k``; the principal
    vectors of two nearly equal tool-down poses can point opposite ways. Where consecutive
    vectors disagree, the equivalent ``v - 2 pi v / |v|`` (same rotation) is used, so the
    numbers follow the motion. Each vector still encodes exactly its rotation.
    """
    out = np.array([matrix_to_rotvec(r) for r in rotations]).reshape(-1, 3)
    for i in range(1, len(out)):
        v = out[i]
        th = float(np.linalg.norm(v))
        if th > 1e-9 and v @ out[i - 1] < 0:
            alt = v - 2 * math.pi * v / th
            if np.linalg.norm(alt - out[i - 1]) < np.linalg.norm(v - out[i - 1]):
                out[i] = alt
    return out


def rotations_from_tool_z(tool_z: np.ndarray, x_ref: np.ndarray) -> np.ndarray:
    """Rotations whose third column is ``tool_z`` and whose first is as close to ``x_ref``.

    Parameters
    ----------
    tool_z : (N, 3) float
        z axes (a tool's, into the surface), in the frame of the result; normalised here.
    x_ref : (3,) float
        Preferred x direction (projected onto the plane normal to each z). Must not be
        parallel to any z.

    Returns
    -------
    (N, 3, 3) float64
        Columns: x, y, z; proper rotations (``tcp2base`` for tool axes in the base frame).
    """
    z = np.asarray(tool_z, dtype=np.float64).reshape(-1, 3)
    z = z / np.linalg.norm(z, axis=1, keepdims=True)
    xr = np.asarray(x_ref, dtype=np.float64)
    x = xr - (z @ xr)[:, None] * z
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=2)


def quaternion_to_matrix(q: Any) -> np.ndarray:
    """Unit Hamilton quaternion ``(qx, qy, qz, qw)`` -> 3x3 rotation matrix."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def rotation_angle_rad(r_a: np.ndarray, r_b: np.ndarray) -> float:
    """Geodesic angle (radians) between two 3x3 rotations."""
    r = np.asarray(r_a)[:3, :3].T @ np.asarray(r_b)[:3, :3]
    return float(np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)))


def look_at(eye: Any, target: Any, up: Any = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-world transform of an optical-frame camera at ``eye`` looking at ``target``.

    The optical frame has x right, y down, z forward. ``up`` is the world direction that
    should appear up in the image (so image y points along ``-up`` projected).
    """
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    up = np.asarray(up, dtype=np.float64)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        # Looking along `up`: pick any perpendicular x.
        x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_transform(np.column_stack([x, y, z]), eye)


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


class AxisBox:
    """An axis-aligned box in one frame (metres), e.g. the working volume in the base frame.

    Immutable; ``min_m`` and ``max_m`` are (3,) float64 with ``min_m <= max_m``.
    """

    __slots__ = ("min_m", "max_m")

    def __init__(self, min_m: Any, max_m: Any):
        lo = np.asarray(min_m, dtype=np.float64).reshape(3).copy()
        hi = np.asarray(max_m, dtype=np.float64).reshape(3).copy()
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise InputError(f"box bounds must be finite, got min {lo.tolist()} max {hi.tolist()}")
        if np.any(hi <= lo):
            raise InputError(f"box max must exceed min on every axis, got min {lo.tolist()} max {hi.tolist()}")
        lo.setflags(write=False)
        hi.setflags(write=False)
        object.__setattr__(self, "min_m", lo)
        object.__setattr__(self, "max_m", hi)

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("AxisBox is immutable")

    def __repr__(self) -> str:
        return f"AxisBox(min_m={np.round(self.min_m, 4).tolist()}, max_m={np.round(self.max_m, 4).tolist()})"

    @property
    def size_m(self) -> np.ndarray:
        return self.max_m - self.min_m

    @property
    def center_m(self) -> np.ndarray:
        return (self.max_m + self.min_m) / 2.0

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: which of ``points`` (N, 3) lie inside (bounds included)."""
        return np.all((points >= self.min_m) & (points <= self.max_m), axis=1)

    def to_json(self) -> dict[str, list[float]]:
        return {"min_m": self.min_m.tolist(), "max_m": self.max_m.tolist()}
