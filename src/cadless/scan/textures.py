"""Surface textures and lighting of the simulated scenes (the texture and lighting families).

A :class:`TextureConfig` describes the albedo (linear reflectance, 0..1 per RGB channel)
of a surface as a function of surface coordinates ``(u, v)`` in metres; a
:class:`LightingConfig` describes the lights and the camera's colour response.
:func:`make_texture` turns a config into an evaluator ``albedo(u_m, v_m) -> (N, 3)``.

Kinds (``TextureConfig.kind``) and what they stand for:

==============  ========================================================================
``none``        uniform albedo: painted or bare metal, no photometric structure at all
``low_contrast`` band-limited noise of 2-6 % amplitude, correlation ``period_m``
                (5-20 mm): matte paint, plastic, dusty sheet metal
``checker``     a checkerboard of period ``period_m`` (two squares, 1-6 cm): tiles,
                printed targets; ``sharp`` square edges or a smooth (sinusoidal) pattern
``stripes``     parallel stripes of period ``period_m`` (1-6 cm): corrugated or woven
                surfaces, slats; ``sharp`` or smooth
``wood``        the procedural wood grain of the original cell (grain 4-9 mm apart,
                blotches, speckle); ``seed`` picks the pattern
``speckle``     band-limited random noise of correlation ``period_m`` (1-10 mm) and
                amplitude ``contrast``: granite, cast iron, cardboard, concrete
==============  ========================================================================

The periodic kinds are evaluated analytically; the noise kinds sample a periodic
(FFT-filtered) texture image, so they tile without seams on surfaces of any size.
Why hand-written: the procedural patterns are a few lines of numpy each, and no
maintained library renders them with the exact period and contrast a test can check.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from cadless.errors import ConfigError

TEXTURE_KINDS = ("none", "low_contrast", "checker", "stripes", "wood", "speckle")
#: The pattern seed of the original cell's wood table (kept so default scans do not change).
WOOD_SEED = 20240607
#: Albedo of the original cell's table (the mean colour of its wood).
WOOD_ALBEDO = (0.56, 0.47, 0.38)
#: Edge width of a ``sharp`` periodic pattern, metres (printed or tiled edges are sharp
#: to well below a pixel footprint of ~0.5 mm at the D415's working distance).
SHARP_EDGE_M = 0.0003
#: Texels per side of the tiled noise textures (speckle, low contrast).
NOISE_TEXELS = 1024


@dataclass(frozen=True)
class TextureConfig:
    """The albedo pattern (and finish) of one surface.

    Attributes
    ----------
    kind : str
        One of :data:`TEXTURE_KINDS`.
    albedo : (3,) float
        Mean linear RGB albedo, 0..1.
    contrast : float
        Relative amplitude of the pattern: albedo x (1 +- contrast) at its extremes
        (0..0.9). Ignored by ``none`` and ``wood`` (fixed grain contrast).
    period_m : float
        Metres. ``checker``/``stripes``: the period (a checker period holds two squares);
        ``speckle``/``low_contrast``: the correlation length of the noise.
    sharp : bool
        ``checker``/``stripes``: square edges (True) or a sinusoidal pattern (False).
    angle_rad : float
        Rotation of the pattern in the surface plane, radians.
    offset_m : (2,) float
        Shift of the pattern in the surface plane, metres.
    seed : int
        Pattern seed of the noise kinds and of ``wood``.
    specular : float
        Strength of a white Blinn-Phong highlight (0: matte; 0.1-0.4: brushed metal,
        glossy paint), added to the diffuse colour.
    shininess : float
        Blinn-Phong exponent (10: broad highlight, 100: tight).
    """

    kind: str = "wood"
    albedo: tuple[float, float, float] = WOOD_ALBEDO
    contrast: float = 0.3
    period_m: float = 0.03
    sharp: bool = True
    angle_rad: float = 0.0
    offset_m: tuple[float, float] = (0.0, 0.0)
    seed: int = WOOD_SEED
    specular: float = 0.0
    shininess: float = 40.0

    def __post_init__(self) -> None:
        if self.kind not in TEXTURE_KINDS:
            raise ConfigError(f"texture kind {self.kind!r}: expected one of {', '.join(TEXTURE_KINDS)}")
        if len(self.albedo) != 3 or not all(0.0 <= float(a) <= 1.0 for a in self.albedo):
            raise ConfigError(f"texture albedo: expected 3 numbers in 0..1, got {self.albedo!r}")
        checks = {"contrast": 0.0 <= self.contrast <= 0.9, "period_m": 0.0005 <= self.period_m <= 1.0,
                  "specular": 0.0 <= self.specular <= 1.0, "shininess": 1.0 <= self.shininess <= 1000.0,
                  "angle_rad": math.isfinite(self.angle_rad)}
        for name, ok in checks.items():
            if not ok:
                raise ConfigError(f"texture {name}: out of range, got {getattr(self, name)!r}")
        if len(self.offset_m) != 2 or not all(math.isfinite(float(c)) for c in self.offset_m):
            raise ConfigError(f"texture offset_m: expected 2 finite numbers, got {self.offset_m!r}")

    def to_json(self) -> dict[str, Any]:
        """Every field by name (tuples as lists)."""
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v) for f in fields(self)}


@dataclass(frozen=True)
class LightingConfig:
    """Lights and the camera's colour response.

    ``colour = 255 * (albedo * shade + highlight) * gain + noise``, with
    ``shade = ambient + diffuse * cos(lens light) + room_diffuse * cos(room light)``
    (Lambertian, no cast shadows) and a per-frame ``gain``.

    Attributes
    ----------
    ambient : float
        Light that reaches every surface equally (0.1-0.5).
    diffuse : float
        Strength of the light beside the lens (ring light or the projector's flood).
    lens_light_cam_m : (3,) float, metres, camera optical frame
        Where the lens light sits (the original cell: 30 mm above the lens).
    room_light_base_m : (3,) float or None, metres, base frame
        A point light fixed in the cell (a ceiling lamp); None: no room light.
    room_diffuse : float
        Strength of the room light.
    colour_noise_dn : float
        Per-pixel Gaussian noise on each colour channel, 8-bit levels (RMS); a D415's
        colour camera shows ~1-2 levels in good light, a Kinect's 2-4.
    exposure_jitter : float
        Per-frame gain drawn uniformly in ``[1 - j, 1 + j]`` (auto exposure and white
        balance drifting between frames; 0-0.06).
    """

    ambient: float = 0.3
    diffuse: float = 0.7
    lens_light_cam_m: tuple[float, float, float] = (0.0, -0.03, 0.0)
    room_light_base_m: tuple[float, float, float] | None = None
    room_diffuse: float = 0.0
    colour_noise_dn: float = 0.0
    exposure_jitter: float = 0.0

    def __post_init__(self) -> None:
        checks = {"ambient": 0.0 <= self.ambient <= 1.0, "diffuse": 0.0 <= self.diffuse <= 1.5,
                  "room_diffuse": 0.0 <= self.room_diffuse <= 1.5,
                  "colour_noise_dn": 0.0 <= self.colour_noise_dn <= 30.0,
                  "exposure_jitter": 0.0 <= self.exposure_jitter <= 0.5}
        for name, ok in checks.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not ok:
                raise ConfigError(f"lighting {name}: out of range, got {v!r}")
        for name in ("lens_light_cam_m", "room_light_base_m"):
            v = getattr(self, name)
            if v is not None and (len(v) != 3 or not all(math.isfinite(float(c)) for c in v)):
                raise ConfigError(f"lighting {name}: expected (x, y, z) metres, got {v!r}")

    def to_json(self) -> dict[str, Any]:
        """Every field by name (tuples as lists)."""
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v) for f in fields(self)}


#: An albedo evaluator: surface coordinates (u, v) in metres, (N,) float32 each, and
#: optionally the footprint of a pixel on the surface, (N,) float32 metres (None: point
#: samples), to (N, 3) float32 albedo. With a footprint the pattern is band-limited to it
#: (what a camera pixel integrates), so fine patterns seen from afar do not alias.
Albedo = Callable[..., np.ndarray]


@functools.lru_cache(maxsize=4)
def wood_image(seed: int, albedo: tuple[float, float, float], size_m: tuple[float, float],
               texel_m: float) -> np.ndarray:
    """(H, W, 3) float32 albedo of a wood panel of ``size_m`` at ``texel_m`` per texel.

    The original cell's table texture (``seed`` :data:`WOOD_SEED`, its size and 0.5 mm
    texels): grain along x whose spacing wanders between ~4 and ~9 mm, blotches and a
    fine speckle. Read-only (cached).
    """
    import cv2  # start-up: OpenCV on first use

    rng = np.random.default_rng(seed)
    w = int(round(size_m[0] / texel_m))
    h = int(round(size_m[1] / texel_m))

    def value_noise(cell_m: float) -> np.ndarray:
        gw, gh = max(2, int(size_m[0] / cell_m) + 2), max(2, int(size_m[1] / cell_m) + 2)
        grid = rng.standard_normal((gh, gw)).astype(np.float32)
        return cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)

    x = (np.arange(w, dtype=np.float32) * texel_m)[None, :]
    y = (np.arange(h, dtype=np.float32) * texel_m)[:, None]
    warp = value_noise(0.06) * 0.012 + value_noise(0.02) * 0.003
    period = 0.0065 * (1.0 + 0.25 * value_noise(0.15))
    grain = 0.5 + 0.5 * np.sin(2.0 * np.pi * (y + warp + 0.004 * np.sin(x * 9.0)) / period)
    grain = grain ** 3  # dark thin late-wood lines on light early wood
    blotch = value_noise(0.04)
    speckle = value_noise(0.0015)
    shade = 0.78 + 0.22 * (1.0 - grain) + 0.06 * blotch + 0.07 * speckle
    tex = np.asarray(albedo, dtype=np.float32)[None, None, :] * shade[..., None]
    tex[..., 0] *= 1.0 + 0.03 * blotch  # a slight hue variation
    out = np.clip(tex, 0.0, 1.0).astype(np.float32)
    out.setflags(write=False)
    return out


@functools.lru_cache(maxsize=8)
def noise_tile(seed: int, correlation_texels: float) -> np.ndarray:
    """(T, T) float32 periodic Gaussian noise of unit RMS and the given correlation length.

    White noise filtered by a Gaussian in the frequency domain (so it tiles seamlessly),
    :data:`NOISE_TEXELS` per side. Read-only (cached).
    """
    n = NOISE_TEXELS
    white = np.random.default_rng(seed).standard_normal((n, n))
    f = np.fft.fftfreq(n)
    sigma_f = 1.0 / (2.0 * math.pi * max(correlation_texels, 0.5))
    kernel = np.exp(-0.5 * (f[:, None] ** 2 + f[None, :] ** 2) / sigma_f ** 2)
    field = np.fft.ifft2(np.fft.fft2(white) * kernel).real
    field /= max(float(field.std()), 1e-12)
    out = field.astype(np.float32)
    out.setflags(write=False)
    return out


def _remap(image: np.ndarray, u: np.ndarray, v: np.ndarray, border: int) -> np.ndarray:
    """Bilinear samples of ``image`` at texel coordinates (u, v), any number of points.

    OpenCV's remap limits each side of the map to 32767, so long 1-D maps are folded into
    rows of 1024 (the samples do not depend on the layout).
    """
    import cv2  # start-up: OpenCV on first use

    n = len(u)
    if n == 0:
        return np.zeros((0,) + image.shape[2:], dtype=np.float32)
    width = 1024
    rows = -(-n // width)
    pad = rows * width - n
    mu = np.concatenate([u, np.zeros(pad, dtype=np.float32)]).reshape(rows, width)
    mv = np.concatenate([v, np.zeros(pad, dtype=np.float32)]).reshape(rows, width)
    out = cv2.remap(image, mu, mv, cv2.INTER_LINEAR, borderMode=border)
    return out.reshape((rows * width,) + image.shape[2:])[:n]


@dataclass(frozen=True, eq=False)
class _Image:
    """A texture image and whether it tiles (hashable by identity for the pyramid cache)."""

    array: np.ndarray
    wrap: bool


@functools.lru_cache(maxsize=16)
def _pyramid(image: _Image) -> tuple[np.ndarray, ...]:
    """Image pyramid (each level half the size, Gaussian-filtered) of a cached texture."""
    import cv2  # start-up: OpenCV on first use

    levels = [image.array]
    while min(levels[-1].shape[:2]) > 16 and len(levels) < 10:
        levels.append(cv2.pyrDown(levels[-1], borderType=cv2.BORDER_WRAP if image.wrap else cv2.BORDER_REFLECT))
    return tuple(levels)


def _sample(image: _Image, tu: np.ndarray, tv: np.ndarray, footprint_texels: np.ndarray | None,
            border: int) -> np.ndarray:
    """Samples at texel coordinates, trilinear between pyramid levels when a footprint is given."""
    if footprint_texels is None:
        return _remap(image.array, tu, tv, border)
    levels = _pyramid(image)
    lod = np.clip(np.log2(np.maximum(footprint_texels, np.float32(1e-6))), 0.0, len(levels) - 1.001)
    base = np.floor(lod).astype(np.int64)
    frac = (lod - base).astype(np.float32)
    out = np.empty((len(tu),) + image.array.shape[2:], dtype=np.float32)
    for level in np.unique(base):
        idx = np.flatnonzero(base == level)
        lo = _remap(levels[level], tu[idx] / np.float32(2 ** level), tv[idx] / np.float32(2 ** level), border)
        hi = _remap(levels[level + 1], tu[idx] / np.float32(2 ** (level + 1)), tv[idx] / np.float32(2 ** (level + 1)),
                    border)
        f = frac[idx].reshape((-1,) + (1,) * (lo.ndim - 1))
        out[idx] = lo + f * (hi - lo)
    return out


def _wave(phase: np.ndarray, sharp: bool, period_m: float, footprint_m: np.ndarray | None) -> np.ndarray:
    """A periodic wave in [-1, 1] of ``phase`` (cycles): sinusoid or square with soft edges.

    With a footprint the wave is band-limited to it: edges at least half a footprint wide,
    and the amplitude multiplied by ``sinc(footprint / period)`` (a pixel-wide box filter),
    zero once a pixel covers a whole period.
    """
    s = np.sin(np.float32(2.0 * math.pi) * phase)
    if footprint_m is None:
        edge = np.float32(SHARP_EDGE_M)
    else:
        edge = np.maximum(np.float32(SHARP_EDGE_M), np.float32(0.5) * footprint_m)
    if sharp:
        s = np.tanh(np.float32(period_m / (2.0 * math.pi)) / edge * s)
    if footprint_m is not None:
        ratio = np.minimum(footprint_m / np.float32(period_m), np.float32(1.0))
        s = s * np.sinc(ratio).astype(np.float32)
    return s


def make_texture(cfg: TextureConfig) -> Albedo:
    """The albedo evaluator of ``cfg``.

    Returns
    -------
    callable
        ``albedo(u_m, v_m, footprint_m=None)``: (N,) float32 surface coordinates in
        metres (and pixel footprints in metres) to (N, 3) float32 linear albedo in 0..1.
    """
    base = np.asarray(cfg.albedo, dtype=np.float32)
    c, s = math.cos(cfg.angle_rad), math.sin(cfg.angle_rad)
    ox, oy = (float(o) for o in cfg.offset_m)

    def rotated(u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        uu, vv = u + np.float32(ox), v + np.float32(oy)
        return np.float32(c) * uu + np.float32(s) * vv, np.float32(-s) * uu + np.float32(c) * vv

    def scaled(pattern: np.ndarray) -> np.ndarray:
        gain = 1.0 + np.float32(cfg.contrast) * pattern
        return np.clip(base[None, :] * gain[:, None], 0.0, 1.0).astype(np.float32)

    if cfg.kind == "none":
        return lambda u, v, footprint_m=None: np.broadcast_to(base, (len(u), 3)).copy()
    if cfg.kind in ("checker", "stripes"):
        def periodic(u: np.ndarray, v: np.ndarray, footprint_m: np.ndarray | None = None) -> np.ndarray:
            ru, rv = rotated(u, v)
            p = np.float32(cfg.period_m)
            pattern = _wave(ru / p, cfg.sharp, cfg.period_m, footprint_m)
            if cfg.kind == "checker":
                pattern = pattern * _wave(rv / p, cfg.sharp, cfg.period_m, footprint_m)
            return scaled(pattern)
        return periodic
    if cfg.kind in ("speckle", "low_contrast"):
        texel = cfg.period_m / 4.0  # four texels per correlation length
        tile = _noise_image(int(cfg.seed))

        def noisy(u: np.ndarray, v: np.ndarray, footprint_m: np.ndarray | None = None) -> np.ndarray:
            import cv2  # start-up: OpenCV on first use

            ru, rv = rotated(u, v)
            tu = np.mod(ru / np.float32(texel), NOISE_TEXELS).astype(np.float32)
            tv = np.mod(rv / np.float32(texel), NOISE_TEXELS).astype(np.float32)
            fp = None if footprint_m is None else footprint_m / np.float32(texel)
            pattern = np.clip(_sample(tile, tu, tv, fp, cv2.BORDER_WRAP) / np.float32(2.5), -1.0, 1.0)
            return scaled(pattern)
        return noisy
    return wood_texture(cfg)


@functools.lru_cache(maxsize=8)
def _noise_image(seed: int) -> _Image:
    return _Image(noise_tile(seed, 4.0), wrap=True)


@functools.lru_cache(maxsize=8)
def _wood(seed: int, albedo: tuple[float, float, float], size_m: tuple[float, float], texel_m: float) -> _Image:
    return _Image(wood_image(seed, albedo, size_m, texel_m), wrap=False)


def wood_texture(cfg: TextureConfig, size_m: tuple[float, float] = (1.2, 0.8), texel_m: float = 0.0005,
                 scale: float = 1.0, tile: bool = True) -> Albedo:
    """Albedo of the wood pattern over a panel of ``size_m``, ``(u, v)`` from its corner.

    ``scale`` stretches the grain (4: the original cell's floor); ``tile`` repeats the
    panel beyond its size (else the edge texels are mirrored, as on the original table);
    ``cfg.offset_m`` shifts the pattern (the rotation is not used).
    """
    import cv2  # start-up: OpenCV on first use

    image = _wood(int(cfg.seed), tuple(float(a) for a in cfg.albedo), tuple(size_m), float(texel_m))
    th, tw = image.array.shape[:2]
    inv = np.float32(texel_m)

    ox, oy = (np.float32(o) for o in cfg.offset_m)

    def wood(u: np.ndarray, v: np.ndarray, footprint_m: np.ndarray | None = None) -> np.ndarray:
        if ox or oy:
            u, v = u + ox, v + oy
        tu, tv = u / inv, v / inv
        if scale != 1.0:
            tu, tv = tu / scale, tv / scale
        if tile:
            tu, tv = np.mod(tu, tw - 1), np.mod(tv, th - 1)
        fp = None if footprint_m is None else footprint_m / (inv * np.float32(scale))
        return _sample(image, tu, tv, fp, cv2.BORDER_REFLECT)
    return wood
