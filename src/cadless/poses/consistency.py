"""Do the views agree? Depth maps compared under camera poses (projective point-to-plane).

Two views of the same rigid scene, placed by correct camera poses, see the same surfaces:
a point of one view, moved into the other camera, lies on the other view's surface up to
the depth noise. A wrong pose (a hand-eye error, a depth-scale bias, a pose recorded for
another frame) breaks that. This module measures it, for two users:

- the hybrid self-calibration (:mod:`cadless.poses.calibration`) minimises the
  disagreement over the hand-eye and the depth scale;
- the plausibility check before planning refuses a scan whose views do not agree.

The measure is KinectFusion's projective data association: a source pixel's point is
transformed into the target camera and projected; the target's depth at that pixel gives
the matched point and its normal; the residual is the point-to-plane distance
``n_t . (p - q_t)``. It needs no search structure, so it is a few milliseconds a pair on
subsampled images (hand-written because no maintained library exposes projective
association on numpy depth maps; Open3D's ICP searches nearest neighbours in 3-D, which
is slower and matches across occlusions).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cadless.camera import CameraIntrinsics

#: Subsampled images are about this many pixels wide (320 at 1280x720: stride 4).
TARGET_WIDTH_PX = 320
#: A match whose normals differ more than this is not the same surface, degrees.
MAX_NORMAL_DEG = 45.0
#: Half-width of :func:`highpass_gray`'s local mean, full-size pixels.
HIGHPASS_HALF_PX = 15
#: Neighbouring grid normals that differ more than this are a crease (a fold or an edge of
#: the part), degrees: normals smoothed over two strides scatter by a few degrees on a flat
#: face, and a crease this sharp changes the shading under a light beside the lens by more
#: than a low-contrast texture's whole contrast.
CREASE_DEG = 20.0


@dataclass(frozen=True, eq=False)
class DepthView:
    """One frame's depth (and optionally texture), subsampled, in its camera frame.

    Attributes
    ----------
    surface : (h, w, 6) float64, camera optical frame
        Back-projected depth (metres, measured depth units; 0 where there is none) and the
        unit normal facing the camera (0 where unknown: no depth, or a depth jump among the
        neighbours).
    valid : (h, w) bool
        Depth and a normal are known (point-to-plane residuals need both; texture
        residuals only depth, :attr:`has_depth`: the outline of a part against the table is
        where the texture pins down motions along the table).
    fx, fy, cx, cy : float
        Intrinsics of the subsampled grid: pixel ``(i, j)`` is full-size pixel
        ``(stride * i, stride * j)``.
    stride_px : int
    texture : (h, w, 3) float64 or None
        Intensity with the lighting removed (:func:`highpass_gray` of the colour image,
        anti-aliased to the grid) and its derivatives along the grid's columns and rows
        (per grid pixel), for photometric terms.
    depth_image : (h, w, 3) float64
        Depth (metres, slightly blurred across silhouettes, 0 where none) and its
        derivatives along columns and rows: depth aligned as an image (Kerl et al.'s
        geometric term) sees a part's outline, which point-to-plane distances cannot.
    texture_reliable : (h, w) bool or None
        Where the texture shows the surface alone (:func:`texture_reliable`): False within
        the high-pass's reach of an outline or a crease. None: everywhere (no colour).
    """

    surface: np.ndarray
    valid: np.ndarray
    fx: float
    fy: float
    cx: float
    cy: float
    stride_px: int
    texture: np.ndarray | None = None
    depth_image: np.ndarray | None = None
    texture_reliable: np.ndarray | None = None

    @property
    def points_cam(self) -> np.ndarray:
        """(h, w, 3) float64: back-projected depth (a view of ``surface``)."""
        return self.surface[..., :3]

    @property
    def normals_cam(self) -> np.ndarray:
        """(h, w, 3) float64: unit normals, 0 where unknown (a view of ``surface``)."""
        return self.surface[..., 3:]

    @property
    def intensity(self) -> np.ndarray | None:
        return None if self.texture is None else self.texture[..., 0]

    @property
    def shape(self) -> tuple[int, int]:
        return self.valid.shape

    @property
    def has_depth(self) -> np.ndarray:
        """(h, w) bool: depth known (``valid`` also needs a normal)."""
        return self.surface[..., 2] > 0

    @property
    def median_depth_m(self) -> float:
        z = self.surface[..., 2][self.valid]
        return float(np.median(z)) if z.size else 0.0


def default_stride(camera: CameraIntrinsics) -> int:
    """Subsampling that makes images about :data:`TARGET_WIDTH_PX` wide (at least 1)."""
    return max(1, int(round(camera.width / TARGET_WIDTH_PX)))


def highpass_gray(color: np.ndarray) -> np.ndarray:
    """(H, W) float32 intensity (0..1) minus its 31-pixel local mean (lighting removed).

    The local mean removes light that varies slowly over a surface; within its reach of an
    outline or a crease it mixes surfaces lit at other angles (see :func:`texture_reliable`).
    """
    import cv2  # start-up: OpenCV on first use

    g = cv2.cvtColor(color, cv2.COLOR_RGB2GRAY)
    k = 2 * HIGHPASS_HALF_PX + 1
    local_mean = cv2.boxFilter(g, cv2.CV_32F, (k, k))   # float box filter of the uint8 image
    return cv2.subtract(g, local_mean, dtype=cv2.CV_32F) * np.float32(1.0 / 255.0)


def _grid_intensity(color: np.ndarray, shape: tuple[int, int], stride: int) -> np.ndarray:
    """(h, w, 3): high-pass intensity on the subsampled grid and its gradients (per grid pixel)."""
    import cv2  # start-up: OpenCV on first use

    g = highpass_gray(color)
    h, w = shape
    # Grid pixel (i, j) is full pixel (s i, s j): a centred (odd) anti-aliasing kernel keeps
    # the texture where the depth is (an even box would shift it by half a pixel).
    sigma = 0.8 * stride
    k = 2 * int(math.ceil(2.5 * sigma)) + 1
    g = cv2.GaussianBlur(g, (k, k), sigma)[::stride, ::stride]
    g = np.ascontiguousarray(g[:h, :w])
    gu = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
    gv = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3, scale=0.125)
    return np.stack([g, gu, gv], axis=-1).astype(np.float64)


def _smoothed_depth(depth: np.ndarray, half: int, max_relative_jump: float) -> np.ndarray:
    """Depth averaged over the valid pixels of a (2 half + 1)^2 window where the surface is flat.

    Averaging k^2 pixels divides the depth noise by k (a D415 at 0.5 m: 0.36 mm RMS per
    pixel). Only where the surface is flat across the window: averaging over an edge of the
    part would round it, differently in every view (a bias that the calibration would take
    for a pose error), and averaging across a depth jump would blur the silhouette. A pixel
    keeps its own depth where its window holds a depth jump (a share of the depth) or a
    bend: a second difference over ``half`` pixels beyond four times the image's own noise
    level (a robust estimate from all pixels: most of an image is flat at that scale).

    Returns
    -------
    (H, W) float64, scan units
    """
    import cv2  # start-up: OpenCV on first use

    d = depth.astype(np.float32)
    valid = d > 0
    validf = valid.astype(np.float32)
    k = 2 * half + 1
    kernel = np.ones((k, k), np.uint8)
    total = cv2.boxFilter(d, -1, (k, k), normalize=False, borderType=cv2.BORDER_CONSTANT)
    count = cv2.boxFilter(validf, -1, (k, k), normalize=False, borderType=cv2.BORDER_CONSTANT)
    mean = total / np.maximum(count, 1.0)
    hi = cv2.dilate(np.where(valid, d, 0.0), kernel)
    lo = cv2.erode(np.where(valid, d, np.float32(np.inf)), kernel)
    jump = (hi - lo) >= max_relative_jump * d
    # Second differences over `half` pixels: flat surfaces are near-linear in pixels, an
    # edge of the part is not, and its signal grows with the step while the noise does not.
    h = max(1, half)
    lap = np.zeros_like(d)
    both = valid[:, 2 * h:] & valid[:, h:-h] & valid[:, :-2 * h]
    lap[:, h:-h] = np.where(both, np.abs(d[:, 2 * h:] - 2 * d[:, h:-h] + d[:, :-2 * h]), 0)
    both = valid[2 * h:, :] & valid[h:-h, :] & valid[:-2 * h, :]
    lap[h:-h, :] = np.maximum(lap[h:-h, :], np.where(both, np.abs(d[2 * h:, :] - 2 * d[h:-h, :] + d[:-2 * h, :]), 0))
    sample = lap[valid]
    noise = 1.4826 * float(np.median(sample)) if sample.size else 0.0
    bent = cv2.dilate(((lap > max(4.0 * noise, 1.5)) | (jump & valid)).astype(np.uint8), kernel) > 0
    smooth = ~bent & (count >= 0.5 * k * k)
    out = np.where(smooth, mean, d).astype(np.float64)
    out[~valid] = 0.0
    return out


def depth_view(depth: np.ndarray, camera: CameraIntrinsics, stride_px: int | None = None,
               color: np.ndarray | None = None, max_relative_jump: float = 0.03,
               smoothing: str = "full") -> DepthView:
    """Subsample one depth image into points and normals for the agreement measures.

    Parameters
    ----------
    depth : (H, W) uint16, scan units
        0 = no depth.
    camera : CameraIntrinsics
        Of the full-size image.
    stride_px : int or None
        Subsampling; None: :func:`default_stride`.
    color : (H, W, 3) uint8 or None
        The colour image, for the photometric terms.
    max_relative_jump : float
        A normal is not computed where a neighbour's depth differs by more than this share
        of the depth (a silhouette, where stereo cameras also put flying pixels): at 0.5 m
        and stride 4 a surface tilted up to ~80 deg stays.
    smoothing : str
        ``"full"``: depth averaged over (2 stride + 1)^2 full-size pixels where flat (the
        calibration: few frames, precision first); ``"grid"``: subsampled first, averaged
        over 3 x 3 grid pixels (odometry: every frame, ~10x cheaper, noise divided by 3
        instead of ~9).

    Returns
    -------
    DepthView
    """
    s = int(stride_px or default_stride(camera))
    if smoothing == "grid":
        sub = np.ascontiguousarray(depth[::s, ::s])
        z = _smoothed_depth(sub, 1, max_relative_jump) / camera.depth_scale
        zn = _smoothed_depth(sub, 2, max_relative_jump) / camera.depth_scale
    else:
        z = _smoothed_depth(depth, s, max_relative_jump)[::s, ::s] / camera.depth_scale
        # Normals from a surface smoothed twice as far: their noise must not correlate with
        # the point they are used at (a biased point-to-plane distance otherwise).
        zn = _smoothed_depth(depth, 2 * s, max_relative_jump)[::s, ::s] / camera.depth_scale
    h, w = z.shape
    fx, fy = camera.fx / s, camera.fy / s
    cx, cy = camera.cx / s, camera.cy / s
    u = (np.arange(w, dtype=np.float64) - cx) / fx
    v = (np.arange(h, dtype=np.float64) - cy) / fy
    surf = np.zeros((h, w, 6))
    pts = surf[..., :3]
    pts[..., 0] = u[None, :] * z
    pts[..., 1] = v[:, None] * z
    pts[..., 2] = z
    has = z > 0
    ok = np.zeros((h, w), bool)
    if h >= 3 and w >= 3:
        zc = z[1:-1, 1:-1]
        near = has[1:-1, 1:-1] & has[1:-1, 2:] & has[1:-1, :-2] & has[2:, 1:-1] & has[:-2, 1:-1]
        lim = max_relative_jump * zc
        for nb in (z[1:-1, 2:], z[1:-1, :-2], z[2:, 1:-1], z[:-2, 1:-1]):
            near &= np.abs(nb - zc) < lim
        pn = pts * (zn / np.where(z > 0, z, 1.0))[..., None]
        n = cross3(pn[1:-1, 2:] - pn[1:-1, :-2], pn[2:, 1:-1] - pn[:-2, 1:-1])
        norm = np.sqrt(np.einsum("ijk,ijk->ij", n, n))
        near &= norm > 0
        n /= np.where(norm > 0, norm, 1.0)[..., None]
        # Face the camera (the point's own direction is the viewing ray).
        flip = np.einsum("ijk,ijk->ij", n, pts[1:-1, 1:-1]) > 0
        n[flip] *= -1.0
        surf[1:-1, 1:-1, 3:][near] = n[near]
        ok[1:-1, 1:-1] = near
    tex = _grid_intensity(color, (h, w), s) if color is not None else None
    reliable = texture_reliable(surf, ok, s, max_relative_jump) if color is not None else None
    return DepthView(surf, ok, fx, fy, cx, cy, s, tex, _depth_image(z), reliable)


def texture_reliable(surface: np.ndarray, valid: np.ndarray, stride: int, max_relative_jump: float = 0.03
                     ) -> np.ndarray:
    """(h, w) bool: grid pixels whose high-pass texture shows their own surface only.

    :func:`highpass_gray` subtracts a local mean 31 pixels wide. Within its reach of an
    outline (a depth jump) or a crease (:data:`CREASE_DEG`) the mean mixes surfaces that
    the light meets at other angles, so the "texture" there is a halo of the shading
    difference. Under a light that moves with the camera (a lamp beside the lens, a
    projector's flood) that difference, and so the halo's profile, changes from view to
    view: brightness constancy does not hold, and aligning the halos biases the poses (on
    an untextured part, the depth scale by +0.7 % and 5 mm of placement). Those pixels are
    left out of the texture terms; the depth terms see outlines and creases themselves.

    Parameters
    ----------
    surface : (h, w, 6) float64
        Points (camera frame, metres) and unit normals, as :attr:`DepthView.surface`.
    valid : (h, w) bool
        Depth and normal known.
    stride : int
        Grid pixel = ``stride`` full-size pixels.
    max_relative_jump : float
        Neighbours whose depths differ by more than this share of the depth: an outline.
    """
    import cv2  # start-up: OpenCV on first use

    z, n = surface[..., 2], surface[..., 3:]
    has = z > 0
    edge = np.zeros(z.shape, bool)
    cos_crease = math.cos(math.radians(CREASE_DEG))
    for a, b in (((slice(None), slice(1, None)), (slice(None), slice(None, -1))),
                 ((slice(1, None), slice(None)), (slice(None, -1), slice(None)))):
        jump = has[a] & has[b] & (np.abs(z[a] - z[b]) > max_relative_jump * np.maximum(z[a], z[b]))
        crease = valid[a] & valid[b] & (np.einsum("ijk,ijk->ij", n[a], n[b]) < cos_crease)
        edge[a] |= jump | crease
        edge[b] |= jump | crease
    # Reach: the local mean's half-width plus the anti-aliasing blur (sigma 0.8 stride).
    r = int(math.ceil(HIGHPASS_HALF_PX / stride)) + 1
    near = cv2.dilate(edge.astype(np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8)) > 0
    return ~near


def _depth_image(z: np.ndarray) -> np.ndarray:
    """(h, w, 3): depth blurred over valid pixels (sigma 1 grid pixel), and its gradients."""
    import cv2  # start-up: OpenCV on first use

    valid = (z > 0).astype(np.float32)
    zf = z.astype(np.float32)
    num = cv2.GaussianBlur(zf * valid, (5, 5), 1.0)
    den = cv2.GaussianBlur(valid, (5, 5), 1.0)
    zb = np.where(valid > 0, num / np.maximum(den, 1e-6), 0.0).astype(np.float32)
    # Gradients only where the 3 x 3 neighbourhood has depth (0 = no data is no edge).
    ok = cv2.erode(valid, np.ones((3, 3), np.uint8)) > 0
    gu = np.where(ok, cv2.Sobel(zb, cv2.CV_32F, 1, 0, ksize=3, scale=0.125), 0.0)
    gv = np.where(ok, cv2.Sobel(zb, cv2.CV_32F, 0, 1, ksize=3, scale=0.125), 0.0)
    return np.stack([zb, gu, gv], axis=-1).astype(np.float64)


def coarser(view: DepthView) -> DepthView:
    """The same view on a grid twice as coarse (every other grid pixel; texture anti-aliased).

    Pixel ``(i, j)`` of the result is pixel ``(2 i, 2 j)`` of ``view``.
    """
    import cv2  # start-up: OpenCV on first use

    surf = np.ascontiguousarray(view.surface[::2, ::2])
    valid = np.ascontiguousarray(view.valid[::2, ::2])
    tex = None
    if view.texture is not None:
        g = cv2.GaussianBlur(np.ascontiguousarray(view.texture[..., 0], dtype=np.float32), (5, 5), 0.8)[::2, ::2]
        g = np.ascontiguousarray(g)
        gu = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3, scale=0.125)
        gv = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3, scale=0.125)
        tex = np.stack([g, gu, gv], axis=-1).astype(np.float64)
    dimg = None
    if view.depth_image is not None:
        zc = view.depth_image[..., 0]
        valid_z = (zc > 0).astype(np.float32)
        num = cv2.GaussianBlur((zc * valid_z).astype(np.float32), (5, 5), 0.8)[::2, ::2]
        den = cv2.GaussianBlur(valid_z, (5, 5), 0.8)[::2, ::2]
        dimg = _depth_image(np.where(den > 0.5, num / np.maximum(den, 1e-6), 0.0).astype(np.float64))
    reliable = None if view.texture_reliable is None else np.ascontiguousarray(view.texture_reliable[::2, ::2])
    return DepthView(surf, valid, view.fx / 2, view.fy / 2, view.cx / 2, view.cy / 2, view.stride_px * 2, tex, dimg,
                     reliable)


def pyramid(view: DepthView, levels: int) -> list[DepthView]:
    """``[view, coarser(view), ...]``, ``levels`` long."""
    out = [view]
    while len(out) < levels:
        out.append(coarser(out[-1]))
    return out


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis of length 3 (numpy's np.cross is ~5x slower)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def sample_pixels(view: DepthView, n: int, rng: np.random.Generator, with_normal: bool = True) -> np.ndarray:
    """(M,) int64 flat indices of up to ``n`` pixels of ``view``, in raster order.

    ``with_normal``: only pixels with depth and a normal (``valid``); otherwise every
    pixel with depth.
    """
    mask = view.valid if with_normal else view.has_depth
    idx = np.flatnonzero(mask.ravel())
    if len(idx) > n:
        idx = np.sort(rng.choice(idx, size=n, replace=False))
    return idx


@dataclass(frozen=True, eq=False)
class Matches:
    """Correspondences from a source view to a target view (measured units, camera frames).

    Attributes
    ----------
    source_cam : (M, 3) float64
        Source points, source camera frame.
    target_cam : (M, 3) float64
        Matched target points (bilinear on the target's grid), target camera frame.
    target_normals : (M, 3) float64
        Unit normals there, target camera frame (0 where not ``geometric``).
    source_index : (M,) int64
        Flat grid index of each source sample.
    target_uv : (M, 2) float64
        Sub-pixel grid position of each match in the target view.
    geometric : (M,) bool
        Both surfaces have normals, facing alike, and the point lies within the gate of the
        target's plane: a point-to-plane residual applies. The others matched on depth
        only (texture residuals).
    inside : int
        Source samples that landed inside the target image in front of the camera on valid
        target depth (matched or not): the overlap's denominator.
    samples : int
        Source samples tried.
    """

    source_cam: np.ndarray
    target_cam: np.ndarray
    target_normals: np.ndarray
    source_index: np.ndarray
    target_uv: np.ndarray
    geometric: np.ndarray
    inside: int
    samples: int

    def __len__(self) -> int:
        return len(self.source_cam)

    def geometric_only(self) -> Matches:
        """The matches with a point-to-plane residual."""
        g = self.geometric
        return Matches(self.source_cam[g], self.target_cam[g], self.target_normals[g], self.source_index[g],
                       self.target_uv[g], g[g], self.inside, self.samples)


def bilinear(grid: np.ndarray, flat00: np.ndarray, w: int, fu: np.ndarray, fv: np.ndarray) -> np.ndarray:
    """Bilinear samples of an (h, w, C) grid at cells ``flat00`` (top-left) with fractions fu, fv.

    Returns
    -------
    (M, C) float64
    """
    a = grid.reshape(-1, grid.shape[-1])
    gu, gv = fu[:, None], fv[:, None]
    out = np.take(a, flat00, axis=0) * ((1.0 - gu) * (1.0 - gv))
    out += np.take(a, flat00 + 1, axis=0) * (gu * (1.0 - gv))
    out += np.take(a, flat00 + w, axis=0) * ((1.0 - gu) * gv)
    out += np.take(a, flat00 + w + 1, axis=0) * (gu * gv)
    return out


def bilinear_with_gradient(grid: np.ndarray, flat00: np.ndarray, w: int, fu: np.ndarray, fv: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bilinear samples of a (h, w) grid and the interpolant's own derivatives along u and v.

    The derivatives are those of the function being sampled (not a smoothed estimate such
    as a Sobel filter's): Gauss-Newton then converges to the optimum of the residuals it
    evaluates, rather than to a point biased by the mismatch (millimetres on a sharp texture).

    Returns
    -------
    value, d_du, d_dv : (M,) float64
    """
    a = grid.ravel()
    c00, c01 = np.take(a, flat00), np.take(a, flat00 + 1)
    c10, c11 = np.take(a, flat00 + w), np.take(a, flat00 + w + 1)
    top = c00 + (c01 - c00) * fu
    bot = c10 + (c11 - c10) * fu
    return top + (bot - top) * fv, (c01 - c00) * (1.0 - fv) + (c11 - c10) * fv, bot - top


def lookup(target: DepthView, p: np.ndarray, max_relative_jump: float = 0.03
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Project target-frame points into ``target``; bilinear surface point and normal there.

    Parameters
    ----------
    target : DepthView
    p : (M, 3) float64, target camera frame
    max_relative_jump : float
        The four grid pixels around a projection must have depth within this share of
        each other (not straddling a silhouette).

    Returns
    -------
    ok : (K,) int64
        Indices into ``p`` of the points in front, inside, on smooth target depth.
    q : (K, 3) float64
        Target point at the projection.
    n : (K, 3) float64
        Unit normal there (0 where a surrounding pixel has no normal).
    has_normal : (K,) bool
    uv : (K, 2) float64
        Sub-pixel grid position.
    """
    h, w = target.shape
    z = p[:, 2]
    front = z > 1e-3
    zs = np.where(front, z, 1.0)
    u = target.fx * p[:, 0] / zs + target.cx
    v = target.fy * p[:, 1] / zs + target.cy
    u0, v0 = np.floor(u), np.floor(v)
    inside = front & (u0 >= 0) & (u0 < w - 1) & (v0 >= 0) & (v0 < h - 1)
    f = np.where(inside, v0 * w + u0, 0).astype(np.int64)
    zt = target.surface[..., 2].ravel()
    corners = np.stack([zt[f], zt[f + 1], zt[f + w], zt[f + w + 1]])
    hi, lo = corners.max(axis=0), corners.min(axis=0)
    ok = np.flatnonzero(inside & (lo > 0) & (hi - lo < max_relative_jump * hi))
    s = bilinear(target.surface, f[ok], w, u[ok] - u0[ok], v[ok] - v0[ok])
    q, n = s[:, :3], s[:, 3:]
    val = target.valid.ravel()
    fo = f[ok]
    has_normal = val[fo] & val[fo + 1] & val[fo + w] & val[fo + w + 1]
    nn = np.sqrt(np.einsum("ij,ij->i", n, n))
    has_normal &= nn > 0.5
    n = np.where(has_normal[:, None], n / np.where(nn > 0, nn, 1.0)[:, None], 0.0)
    return ok, q, n, has_normal, np.column_stack([u[ok], v[ok]])


def associate(source: DepthView, target: DepthView, source2target: np.ndarray, sample_idx: np.ndarray,
              gate_m: float, scale: float = 1.0) -> Matches:
    """Projective data association of source samples into the target view.

    Parameters
    ----------
    source, target : DepthView
    source2target : (4, 4) float64
        Maps source camera coordinates (true metres) to target camera coordinates.
    sample_idx : (M,) int64
        Flat indices of source pixels (:func:`sample_pixels`).
    gate_m : float
        A match whose depth differs by more than twice this from the target's (occlusion,
        another surface) is not a match; a point-to-plane match must also lie within this
        of the target's plane; metres.
    scale : float
        True metres per measured metre (a depth-scale correction applied to both views).

    Returns
    -------
    Matches
        Measured (unscaled) coordinates; ``inside`` counts samples with target depth.
    """
    surf = source.surface.reshape(-1, 6)[sample_idx]
    a, na = surf[:, :3], surf[:, 3:]
    r, t = source2target[:3, :3], source2target[:3, 3]
    p = (a * scale) @ r.T + t
    ok, q, nq, has_n, uv = lookup(target, p)
    diff = p[ok] - q * scale
    near = np.abs(diff[:, 2]) < 2.0 * gate_m
    dist = np.abs(np.einsum("ij,ij->i", nq, diff))
    facing = np.einsum("ij,ij->i", na[ok] @ r.T, nq) > math.cos(math.radians(MAX_NORMAL_DEG))
    both = has_n & (np.einsum("ij,ij->i", na[ok], na[ok]) > 0.25)
    geometric = both & facing & (dist < gate_m)
    # Normals on both sides that disagree (another surface) are no match; without a normal
    # on one side (an outline, a bend) the depth agreement alone makes a texture match.
    keep = near & (geometric | ~both)
    k = ok[keep]
    return Matches(a[k], q[keep], nq[keep], sample_idx[k], uv[keep], geometric[keep], len(ok), len(sample_idx))


def point_to_plane(matches: Matches, source2target: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """(K,) float64 signed residuals ``n_t . (source2target @ (s a) - s q)`` of the geometric
    matches, metres."""
    m = matches.geometric_only()
    p = (m.source_cam * scale) @ source2target[:3, :3].T + source2target[:3, 3]
    return np.einsum("ij,ij->i", m.target_normals, p - m.target_cam * scale)


def predicted_overlap(cam2base: np.ndarray, views: list[DepthView], samples: int = 400,
                      gate_m: float = 0.02, rng: np.random.Generator | int | None = 0) -> np.ndarray:
    """Share of each view's surface that each other view sees, from the given poses.

    Parameters
    ----------
    cam2base : (N, 4, 4) float64
    views : list of N DepthView
    samples : int
        Source samples per view.
    gate_m : float
        Generous match gate (the poses may be off by millimetres).

    Returns
    -------
    (N, N) float64
        ``o[i, j]``: share of view i's samples that land on view j's surface (0 on the
        diagonal). Symmetrise with ``min(o, o.T)`` for a pair's overlap.
    """
    gen = np.random.default_rng(rng)
    n = len(views)
    out = np.zeros((n, n))
    base2cam = np.linalg.inv(cam2base)
    idx = [sample_pixels(v, samples, gen) for v in views]
    for i in range(n):
        if not len(idx[i]):
            continue
        for j in range(n):
            if i == j:
                continue
            m = associate(views[i], views[j], base2cam[j] @ cam2base[i], idx[i], gate_m)
            out[i, j] = len(m) / len(idx[i])
    return out


@dataclass(frozen=True)
class PairAgreement:
    """How well two views agree under the given poses.

    Attributes
    ----------
    source, target : int
        Frame indices (into the list of views given).
    overlap : float
        Share of source samples that land on the target's depth (inside its image, in front).
    agreement : float
        Share of those that match the target surface within the gate.
    median_residual_m, rms_residual_m : float
        Of the matched point-to-plane residuals (NaN without matches).
    texture_correlation : float or None
        Normalised cross-correlation of the two views' textures (lighting removed) at the
        matches: 0.7-0.9 where the same surface is seen, ~0.2 where a pose belongs to
        another view (geometry alone agrees anywhere on a flat table). None without colour.
    """

    source: int
    target: int
    overlap: float
    agreement: float
    median_residual_m: float
    rms_residual_m: float
    texture_correlation: float | None = None


#: Below this standard deviation (0..1 intensity, lighting removed) a view has no texture:
#: texture residuals and texture checks do not apply.
MIN_TEXTURE_STD = 0.008


def textured(view: DepthView) -> bool:
    """Whether a view has texture enough for texture terms and checks (:data:`MIN_TEXTURE_STD`)."""
    if view.texture is None:
        return False
    t = view.texture[..., 0][view.has_depth]
    return bool(t.size > 100 and float(np.std(t)) > MIN_TEXTURE_STD)


def texture_correlation(source: DepthView, target: DepthView, matches: Matches) -> float | None:
    """NCC of the source texture at its samples and the target texture at their matches."""
    if source.texture is None or target.texture is None or len(matches) < 10:
        return None
    h, w = target.shape
    u, v = matches.target_uv[:, 0], matches.target_uv[:, 1]
    u0 = np.clip(np.floor(u), 0, w - 2)
    v0 = np.clip(np.floor(v), 0, h - 2)
    b = bilinear(target.texture[..., :1], (v0 * w + u0).astype(np.int64), w, u - u0, v - v0)[:, 0]
    a = source.texture.reshape(-1, 3)[matches.source_index, 0]
    a, b = a - a.mean(), b - b.mean()
    den = float(np.sqrt((a @ a) * (b @ b)))
    return float(a @ b) / den if den > 0 else 0.0


def view_agreement(cam2base: np.ndarray, views: list[DepthView], pairs: list[tuple[int, int]],
                   gate_m: float = 0.01, samples: int = 2000, scale: float = 1.0,
                   rng: np.random.Generator | int | None = 0) -> list[PairAgreement]:
    """Agreement of each pair of views under ``cam2base`` (both directions pooled).

    Parameters
    ----------
    cam2base : (N, 4, 4) float64
    views : list of N DepthView
    pairs : list of (i, j)
    gate_m : float
        Match gate, metres: a few times the depth noise (a D415 at 0.5 m: ~0.4 mm RMS).
    samples : int
        Source samples per view.
    scale : float
        Depth-scale correction (true / measured).

    Returns
    -------
    list of PairAgreement, one per pair
    """
    gen = np.random.default_rng(rng)
    base2cam = np.linalg.inv(cam2base)
    idx: dict[int, np.ndarray] = {}
    out = []
    for i, j in pairs:
        res, corr, inside, total = [], [], 0, 0
        for a, b in ((i, j), (j, i)):
            if a not in idx:
                idx[a] = sample_pixels(views[a], samples, gen)
            s2t = base2cam[b] @ cam2base[a]
            m = associate(views[a], views[b], s2t, idx[a], gate_m, scale)
            res.append(point_to_plane(m, s2t, scale))
            c = texture_correlation(views[a], views[b], m)
            if c is not None:
                corr.append(c)
            inside += m.inside
            total += m.samples
        r = np.concatenate(res)
        out.append(PairAgreement(i, j, inside / total if total else 0.0, len(r) / inside if inside else 0.0,
                                 float(np.median(np.abs(r))) if len(r) else math.nan,
                                 float(np.sqrt(np.mean(r * r))) if len(r) else math.nan,
                                 float(np.mean(corr)) if corr else None))
    return out
