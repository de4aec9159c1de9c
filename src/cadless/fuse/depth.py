"""Depth-image clean-up before integration: flying pixels at depth edges.

Stereo depth cameras interpolate depth across silhouettes ("flying pixels"): points in
mid-air between a foreground edge and the background. A pixel whose depth jumps by more
than a threshold to one of its 4-neighbours lies on such an edge; it and a small band
around it are dropped (set to 0, "no data") before fusion. Surfaces are seen whole from
other views; the band only trims silhouettes. The threshold is either absolute
(:func:`depth_edge_mask`) or relative to depth, from the pixel pitch and the sensor's
noise model (:func:`relative_jump_mask`, the default: an absolute one cannot serve a part
at 0.5 m and a room at 3 m).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np


def depth_edge_mask(depth: np.ndarray, jump: float, band_px: int = 1) -> np.ndarray:
    """(H, W) bool: pixels on or within ``band_px`` of a depth jump larger than ``jump``.

    Parameters
    ----------
    depth : (H, W) uint16 or float
        Depth image in any unit; 0 = no data (a jump to a pixel with no data is no jump).
    jump : float
        Threshold, in the image's units.
    band_px : int
        Half-width of the dropped band around each jump, pixels.

    Returns
    -------
    (H, W) bool
    """
    return _pair_edges(depth.astype(np.float32), lambda a, b: np.abs(a - b) > jump, band_px)


def relative_jump_mask(depth: np.ndarray, depth_scale: float, fx_px: float, noise_m_per_m2: float,
                       max_incidence_deg: float = 75.0, band_px: int = 1, k_sigma: float = 4.0) -> np.ndarray:
    """(H, W) bool: pixels at a depth jump larger than a continuous surface can make.

    Two neighbouring pixels at depth ``z`` look along rays ``z / f_px`` apart on the
    surface; a continuous surface seen at incidence ``theta`` puts them ``z tan(theta) /
    f_px`` apart in depth. Their noise differs by ``sqrt(2) sigma(z)`` RMS, with
    ``sigma(z) = noise_m_per_m2 z**2``. A jump larger than::

        z tan(max_incidence) / f_px + k_sigma sqrt(2) sigma(z) + one depth unit

    (``z`` the mean of the pair) is a silhouette: the pixels there are flying pixels or
    mixed foreground and background. At 0.5 m on a D415 (1280x720) this is 4.2 mm; at
    2 m on a Kinect (640x480) about 4 cm, where an absolute 8 mm would cut most of a
    room's ordinary surfaces.

    Parameters
    ----------
    depth : (H, W) uint16 or float
        Depth image in scan units (metres = value / depth_scale); 0 = no data.
    depth_scale : float
        Units per metre.
    fx_px : float
        Focal length of the image, pixels (the pixel pitch is ``z / fx_px``).
    noise_m_per_m2 : float
        Depth noise coefficient, metres per square metre of depth.
    max_incidence_deg : float
        Steepest incidence still taken as a continuous surface (sensors return no depth
        beyond about 75-80 degrees).
    band_px : int
        Half-width of the dropped band around each jump, pixels.
    k_sigma : float
        Noise margin, in standard deviations of the difference of two pixels.

    Returns
    -------
    (H, W) bool
    """
    slope = np.float32(math.tan(math.radians(max_incidence_deg)) / fx_px)   # per unit of depth
    quad = np.float32(k_sigma * math.sqrt(2.0) * noise_m_per_m2 / depth_scale)  # per unit^2

    def is_jump(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        zm = 0.5 * (a + b)
        return np.abs(a - b) > zm * slope + zm * zm * quad + 1.0

    return _pair_edges(depth.astype(np.float32), is_jump, band_px)


def _pair_edges(d: np.ndarray, is_jump: Callable[[np.ndarray, np.ndarray], np.ndarray], band_px: int) -> np.ndarray:
    """(H, W) bool: both pixels of every pair of neighbours (rows, then columns) that both
    have depth and ``is_jump(next, previous)`` says differ too much, grown by ``band_px``."""
    valid = d > 0
    edge = np.zeros(d.shape, bool)
    for axis in (0, 1):
        a, b = (d[1:, :], d[:-1, :]) if axis == 0 else (d[:, 1:], d[:, :-1])
        both = valid[1:, :] & valid[:-1, :] if axis == 0 else valid[:, 1:] & valid[:, :-1]
        jumpy = is_jump(a, b) & both
        if axis == 0:
            edge[1:, :] |= jumpy
            edge[:-1, :] |= jumpy
        else:
            edge[:, 1:] |= jumpy
            edge[:, :-1] |= jumpy
    return _grow(edge, band_px)


def _grow(edge: np.ndarray, band_px: int) -> np.ndarray:
    for _ in range(band_px):
        grown = edge.copy()
        grown[1:, :] |= edge[:-1, :]
        grown[:-1, :] |= edge[1:, :]
        grown[:, 1:] |= edge[:, :-1]
        grown[:, :-1] |= edge[:, 1:]
        edge = grown
    return edge
