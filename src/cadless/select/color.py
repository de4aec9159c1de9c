"""sRGB -> CIELAB and the CIE76 colour difference (Delta E), for the ``color`` area mode.

Colours of the reconstruction are sRGB in [0, 1] (as the camera delivers them). Delta E in
CIELAB follows perceived difference far better than a distance in RGB: a Delta E of about
2 is just noticeable, 10 to 20 is "the same paint under different light".
"""

from __future__ import annotations

import numpy as np

#: sRGB (linear) -> XYZ, D65 white.
_RGB2XYZ = np.array([[0.4124564, 0.3575761, 0.1804375],
                     [0.2126729, 0.7151522, 0.0721750],
                     [0.0193339, 0.1191920, 0.9503041]])
_WHITE_D65 = np.array([0.95047, 1.0, 1.08883])


def srgb_to_lab(rgb: np.ndarray) -> np.ndarray:
    """CIELAB (D65) of sRGB colours.

    Parameters
    ----------
    rgb : (..., 3) float, sRGB in [0, 1]

    Returns
    -------
    (..., 3) float64
        L* in [0, 100], a*, b*.
    """
    c = np.clip(np.asarray(rgb, dtype=np.float64), 0.0, 1.0)
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    xyz = lin @ _RGB2XYZ.T / _WHITE_D65
    eps, kappa = 216 / 24389, 24389 / 27
    f = np.where(xyz > eps, np.cbrt(xyz), (kappa * xyz + 16) / 116)
    return np.stack([116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]), 200 * (f[..., 1] - f[..., 2])], axis=-1)


def delta_e(lab_a: np.ndarray, lab_b: np.ndarray) -> np.ndarray:
    """CIE76 colour difference: Euclidean distance in CIELAB, (...,)."""
    return np.linalg.norm(np.asarray(lab_a) - np.asarray(lab_b), axis=-1)
