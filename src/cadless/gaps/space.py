"""Seen and unseen space in the working volume: which voxels the depth images saw through,
which held the surface, and which no view saw.

Each depth pixel is a ray from the camera to the surface it measured. Along that ray the
space in front of the measurement is *free* (the camera saw through it), a band around it
is *surface*, and everything behind it is hidden from that view. Accumulated over the
views, every voxel of a regular grid over the working volume ends in one of three states:

==========  ==========================================================================
``FREE``     at least one view saw through it (and more saw through than hit it)
``SURFACE``  a view measured the surface in it (the band ``[d - front, d + back]``
             around the measured depth ``d``; ``back`` reaches into the solid)
``UNKNOWN``  no view told anything: inside the part, under the table, in a shadow,
             or outside every view's image and range
==========  ==========================================================================

The boundary between ``FREE`` and ``UNKNOWN`` is where the scan ended without seeing a
surface: the *frontier* (:mod:`cadless.gaps.frontier`), where a missing piece of surface
can lie. The test is the projective one of space carving: every voxel centre is
projected into every depth image and compared with the depth at its pixel (a voxel of
2-3 mm at 0.5 m spans 3-5 pixels of a 1280x720 D415, so the centre pixel is a fair
sample of it). The centres of one z slice lie on a plane, which the camera maps to the
image by a homography, so OpenCV's ``warpPerspective`` samples a whole slice at once; the
cost is a few array passes per voxel and view, independent of the image size (APC bin
scene, 2.1 M voxels x 15 views: 0.4 s of CPU; a per-voxel projection in numpy took 10x as
long).

Hand-written rather than Open3D's ``VoxelBlockGrid``: the TSDF only allocates blocks in
the truncation band around the measured surface, so the free space between the camera
and the surface, which is what tells seen from unseen, is not stored there.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cadless.errors import InputError
from cadless.geometry import AxisBox, invert_transform

UNKNOWN, FREE, SURFACE = 0, 1, 2
#: Voxel edge of the space grid when not given: 2.5 mm. A gap narrower than two voxels
#: (5 mm) is not worth a view of its own; at 0.5-0.6 m a D415 pixel covers 0.6 mm, so a
#: voxel spans about 4 pixels and one depth sample per voxel and view is a fair test.
DEFAULT_VOXEL_M = 0.0025
#: Coarsest automatic voxel, metres (a large working volume is coarsened up to this).
MAX_AUTO_VOXEL_M = 0.01
SPACE_FORMAT = "cadless-space"
SPACE_VERSION = 1


@dataclass(frozen=True)
class SpaceConfig:
    """How seen and unseen space is classified.

    Attributes
    ----------
    voxel_size_m : float or None
        Grid voxel edge. None: :data:`DEFAULT_VOXEL_M`, coarsened (doubling) until the grid
        has at most ``max_voxels``.
    max_voxels : int
        Largest grid (memory: 2 bytes per voxel, time: one projection per voxel and view).
    front_margin_m : float or None
        A voxel is free when its depth along the ray is more than this in front of the
        measured depth. None: half the voxel's diagonal plus 3 sigma of the depth noise at
        that depth plus ``pose_error_m``.
    back_voxels : float
        The surface band reaches this many voxels behind the measured depth (into the
        solid), so that a surface seen at a slant still closes the space behind it.
    pose_error_m : float
        Disagreement of the camera poses (hand-eye, robot), metres: widens the band.
    noise_m_per_m2 : float
        Depth noise ``sigma(z) = noise_m_per_m2 * z**2`` (D415: 0.08 px / (f 920 px *
        55 mm) = 1.6e-3 per metre).
    """

    voxel_size_m: float | None = None
    max_voxels: int = 3_000_000
    front_margin_m: float | None = None
    back_voxels: float = 2.0
    pose_error_m: float = 0.001
    noise_m_per_m2: float = 1.6e-3

    def check(self) -> SpaceConfig:
        if self.voxel_size_m is not None and not (0.0005 <= self.voxel_size_m <= 0.05):
            raise InputError(f"gaps.space.voxel_size_m: expected 0.0005-0.05 m, got {self.voxel_size_m!r}")
        if not (10_000 <= self.max_voxels <= 200_000_000):
            raise InputError(f"gaps.space.max_voxels: expected 1e4-2e8, got {self.max_voxels!r}")
        if self.front_margin_m is not None and not (0.0 < self.front_margin_m < 0.05):
            raise InputError(f"gaps.space.front_margin_m: expected 0-0.05 m, got {self.front_margin_m!r}")
        if not (0.0 <= self.back_voxels <= 10.0):
            raise InputError(f"gaps.space.back_voxels: expected 0-10, got {self.back_voxels!r}")
        if not (0.0 <= self.pose_error_m < 0.05) or not (0.0 <= self.noise_m_per_m2 < 1.0):
            raise InputError("gaps.space: pose_error_m expected 0-0.05 m and noise_m_per_m2 0-1, got "
                             f"{self.pose_error_m!r} and {self.noise_m_per_m2!r}")
        return self


@dataclass(frozen=True, eq=False)
class SpaceGrid:
    """Seen and unseen space over an axis-aligned box.

    Attributes
    ----------
    origin_m : (3,) float64, metres, base frame
        Centre of voxel ``(0, 0, 0)``.
    voxel_m : float
        Voxel edge, metres.
    free_views : (X, Y, Z) uint8
        Views that saw through each voxel (capped at 255).
    hit_views : (X, Y, Z) uint8
        Views that measured the surface in each voxel (capped at 255).
    """

    origin_m: np.ndarray
    voxel_m: float
    free_views: np.ndarray
    hit_views: np.ndarray

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(int(s) for s in self.free_views.shape)  # type: ignore[return-value]

    @property
    def states(self) -> np.ndarray:
        """(X, Y, Z) uint8: :data:`UNKNOWN`, :data:`FREE` or :data:`SURFACE` per voxel."""
        s = np.full(self.shape, UNKNOWN, dtype=np.uint8)
        s[self.hit_views > 0] = SURFACE
        s[self.free_views > self.hit_views] = FREE
        return s

    def centres_m(self, index: np.ndarray) -> np.ndarray:
        """(N, 3) float64 voxel centres (base frame) of (N, 3) integer indices."""
        return self.origin_m + np.asarray(index, dtype=np.float64) * self.voxel_m

    def index_of(self, points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) int64 voxel indices of points, and (N,) bool: inside the grid."""
        idx = np.floor((np.asarray(points_m, dtype=np.float64) - self.origin_m) / self.voxel_m + 0.5).astype(np.int64)
        inside = np.all((idx >= 0) & (idx < np.array(self.shape)), axis=1)
        return idx, inside

    @property
    def box(self) -> AxisBox:
        half = 0.5 * self.voxel_m
        return AxisBox(self.origin_m - half, self.origin_m + (np.array(self.shape) - 0.5) * self.voxel_m)

    def save(self, path: str | os.PathLike) -> Path:
        """Write as a compressed ``.npz`` (atomically: a temporary file renamed into place)."""
        p = Path(path)
        tmp = p.with_name(f".{p.name}.tmp.npz")
        np.savez_compressed(tmp, format=np.array(SPACE_FORMAT), version=np.array(SPACE_VERSION),
                            origin_m=self.origin_m, voxel_m=np.array(self.voxel_m),
                            free_views=self.free_views, hit_views=self.hit_views)
        os.replace(tmp, p)
        return p


def load_space(path: str | os.PathLike) -> SpaceGrid:
    """Read a grid written by :meth:`SpaceGrid.save`.

    Raises
    ------
    InputError
        Missing or damaged file, another format or version, inconsistent arrays.
    """
    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            if str(z["format"]) != SPACE_FORMAT or int(z["version"]) != SPACE_VERSION:
                raise InputError(f"{p}: not a {SPACE_FORMAT} v{SPACE_VERSION} file")
            grid = SpaceGrid(np.asarray(z["origin_m"], dtype=np.float64).reshape(3), float(z["voxel_m"]),
                             np.asarray(z["free_views"], dtype=np.uint8), np.asarray(z["hit_views"], dtype=np.uint8))
    except (OSError, KeyError, ValueError) as exc:
        raise InputError(f"{p}: cannot read the space grid ({' '.join(str(exc).split())})") from None
    if grid.free_views.ndim != 3 or grid.free_views.shape != grid.hit_views.shape or not grid.voxel_m > 0:
        raise InputError(f"{p}: inconsistent space grid arrays")
    return grid


def grid_voxel_m(box: AxisBox, cfg: SpaceConfig) -> float:
    """The voxel edge for ``box``: the configured one, or the default coarsened to fit ``max_voxels``."""
    if cfg.voxel_size_m is not None:
        v = float(cfg.voxel_size_m)
        if np.prod(np.ceil(box.size_m / v)) > cfg.max_voxels:
            raise InputError(f"gaps.space.voxel_size_m {v * 1e3:g} mm over a working volume of "
                             f"{' x '.join(f'{s * 1e3:.0f}' for s in box.size_m)} mm needs more than "
                             f"gaps.space.max_voxels = {cfg.max_voxels} voxels")
        return v
    v = DEFAULT_VOXEL_M
    while np.prod(np.ceil(box.size_m / v)) > cfg.max_voxels and v < MAX_AUTO_VOXEL_M:
        v *= 2.0
    return v


def empty_grid(box: AxisBox, voxel_m: float) -> SpaceGrid:
    """A grid of unknown voxels covering ``box``."""
    shape = tuple(int(max(1, math.ceil(s / voxel_m))) for s in box.size_m)
    origin = np.asarray(box.min_m, dtype=np.float64) + 0.5 * voxel_m
    return SpaceGrid(origin, float(voxel_m), np.zeros(shape, np.uint8), np.zeros(shape, np.uint8))


def carve_space(depths: Sequence[np.ndarray], cam2base: np.ndarray, camera: object, depth_scale: float,
                box: AxisBox, cfg: SpaceConfig = SpaceConfig()) -> SpaceGrid:
    """Classify the voxels of ``box`` as free, surface or unknown from depth images.

    Parameters
    ----------
    depths : sequence of (H, W) uint16, depth units (metres = value / depth_scale), 0 = no data
    cam2base : (N, 4, 4) float64
        Camera optical frame -> base frame of each depth image.
    camera : CameraIntrinsics
        ``width, height, fx, fy, cx, cy`` of the depth images.
    depth_scale : float
        Depth units per metre.
    box : AxisBox
        The working volume, base frame.
    cfg : SpaceConfig

    Returns
    -------
    SpaceGrid

    Notes
    -----
    The views are classified two at a time (OpenCV and numpy release the GIL); the counts
    do not depend on the order.
    """
    cfg = cfg.check()
    grid = empty_grid(box, grid_voxel_m(box, cfg))
    nx, ny, nz = grid.shape
    free = np.zeros((nz, nx, ny), np.uint16)  # slice-major while counting: one warp per z slice
    hit = np.zeros((nz, nx, ny), np.uint16)
    poses = np.asarray(cam2base, dtype=np.float64).reshape(-1, 4, 4)

    def one(k: int) -> tuple[np.ndarray, np.ndarray]:
        return _classify_view(grid, np.asarray(depths[k]), poses[k], camera, float(depth_scale), cfg)

    workers = max(1, min(2, os.cpu_count() or 1, len(poses)))
    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="cadless-carve") as pool:
        for f, h in pool.map(one, range(len(poses))):
            free += f
            hit += h
    grid.free_views[...] = np.minimum(free, 255).astype(np.uint8).transpose(1, 2, 0)
    grid.hit_views[...] = np.minimum(hit, 255).astype(np.uint8).transpose(1, 2, 0)
    return grid


def _classify_view(grid: SpaceGrid, depth: np.ndarray, cam2base: np.ndarray, camera: object,
                   depth_scale: float, cfg: SpaceConfig) -> tuple[np.ndarray, np.ndarray]:
    """(Z, X, Y) bool masks: the voxels one view saw through, and those where it measured the surface.

    The depth at the pixel of the voxel's centre decides: the ray through the centre
    reaches the measured surface, so a voxel centre inside a part is behind the part's
    surface in every view, and only a depth error larger than the margin (a flying pixel)
    carves it. A nearest-depth test over a neighbourhood (tried: 3x3, 5x5) also labels
    the silhouettes' shadows as surface and hides the real gaps behind the parts' edges;
    dropping the pixels at depth jumps (as the TSDF does) turns every silhouette edge into
    a frontier.

    The voxel centres of one z slice of the grid lie on a plane, which the pinhole camera
    maps to the image by a homography; OpenCV's ``warpPerspective`` (nearest pixel, 0
    outside the image) samples the depth image at every centre of the slice at once, and
    the centres' own depths along the optical axis are affine in the voxel index.
    """
    import cv2  # start-up time: only runs with the gap stage use it

    nx, ny, nz = grid.shape
    v = grid.voxel_m
    base2cam = invert_transform(cam2base)
    rot, c0 = base2cam[:3, :3], base2cam[:3, :3] @ grid.origin_m + base2cam[:3, 3]
    kmat = np.array([[camera.fx, 0.0, camera.cx], [0.0, camera.fy, camera.cy], [0.0, 0.0, 1.0]])
    d = np.empty((nz, nx, ny), np.uint16)
    src = np.ascontiguousarray(depth, dtype=np.uint16)
    for k in range(nz):  # destination pixel (x, y) = voxel (i = y, j = x) of slice k
        h = kmat @ np.column_stack([v * rot[:, 1], v * rot[:, 0], c0 + k * v * rot[:, 2]])
        d[k] = cv2.warpPerspective(src, h, (ny, nx), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
                                   borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    z = (np.float32(c0[2]) + np.float32(v) * (np.arange(nz, dtype=np.float32)[:, None, None] * np.float32(rot[2, 2])
                                              + np.arange(nx, dtype=np.float32)[None, :, None] * np.float32(rot[2, 0])
                                              + np.arange(ny, dtype=np.float32)[None, None, :] * np.float32(rot[2, 1])))
    dm = d.astype(np.float32) * np.float32(1.0 / depth_scale)
    valid = (d > 0) & (z > np.float32(1e-3))
    if cfg.front_margin_m is not None:
        margin = np.float32(cfg.front_margin_m)
    else:
        margin = np.float32(0.5 * math.sqrt(3.0) * v + cfg.pose_error_m) + np.float32(3.0 * cfg.noise_m_per_m2) * dm * dm
    free = valid & (z < dm - margin)
    hit = valid & ~free & (z <= dm + np.float32(cfg.back_voxels * v))
    return free, hit
