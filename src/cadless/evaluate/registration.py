"""Global registration of a reconstruction to a CAD in its own frame (``--align global``).

A CAD file exported from a CAD package sits in the part's own frame, anywhere relative to
the robot base, so ICP from identity (local, ~15 mm of reach) cannot find it. Coarse
placements come from Open3D's pipelines: FPFH features on both point sets downsampled to
a fiftieth of the part's size, matched by RANSAC (``registration_ransac_based_on_feature
_matching``, edge-length and distance checkers), from a few seeds; plus the principal-axes
placements (the four proper sign choices of the axes, centroids matched), which catch the
feature-poor parts (a plain box has features only at its edges). Each candidate is refined
by ICP in :mod:`cadless.evaluate.distance`, and the best fitness wins; the caller checks
that it is credible (:data:`MIN_FITNESS`).

Everything is in metres, in a frame centred on the CAD (float32 search precision).
"""

from __future__ import annotations

import numpy as np

#: Downsampling voxel for the features, as a fraction of the CAD's bounding-box diagonal.
FEATURE_VOXEL_FRACTION = 1.0 / 50.0
#: RANSAC restarts (seeds) for the feature matching.
RANSAC_SEEDS = 3
#: A registration is credible when at least this share of the reconstruction lies within
#: the final ICP correspondence distance of the CAD.
MIN_FITNESS = 0.5


def _cloud(points: np.ndarray, voxel_m: float):
    import open3d as o3d  # start-up: Open3D on first use

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    pc = pc.voxel_down_sample(voxel_m)
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.5 * voxel_m, max_nn=30))
    return pc


def feature_candidates(source_m: np.ndarray, target_m: np.ndarray, voxel_m: float,
                       seeds: int = RANSAC_SEEDS) -> list[np.ndarray]:
    """Placements of ``source`` onto ``target`` by FPFH + RANSAC, one per seed.

    Parameters
    ----------
    source_m, target_m : (N, 3), (M, 3) float64, metres
        The reconstruction and CAD surface samples, same (CAD-centred) frame.
    voxel_m : float
        Downsampling voxel; features use 5 voxels, normals 2.5.
    seeds : int

    Returns
    -------
    list of (4, 4) float64
        ``source2target`` candidates (possibly fewer than ``seeds`` if RANSAC finds none).
    """
    import open3d as o3d  # start-up: Open3D on first use

    reg = o3d.pipelines.registration
    src, tgt = _cloud(source_m, voxel_m), _cloud(target_m, voxel_m)
    if len(src.points) < 10 or len(tgt.points) < 10:
        return []
    param = o3d.geometry.KDTreeSearchParamHybrid(radius=5.0 * voxel_m, max_nn=100)
    f_src, f_tgt = reg.compute_fpfh_feature(src, param), reg.compute_fpfh_feature(tgt, param)
    dist = 1.5 * voxel_m
    out = []
    # Open3D warns on the terminal when the mutual filter leaves few matches (it then uses them all).
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        for seed in range(seeds):
            o3d.utility.random.seed(seed)
            res = reg.registration_ransac_based_on_feature_matching(
                src, tgt, f_src, f_tgt, True, dist, reg.TransformationEstimationPointToPoint(False), 3,
                [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(dist)],
                reg.RANSACConvergenceCriteria(100_000, 0.999))
            if res.fitness > 0:
                out.append(np.asarray(res.transformation, dtype=np.float64))
    return out


def principal_axes_candidates(source_m: np.ndarray, target_m: np.ndarray) -> list[np.ndarray]:
    """Placements matching centroids and principal axes (4 proper sign choices).

    Returns
    -------
    list of (4, 4) float64
        ``source2target`` candidates.
    """
    def frame(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = p.mean(axis=0)
        _, _, vt = np.linalg.svd(p - c, full_matrices=False)
        r = vt.T
        if np.linalg.det(r) < 0:
            r[:, 2] *= -1
        return c, r

    c_s, r_s = frame(np.asarray(source_m, dtype=np.float64))
    c_t, r_t = frame(np.asarray(target_m, dtype=np.float64))
    out = []
    for flip in ((1, 1, 1), (-1, -1, 1), (-1, 1, -1), (1, -1, -1)):
        r = r_t @ np.diag(flip) @ r_s.T
        m = np.eye(4)
        m[:3, :3] = r
        m[:3, 3] = c_t - r @ c_s
        out.append(m)
    return out
