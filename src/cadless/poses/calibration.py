"""Self-calibration of the hand-eye and the depth scale from the scan's own views.

Robot poses carry the calibration's error into every view: ``cam2base_i = flange2base_i
@ cam2flange``, so a hand-eye error moves each view by the same amount *in the flange
frame*, which is a different direction in the base frame for every view, and a depth-scale
bias stretches each view about its own camera. The views then disagree. One corrected
``cam2flange`` and one depth scale shared by all frames fit that physics; the views'
disagreement measures how well they do.

Method: a maximum-a-posteriori bundle adjustment over all views, not pairwise
``X A = B X``:

- every pair of views that overlaps enough under the robot poses (predicted overlap, not
  the angle between them: top-to-side pairs included), on subsampled depth and texture;
- residuals between each such pair (:mod:`cadless.poses.consistency`): projective
  point-to-plane distances and texture differences (intensity with the lighting removed),
  with ``cam2base_i = flange2base_i @ N_i @ C @ cam2flange_reported`` and the depth scaled
  by ``s``. ``C`` (6 DoF, flange frame) and ``log s`` are shared by all frames; ``N_i`` is
  frame i's robot pose error;
- priors: the reported calibration with its stated uncertainty (``prior_*``) on ``C`` and
  ``s``, the robot's pose repeatability (``robot_*``) on every ``N_i``; Gauss-Newton with
  Cauchy weights, re-associated every iteration with a shrinking gate;
- observability: the posterior covariance of ``(C, s)`` against the prior, per direction
  (generalised eigenvectors, in units where every parameter moves surface points by one
  metre: rotations times the lever to the surface, the depth scale times the depth). A
  direction the views do not constrain keeps the prior (the reported value) by itself; it
  is named ("translation along flange z", "depth scale with translation along the optical
  axis") with the view that would fix it. Views on one ring at one height rotate about
  one axis and leave the translation along it free; views at one distance from the aim
  point leave the depth scale and the translation along the optical axis free together.

A correction far beyond the prior's stated uncertainty, or one that does not make the views
agree better, is refused (the robot poses are kept and the reason is given).

Hand-written on numpy: Open3D's multi-way registration optimises free poses (no shared
hand-eye, no depth scale, no robot prior), and a generic solver (scipy's least_squares)
would need a dense Jacobian of ~10^5 x 100 with robust re-association around it; the
normal equations here are small (7 + 6 per frame) and assembled per pair.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cadless.geometry import invert_transform, make_transform, matrix_to_rotvec, rotvec_to_matrix
from cadless.poses.consistency import (
    DepthView,
    Matches,
    associate,
    bilinear,
    cross3,
    predicted_overlap,
    sample_pixels,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CalibrationConfig:
    """Settings of the self-calibration (SI units).

    Attributes
    ----------
    max_frames : int
        At most this many frames take part (spread over the scan by pose); the result
        applies to all.
    samples_per_view : int
        Depth samples per view and pair direction.
    min_overlap : float
        Pairs whose views share less than this (predicted from the robot poses) are not used.
    max_pairs : int
    iterations : int
        Re-associations (outer iterations).
    inner_iterations : int
        Gauss-Newton steps per association.
    gate_start_m, gate_min_m : float
        Association gate of the first iteration and its floor; in between it follows
        ``gate_sigmas`` times the robust residual scale.
    gate_sigmas : float
    photometric_weight : float
        Weight of the texture residuals against the geometric ones (each over its own
        robust scale); 0 uses geometry only.
    estimate_depth_scale : bool
    prior_translation_m, prior_rotation_deg, prior_depth_scale : float
        Stated uncertainty (one sigma, per axis) of the reported calibration: a hand-eye
        calibration by a standard procedure is good to about a millimetre and a few tenths
        of a degree; a stereo camera's depth scale to a few tenths of a percent.
    prior_limit_sigmas : float
        A correction beyond this many sigma of the prior is not credible: refused.
    robot_translation_m, robot_rotation_deg : float
        RMS error of one reported flange pose relative to the others of the scan (a UR
        e-Series: about 0.1 mm / 0.01 deg): the prior of the per-frame corrections.
    refine_frames : bool
        Apply the per-frame corrections to the poses too (they are always estimated: the
        robot noise must not leak into the calibration).
    effective_samples_per_pair : int
        Residuals of one pair are not independent (neighbouring samples share the
        smoothed depth and the texture); the data count this many independent samples per
        pair direction.
    geometric_floor : float
        Smallest residual scale of the point-to-plane terms, as a share of the depth
        (0.1 mm at 0.5 m): a depth camera's systematic errors (a D415's non-linearity and
        lens model, about 0.1 % of the depth) are not averaged away by more samples.
    photometric_floor : float
        Smallest residual scale of the texture terms (intensity, 0..1 with the lighting
        removed): shading and exposure differ between views.
    observable_ratio : float
        A direction is observable when its posterior uncertainty is below this share of
        the prior's.
    min_improvement : float
        The correction must lower the robust RMS disagreement by at least this share (or
        be smaller than the observable tolerance); otherwise it is not applied.
    """

    max_frames: int = 16
    samples_per_view: int = 2000
    min_overlap: float = 0.15
    max_pairs: int = 40
    iterations: int = 4
    inner_iterations: int = 2
    gate_start_m: float = 0.01
    gate_min_m: float = 0.0015
    gate_sigmas: float = 4.0
    photometric_weight: float = 1.0
    estimate_depth_scale: bool = True
    prior_translation_m: float = 0.001
    prior_rotation_deg: float = 0.2
    prior_depth_scale: float = 0.005
    prior_limit_sigmas: float = 5.0
    robot_translation_m: float = 0.0001
    robot_rotation_deg: float = 0.01
    refine_frames: bool = True
    effective_samples_per_pair: int = 200
    geometric_floor: float = 2e-4
    photometric_floor: float = 0.01
    observable_ratio: float = 0.5
    min_improvement: float = 0.0


@dataclass(frozen=True, eq=False)
class Observability:
    """Which combinations of (hand-eye, depth scale) the views pin down.

    Attributes
    ----------
    directions : (7, 7) float64
        Columns: unit directions in normalised units (metres of surface motion per unit),
        from best to worst constrained relative to the prior.
    std_m : (7,) float64
        Posterior uncertainty along each direction, metres of surface motion.
    prior_std_m : (7,) float64
        The prior's uncertainty along each direction.
    observable : (7,) bool
        ``std_m < observable_ratio * prior_std_m``.
    names : list of str
        Plain words for each unobservable direction.
    scales : (7,) float64
        Normalisation: metres of surface motion per parameter unit (lever, 1, depth).
    """

    directions: np.ndarray
    std_m: np.ndarray
    prior_std_m: np.ndarray
    observable: np.ndarray
    names: list[str]
    scales: np.ndarray

    @property
    def n_observable(self) -> int:
        return int(self.observable.sum())


@dataclass(frozen=True, eq=False)
class CalibrationResult:
    """Outcome of :func:`self_calibrate`.

    Attributes
    ----------
    cam2flange : (4, 4) float64
        Estimated hand-eye (the reported one where nothing was observable).
    depth_scale_factor : float
        Measured / true depth (``1 + bias``).
    correction_flange : (4, 4) float64
        ``cam2flange = correction_flange @ cam2flange_reported``.
    frame_corrections : (N, 4, 4) float64
        Per frame ``N_i`` (``flange2base_refined = flange2base_i @ N_i``), identity for
        frames without depth.
    observability : Observability
    applied : bool
        Whether the estimate should be used (consistent, credible, something observable).
    reason : str
        Why not, when not applied.
    info : dict
        JSON-ready details: pairs, residuals before/after, iterations.
    """

    cam2flange: np.ndarray
    depth_scale_factor: float
    correction_flange: np.ndarray
    frame_corrections: np.ndarray
    observability: Observability
    applied: bool
    reason: str
    info: dict[str, Any] = field(default_factory=dict)

    def observable_correction(self) -> tuple[float, float, float]:
        """The part of the correction the views pin down: (metres, degrees, depth-scale bias).

        The correction split along the observability directions, keeping the observable
        ones; what remains along weakly observed directions is not evidence of a bad
        calibration (it is the prior's own uncertainty there).
        """
        obs = self.observability
        c = np.concatenate([matrix_to_rotvec(self.correction_flange[:3, :3]), self.correction_flange[:3, 3],
                            [-math.log(self.depth_scale_factor)]]) * obs.scales
        coef = np.linalg.solve(obs.directions, c)
        part = (obs.directions[:, obs.observable] @ coef[obs.observable]) / obs.scales
        return (float(np.linalg.norm(part[3:6])), math.degrees(float(np.linalg.norm(part[:3]))),
                math.exp(-float(part[6])) - 1.0)


# ------------------------------------------------------------------------------ selection


def select_frames(cam2base: np.ndarray, has_depth: np.ndarray, depth_m: float, max_frames: int) -> list[int]:
    """Up to ``max_frames`` frames with depth, spread by pose (farthest-point sampling).

    Parameters
    ----------
    cam2base : (N, 4, 4) float64
    has_depth : (N,) bool
    depth_m : float
        Typical distance to the surface: the distance between two camera poses is their
        centres' distance plus the angle between their optical axes times this.
    max_frames : int

    Returns
    -------
    list of int, sorted
    """
    cand = [int(i) for i in np.flatnonzero(has_depth)]
    if len(cand) <= max_frames:
        return cand
    c = cam2base[cand, :3, 3]
    z = cam2base[cand, :3, 2]

    def dist(k: int) -> np.ndarray:
        ang = np.arccos(np.clip(z @ z[k], -1.0, 1.0))
        return np.linalg.norm(c - c[k], axis=1) + depth_m * ang

    chosen = [0]
    d = dist(0)
    while len(chosen) < max_frames:
        k = int(np.argmax(d))
        chosen.append(k)
        d = np.minimum(d, dist(k))
    return sorted(cand[k] for k in chosen)


def select_pairs(overlap: np.ndarray, min_overlap: float, max_pairs: int) -> list[tuple[int, int]]:
    """Pairs ``(i, j)``, ``i < j``, by overlap: every frame's best partners first, then the rest.

    Parameters
    ----------
    overlap : (N, N) float64
        :func:`predicted_overlap` (asymmetric; a pair's overlap is the smaller direction).
    """
    sym = np.minimum(overlap, overlap.T)
    n = len(sym)
    cands = sorted(((sym[i, j], i, j) for i in range(n) for j in range(i + 1, n) if sym[i, j] >= min_overlap),
                   reverse=True)
    picked: list[tuple[int, int]] = []
    degree = np.zeros(n, int)
    # First make every frame take part (its best partner), then fill by overlap.
    for o, i, j in cands:
        if len(picked) < max_pairs and (degree[i] == 0 or degree[j] == 0):
            picked.append((i, j))
            degree[i] += 1
            degree[j] += 1
    for o, i, j in cands:
        if len(picked) >= max_pairs:
            break
        if (i, j) not in picked:
            picked.append((i, j))
    return sorted(picked)



# ------------------------------------------------------------------------------ the solver


@dataclass
class _Problem:
    """The fixed part of the problem: views, robot poses, pairs and samples."""

    flange2base: np.ndarray          # (N, 4, 4) of the frames taking part
    views: list[DepthView]
    pairs: list[tuple[int, int]]     # indices into ``views``
    samples: list[np.ndarray]        # per view
    cfg: CalibrationConfig
    scales: np.ndarray               # (7,) metres of surface motion per parameter unit

    @property
    def photometric(self) -> bool:
        return self.cfg.photometric_weight > 0 and all(v.texture is not None for v in self.views)

    @property
    def prior_std(self) -> np.ndarray:
        """(7 + 6N,) prior sigmas of the normalised state (calibration, then each frame)."""
        c, lev = self.cfg, self.scales[0]
        cal = [math.radians(c.prior_rotation_deg) * lev] * 3 + [c.prior_translation_m] * 3 + \
              [c.prior_depth_scale * self.scales[6] if c.estimate_depth_scale else 1e-12]
        frame = [math.radians(c.robot_rotation_deg) / math.sqrt(3) * lev] * 3 + \
                [c.robot_translation_m / math.sqrt(3)] * 3
        return np.array(cal + frame * len(self.views))


@dataclass
class _State:
    """Current estimate: the shared correction and the per-frame pose corrections."""

    rotvec: np.ndarray          # (3,) rad, flange frame (left of the reported hand-eye)
    translation: np.ndarray     # (3,) m
    log_scale: float            # log(true / measured depth)
    frames: np.ndarray          # (N, 4, 4): flange2base_refined = flange2base @ frames[i]

    def cam2flange(self, reported: np.ndarray) -> np.ndarray:
        return make_transform(rotvec_to_matrix(self.rotvec), self.translation) @ reported

    def normalised(self, scales: np.ndarray) -> np.ndarray:
        cal = np.concatenate([self.rotvec, self.translation, [self.log_scale]]) * scales
        fr = [np.concatenate([matrix_to_rotvec(f[:3, :3]), f[:3, 3]]) * scales[:6] for f in self.frames]
        return np.concatenate([cal, *fr])

    def step(self, delta_n: np.ndarray, scales: np.ndarray, estimate_scale: bool) -> None:
        d = delta_n[:7] / scales
        c = make_transform(rotvec_to_matrix(d[:3]), d[3:6]) @ \
            make_transform(rotvec_to_matrix(self.rotvec), self.translation)
        self.rotvec, self.translation = matrix_to_rotvec(c[:3, :3]), c[:3, 3].copy()
        if estimate_scale:
            self.log_scale += float(d[6])
        for k in range(len(self.frames)):
            e = delta_n[7 + 6 * k: 13 + 6 * k] / scales[:6]
            self.frames[k] = self.frames[k] @ make_transform(rotvec_to_matrix(e[:3]), e[3:6])


@dataclass(frozen=True, eq=False)
class _Terms:
    """Residuals of one kind (geometric or photometric) and their Jacobians.

    ``jac_a``/``jac_b``: wrt a right perturbation (rotation, translation) of the source /
    target frame's flange pose in its own flange frame; the hand-eye's left perturbation in
    the flange frame moves both alike, so its Jacobian is their sum.
    """

    r: np.ndarray         # (M,)
    jac_a: np.ndarray     # (M, 6)
    jac_b: np.ndarray     # (M, 6)
    jac_s: np.ndarray     # (M,) wrt log depth scale
    frame_a: np.ndarray   # (M,) int
    frame_b: np.ndarray   # (M,) int

    @property
    def jac(self) -> np.ndarray:
        """(M, 7): hand-eye (rotation, translation) and log depth scale."""
        return np.column_stack([self.jac_a + self.jac_b, self.jac_s])

    @staticmethod
    def concat(parts: list[_Terms]) -> _Terms:
        if not parts:
            return _Terms(np.zeros(0), np.zeros((0, 6)), np.zeros((0, 6)), np.zeros(0), np.zeros(0, int),
                          np.zeros(0, int))
        return _Terms(*(np.concatenate([getattr(t, f) for t in parts]) for f in
                        ("r", "jac_a", "jac_b", "jac_s", "frame_a", "frame_b")))


def _terms(r: np.ndarray, u: np.ndarray, w: np.ndarray, g_f: np.ndarray, r_b: np.ndarray, d_s: np.ndarray,
           a: int, b: int) -> _Terms:
    """Jacobians of residuals whose gradient wrt the moved point in the target flange frame is
    ``g_f``; ``u``/``w``: the point in the source/target flange frame (``w = B u``)."""
    rbt_g = g_f @ r_b                                  # R_B^T g, row-wise
    ja = np.concatenate([cross3(u, rbt_g), rbt_g], axis=1)
    jb = np.concatenate([-cross3(w, g_f), -g_f], axis=1)
    n = len(r)
    return _Terms(r, ja, jb, d_s, np.full(n, a), np.full(n, b))



@dataclass(frozen=True, eq=False)
class _Block:
    """Matches of one pair direction (source ``a`` into target ``b``)."""

    a: int
    b: int
    matches: Matches


def _poses(prob: _Problem, state: _State, reported: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(flange2base refined (N, 4, 4), cam2base (N, 4, 4)) of the current state."""
    f2b = prob.flange2base @ state.frames
    return f2b, f2b @ state.cam2flange(reported)


def _associate_all(prob: _Problem, state: _State, reported: np.ndarray, gate_m: float) -> list[_Block]:
    s = math.exp(state.log_scale)
    _, cam2base = _poses(prob, state, reported)
    base2cam = np.linalg.inv(cam2base)
    blocks = []
    for i, j in prob.pairs:
        for a, b in ((i, j), (j, i)):
            m = associate(prob.views[a], prob.views[b], base2cam[b] @ cam2base[a], prob.samples[a], gate_m, s)
            blocks.append(_Block(a, b, m))
    return blocks


def _evaluate_block(prob: _Problem, blk: _Block, f2b: np.ndarray, cam2base: np.ndarray, base2cam: np.ndarray,
                    cam2flange: np.ndarray, s: float) -> tuple[_Terms, _Terms | None]:
    """Geometric (and photometric) residuals and Jacobians of one block, fixed matches."""
    m = prob_m = blk.matches
    r_y, t_y = cam2flange[:3, :3], cam2flange[:3, 3]
    s2t = base2cam[blk.b] @ cam2base[blk.a]
    b_rel = invert_transform(f2b[blk.b]) @ f2b[blk.a]     # flange_a -> flange_b
    sa = m.source_cam * s
    u = sa @ r_y.T + t_y                                  # source point, flange_a frame
    w = u @ b_rel[:3, :3].T + b_rel[:3, 3]                 # the same point, flange_b frame
    p_lin = sa @ s2t[:3, :3].T                             # source point in target cam, less t
    p = p_lin + s2t[:3, 3]
    # Point-to-plane in *measured* units (divided by the scale): the depth noise does not
    # shrink with the scale, so shrinking the scale cannot lower the cost (it would bias
    # the estimate); the scale then acts on the relative translation only.
    g = m.geometric
    nt = m.target_normals[g]
    n_f = nt @ r_y.T / s                                   # target normal, flange_b frame
    r = np.einsum("ij,ij->i", nt, p[g] - m.target_cam[g] * s) / s
    d_s = -(nt @ s2t[:3, 3]) / s
    geo = _terms(r, u[g], w[g], n_f, b_rel[:3, :3], d_s, blk.a, blk.b)
    if not prob.photometric:
        return geo, None
    r, g_f, d_s, keep = _photometric(prob.views[blk.a], prob.views[blk.b], prob_m, p, p_lin, r_y)
    return geo, _terms(r, u[keep], w[keep], g_f, b_rel[:3, :3], d_s, blk.a, blk.b)


def _evaluate(prob: _Problem, blocks: list[_Block], state: _State, reported: np.ndarray
              ) -> tuple[list[_Terms], list[_Terms]]:
    """Per block: geometric and photometric terms (photometric list empty without texture)."""
    s = math.exp(state.log_scale)
    f2b, cam2base = _poses(prob, state, reported)
    base2cam = np.linalg.inv(cam2base)
    x = state.cam2flange(reported)
    geo, pho = [], []
    for blk in blocks:
        if not len(blk.matches):
            continue
        g, p = _evaluate_block(prob, blk, f2b, cam2base, base2cam, x, s)
        geo.append(g)
        if p is not None:
            pho.append(p)
    return geo, pho


@dataclass(frozen=True, eq=False)
class _Normal:
    """Data normal equations over the normalised state, and the data cost."""

    h: np.ndarray                   # (7 + 6N, 7 + 6N)
    g: np.ndarray                   # (7 + 6N,)
    cost: float                     # robust (Cauchy) cost, chi-square-like units
    sigmas: tuple[float, float]     # residual scales used (geometric m, photometric)
    sigma_geometric_m: float        # the geometric residuals' own robust scale


def _assemble(prob: _Problem, blocks: list[_Block], state: _State, reported: np.ndarray,
              sigmas: tuple[float, float] | None = None, jacobians: bool = True) -> _Normal:
    """Data normal equations (H, g) over the normalised state, and the robust data cost.

    Each kind of residual is divided by its residual scale (its robust scale, at least the
    floor; or ``sigmas`` when given) and Cauchy-weighted; each pair direction counts at
    most ``effective_samples_per_pair`` samples.
    """
    n = len(prob.views)
    dim = 7 + 6 * n
    h, g = np.zeros((dim, dim)), np.zeros(dim)
    sc, sc6 = prob.scales, prob.scales[:6]
    geo, pho = _evaluate(prob, blocks, state, reported)
    cfg = prob.cfg
    floors = (cfg.geometric_floor * prob.scales[6], cfg.photometric_floor)
    used = [math.inf, math.inf]
    sigma_g, cost = math.inf, 0.0
    for kind, (terms, weight) in enumerate(((geo, 1.0), (pho, cfg.photometric_weight))):
        if not terms or weight <= 0:
            continue
        allr = np.concatenate([t.r for t in terms])
        if not len(allr):
            continue
        _, own = _robust(allr)
        if kind == 0:
            sigma_g = own
        # Below the floor the residuals are not noise but the sensor's and the model's own
        # systematic errors: they must not pull the calibration.
        sigma = sigmas[kind] if sigmas is not None else max(own, floors[kind])
        used[kind] = sigma
        k = math.sqrt(weight) / sigma
        for t in terms:
            if not len(t.r):
                continue
            w, _ = _robust_weights(t.r, sigma)
            cap = min(1.0, cfg.effective_samples_per_pair / max(float(w.sum()), 1e-12))
            x = t.r / (CAUCHY_C * sigma)
            cost += cap * weight * CAUCHY_C ** 2 * float(np.sum(np.log1p(x * x)))
            if not jacobians:
                continue
            w *= cap
            a, b = int(t.frame_a[0]), int(t.frame_b[0])
            jac = np.empty((len(t.r), 19))
            jac[:, :6] = (t.jac_a + t.jac_b) / sc6
            jac[:, 6] = t.jac_s / sc[6]
            jac[:, 7:13] = t.jac_a / sc6
            jac[:, 13:] = t.jac_b / sc6
            jac *= k
            jw = jac * w[:, None]
            idx = np.r_[0:7, 7 + 6 * a: 13 + 6 * a, 7 + 6 * b: 13 + 6 * b]
            h[np.ix_(idx, idx)] += jw.T @ jac
            g[idx] += jw.T @ (t.r * k)
    return _Normal(h, g, cost, (used[0], used[1]), sigma_g)


def _photometric(src: DepthView, tgt: DepthView, m: Matches, p: np.ndarray, p_lin: np.ndarray, r_y: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Texture residuals ``I_t(pi(p)) - g I_s`` (g: the pair's contrast gain), their gradient
    wrt the point in the target flange frame, wrt the log depth scale, and which matches
    they are of (where both views' texture is reliable, :func:`texture_reliable`)."""
    h, wd = tgt.shape
    z = np.maximum(p[:, 2], 1e-3)
    uu = tgt.fx * p[:, 0] / z + tgt.cx
    vv = tgt.fy * p[:, 1] / z + tgt.cy
    u0 = np.clip(np.floor(uu), 0, wd - 2)
    v0 = np.clip(np.floor(vv), 0, h - 2)
    flat = (v0 * wd + u0).astype(np.int64)
    keep = _texture_kept(src, tgt, m.source_index, flat)
    if not keep.all():
        p, p_lin, flat, uu, vv, u0, v0, z = (a[keep] for a in (p, p_lin, flat, uu, vv, u0, v0, z))
    fu, fv = np.clip(uu - u0, 0, 1), np.clip(vv - v0, 0, 1)
    tex = bilinear(tgt.texture, flat, wd, fu, fv)
    i_t, gu, gv = tex[:, 0], tex[:, 1], tex[:, 2]
    i_s = src.texture.reshape(-1, 3)[m.source_index[keep], 0]
    gain = float(i_s @ i_t) / max(float(i_s @ i_s), 1e-12)
    gain = min(max(gain, 0.5), 2.0)
    r = i_t - gain * i_s
    # d I / d p (target camera frame): image gradient times the projection's Jacobian.
    j_pi = np.column_stack([gu * tgt.fx / z, gv * tgt.fy / z,
                            -(gu * tgt.fx * p[:, 0] + gv * tgt.fy * p[:, 1]) / (z * z)])
    return r, j_pi @ r_y.T, np.einsum("ij,ij->i", j_pi, p_lin), keep


def _texture_kept(src: DepthView, tgt: DepthView, source_index: np.ndarray, flat00: np.ndarray) -> np.ndarray:
    """(M,) bool: the source sample and the target's four bilinear neighbours have reliable texture."""
    keep = np.ones(len(source_index), bool)
    if src.texture_reliable is not None:
        keep &= src.texture_reliable.reshape(-1)[source_index]
    if tgt.texture_reliable is not None:
        t, wd = tgt.texture_reliable.reshape(-1), tgt.shape[1]
        keep &= t[flat00] & t[flat00 + 1] & t[flat00 + wd] & t[flat00 + wd + 1]
    return keep


#: Cauchy kernel width in residual scales (95 % efficiency on Gaussian residuals).
CAUCHY_C = 2.3849


def _robust(r: np.ndarray) -> tuple[np.ndarray, float]:
    """Cauchy weights and the robust residual scale (MAD)."""
    sigma = max(1.4826 * float(np.median(np.abs(r))), 1e-9)
    return _robust_weights(r, sigma)


def _robust_weights(r: np.ndarray, sigma: float) -> tuple[np.ndarray, float]:
    c = CAUCHY_C * sigma
    return 1.0 / (1.0 + (r / c) ** 2), sigma


class _NotEnough(Exception):
    pass


def _solve(prob: _Problem, reported: np.ndarray) -> tuple[_State, np.ndarray, dict[str, Any]]:
    """MAP Gauss-Newton; returns the state, the posterior covariance (normalised) and a trace."""
    cfg = prob.cfg
    n = len(prob.views)
    state = _State(np.zeros(3), np.zeros(3), 0.0, np.repeat(np.eye(4)[None], n, axis=0))
    prior_prec = 1.0 / prob.prior_std ** 2
    gate = cfg.gate_start_m
    trace: dict[str, Any] = {"iterations": []}
    cov = np.diag(prob.prior_std ** 2)
    for it in range(cfg.iterations):
        blocks = _associate_all(prob, state, reported, gate)
        n_match = sum(len(b.matches) for b in blocks)
        if n_match < 100:
            raise _NotEnough(f"only {n_match} matched depth samples between the views")
        for _inner in range(cfg.inner_iterations):
            ne = _assemble(prob, blocks, state, reported)
            a = ne.h + np.diag(prior_prec)
            z = state.normalised(prob.scales)
            delta = -np.linalg.solve(a, ne.g + prior_prec * z)
            state.step(delta, prob.scales, cfg.estimate_depth_scale)
        cov = np.linalg.inv(a)
        sigma = ne.sigma_geometric_m
        trace["iterations"].append({"gate_m": gate, "matches": int(n_match), "robust_sigma_m": sigma,
                                    "step_m": float(np.linalg.norm(delta[:7]))})
        gate = max(cfg.gate_min_m, min(gate, cfg.gate_sigmas * sigma))
        if np.linalg.norm(delta[:7]) < 2e-5 and it >= 1:
            break
    trace["gate_m"] = gate
    trace["sigmas"] = list(ne.sigmas)
    return state, cov, trace


def _observability(prob: _Problem, cov: np.ndarray, cam2flange: np.ndarray) -> Observability:
    """Posterior against prior per direction of (hand-eye, depth scale)."""
    cfg = prob.cfg
    prior = prob.prior_std[:7]
    post = cov[:7, :7]
    whitened = post / np.outer(prior, prior)
    mu, u = np.linalg.eigh(0.5 * (whitened + whitened.T))
    order = np.argsort(mu)
    dirs = u[:, order] * prior[:, None]
    dirs /= np.linalg.norm(dirs, axis=0, keepdims=True)
    std = np.sqrt(np.einsum("ik,ij,jk->k", dirs, post, dirs))
    pstd = np.sqrt(np.einsum("ik,i,ik->k", dirs, prior ** 2, dirs))
    observable = std < cfg.observable_ratio * pstd
    if not cfg.estimate_depth_scale:
        observable &= np.abs(dirs[6]) < 0.5
    names = [describe_direction(dirs[:, k], cam2flange) for k in range(7) if not observable[k]]
    return Observability(dirs, std, pstd, observable, names, prob.scales)


def _disagreement(prob: _Problem, state: _State, reported: np.ndarray, gate_m: float) -> tuple[float, int]:
    """Robust RMS of the geometric residuals and the match count, at a fixed gate."""
    blocks = _associate_all(prob, state, reported, gate_m)
    geo, _ = _evaluate(prob, blocks, state, reported)
    r = np.concatenate([t.r for t in geo]) if geo else np.zeros(0)
    if not len(r):
        return math.inf, 0
    w, _ = _robust(r)
    return float(np.sqrt(np.sum(w * r * r) / np.sum(w))), int(len(r))


def self_calibrate(flange2base: np.ndarray, cam2flange: np.ndarray, views: list[DepthView],
                   cfg: CalibrationConfig = CalibrationConfig(),
                   rng: np.random.Generator | int | None = 0) -> CalibrationResult:
    """Estimate the hand-eye and the depth scale that make the views agree.

    Parameters
    ----------
    flange2base : (N, 4, 4) float64
        Robot flange poses of the frames.
    cam2flange : (4, 4) float64
        The reported hand-eye (the prior).
    views : list of N DepthView
        :func:`cadless.poses.consistency.depth_view` of each frame (with colour for the
        texture terms).
    cfg : CalibrationConfig
    rng : numpy.random.Generator or int or None
        Sampling of the depth pixels (fixed seed: the same scan gives the same result).

    Returns
    -------
    CalibrationResult
        Never raises for a scan that cannot be calibrated: ``applied`` is False and
        ``reason`` says why.
    """
    gen = np.random.default_rng(rng)
    n_all = len(views)
    cam2base0 = flange2base @ cam2flange
    frames = [i for i, v in enumerate(views) if v.valid.any()]
    sub_views = [views[i] for i in frames]
    overlap = predicted_overlap(cam2base0[frames], sub_views, rng=gen)
    pairs = select_pairs(overlap, cfg.min_overlap, cfg.max_pairs)
    info: dict[str, Any] = {"frames": frames, "pairs": [[frames[i], frames[j]] for i, j in pairs]}
    none = Observability(np.eye(7), np.full(7, math.inf), np.full(7, math.inf), np.zeros(7, bool), [], np.ones(7))

    def result(applied: bool, reason: str, obs: Observability = none, state: _State | None = None
               ) -> CalibrationResult:
        corr = np.repeat(np.eye(4)[None], n_all, axis=0)
        if state is None:
            return CalibrationResult(cam2flange.copy(), 1.0, np.eye(4), corr, obs, applied, reason, info)
        if cfg.refine_frames:
            corr[frames] = state.frames
        x = state.cam2flange(cam2flange)
        return CalibrationResult(x, math.exp(-state.log_scale), x @ invert_transform(cam2flange), corr, obs,
                                 applied, reason, info)

    if len(pairs) < 2:
        return result(False, f"only {len(pairs)} pair(s) of views overlap by {cfg.min_overlap:.0%} or more")
    samples = [sample_pixels(v, cfg.samples_per_view, gen, with_normal=True) for v in sub_views]
    depth = float(np.median([v.median_depth_m for v in sub_views]))
    lever = depth + float(np.linalg.norm(cam2flange[:3, 3]))
    prob = _Problem(flange2base[frames], sub_views, pairs, samples, cfg,
                    np.array([lever] * 3 + [1.0] * 3 + [depth]))
    try:
        state, cov, trace = _solve(prob, cam2flange)
    except _NotEnough as exc:
        return result(False, str(exc))
    obs = _observability(prob, cov, state.cam2flange(cam2flange))
    identity = _State(np.zeros(3), np.zeros(3), 0.0, np.repeat(np.eye(4)[None], len(frames), axis=0))
    before, n_before = _disagreement(prob, identity, cam2flange, cfg.gate_min_m * 2)
    after, n_after = _disagreement(prob, state, cam2flange, cfg.gate_min_m * 2)
    z = state.normalised(prob.scales)[:7] / prob.prior_std[:7]
    info.update({
        "solver": trace,
        "disagreement_rms_m": {"before": before, "after": after},
        "matches": {"before": n_before, "after": n_after},
        "frame_corrections_rms": _frame_rms(state.frames),
        "prior_sigmas": float(np.linalg.norm(z)),
    })
    if obs.n_observable == 0:
        return result(False, "no direction of the hand-eye or depth scale is observable from these views", obs)
    if np.linalg.norm(z) > cfg.prior_limit_sigmas:
        return result(False, _not_credible(state, cam2flange, float(np.linalg.norm(z))), obs, state)
    if not after <= before * (1.0 - cfg.min_improvement):
        return result(False, f"the correction does not make the views agree better (RMS {before * 1e3:.3f} -> "
                             f"{after * 1e3:.3f} mm)", obs, state)
    return result(True, "", obs, state)


def _not_credible(state: _State, cam2flange: np.ndarray, sigmas: float) -> str:
    """Why a correction this far from the reported calibration is refused."""
    c = state.cam2flange(cam2flange) @ invert_transform(cam2flange)
    return (f"the correction ({np.linalg.norm(c[:3, 3]) * 1e3:.2f} mm / "
            f"{math.degrees(np.linalg.norm(matrix_to_rotvec(c[:3, :3]))):.3f} deg, depth scale "
            f"{100 * (math.exp(-state.log_scale) - 1):+.2f} %) is {sigmas:.1f} sigma "
            "from the reported calibration: not credible")


def _frame_rms(frames: np.ndarray) -> dict[str, float]:
    t = [float(np.linalg.norm(f[:3, 3])) for f in frames]
    r = [float(np.linalg.norm(matrix_to_rotvec(f[:3, :3]))) for f in frames]
    return {"translation_m": float(np.sqrt(np.mean(np.square(t)))) if t else 0.0,
            "rotation_rad": float(np.sqrt(np.mean(np.square(r)))) if r else 0.0}


def describe_direction(v: np.ndarray, cam2flange: np.ndarray) -> str:
    """Plain words for a normalised direction of (rotation, translation, log depth scale).

    Names the dominant part (rotation, translation, depth scale) and its axis in the flange
    frame when one axis dominates; the camera's optical axis when it does.
    """
    rot, tr, sc = v[:3], v[3:6], float(v[6])
    parts = []
    optical = cam2flange[:3, 2]

    def axis_words(vec: np.ndarray, what: str, prep: str) -> str:
        u = vec / np.linalg.norm(vec)
        if abs(float(u @ optical)) > 0.9:
            return f"{what} {prep} the camera's optical axis"
        k = int(np.argmax(np.abs(u)))
        if abs(u[k]) > 0.9:
            return f"{what} {prep} flange {'xyz'[k]}"
        return f"{what} {prep} flange ({u[0]:+.2f}, {u[1]:+.2f}, {u[2]:+.2f})"

    total = float(np.linalg.norm(v))
    if abs(sc) > 0.3 * total:
        parts.append("depth scale")
    if np.linalg.norm(tr) > 0.3 * total:
        parts.append(axis_words(tr, "translation", "along"))
    if np.linalg.norm(rot) > 0.3 * total:
        parts.append(axis_words(rot, "rotation", "about"))
    return " with ".join(parts) if parts else "a mixed direction"


def advice(names: list[str]) -> str:
    """What view would make the unobservable directions observable."""
    tips = []
    if any("depth scale" in n or "optical axis" in n for n in names):
        tips.append("add a view at another distance from the part")
    if any("flange" in n for n in names):
        tips.append("add a view at another height or tilt (views on one ring rotate about one axis)")
    return "; ".join(tips)


