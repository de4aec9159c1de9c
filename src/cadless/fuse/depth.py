"""Depth-image clean-up before integration: flying pixels at depth edges.

Stereo depth cameras interpolate depth across silhouettes ("flying pixels"): points in
mid-air between a foreground edge and the background. A pixel whose depth jumps by more
than a threshold to one of its 4-neighbours lies on such an edge; it and a small band
around it are dropped (set to 0, "no data") before fusion. Surfaces are seen whole from
other views; the band only trims silhouettes.
"""

from __future__ import annotations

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
    d = depth.astype(np.float32)
    valid = d > 0
    edge = np.zeros(d.shape, bool)
    for axis in (0, 1):
        diff = np.abs(np.diff(d, axis=axis))
        both = valid[1:, :] & valid[:-1, :] if axis == 0 else valid[:, 1:] & valid[:, :-1]
        jumpy = (diff > jump) & both
        if axis == 0:
            edge[1:, :] |= jumpy
            edge[:-1, :] |= jumpy
        else:
            edge[:, 1:] |= jumpy
            edge[:, :-1] |= jumpy
    for _ in range(band_px):
        grown = edge.copy()
        grown[1:, :] |= edge[:-1, :]
        grown[:-1, :] |= edge[1:, :]
        grown[:, 1:] |= edge[:, :-1]
        grown[:, :-1] |= edge[:, 1:]
        edge = grown
    return edge
