"""Table plane, filters and clusters on synthetic points with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from cadless.errors import PlaneNotFoundError, WorkpieceNotFoundError
from cadless.geometry import AxisBox
from cadless.segment.filters import cluster_labels, statistical_inliers
from cadless.segment.table import PlaneConfig, fit_table_plane
from cadless.segment.workpiece import ExtractionConfig, extract_workpiece
from cadless.surface import PointSet


def _table_and_box(rng, table_z=0.01, tilt_deg=0.0, n_table=20000):
    xy = rng.uniform(-0.15, 0.15, (n_table, 2))
    table = np.column_stack([xy, np.full(n_table, table_z)])
    a = np.radians(tilt_deg)
    rot = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    table = table @ rot.T
    table += rng.normal(0, 0.0003, table.shape)
    # Box 60 x 40 x 30 mm on the table: top face and four sides.
    top = np.column_stack([rng.uniform(-0.03, 0.03, 3000), rng.uniform(-0.02, 0.02, 3000),
                           np.full(3000, table_z + 0.03)])
    side = np.column_stack([np.full(1500, 0.03), rng.uniform(-0.02, 0.02, 1500),
                            rng.uniform(table_z, table_z + 0.03, 1500)])
    return table, np.vstack([top, side])


def _ps(p):
    return PointSet(p, np.tile([0.0, 0.0, 1.0], (len(p), 1)), np.full((len(p), 3), 0.5))


def test_plane_found_within_a_tenth_of_a_mm_and_a_tenth_of_a_degree():
    rng = np.random.default_rng(1)
    table, box = _table_and_box(rng, table_z=0.012, tilt_deg=2.0)
    plane = fit_table_plane(np.vstack([table, box]), rng=2)
    expected_n = np.array([0.0, -np.sin(np.radians(2.0)), np.cos(np.radians(2.0))])
    assert np.degrees(np.arccos(plane.normal @ expected_n)) < 0.1
    # Height of the origin below the plane: the plane passes through (0, 0, ~0.012/cos).
    assert abs(plane.height(np.zeros((1, 3)))[0] + 0.012 / np.cos(np.radians(2.0))) < 1e-4
    assert plane.inliers >= 0.95 * len(table)


def test_table_not_confused_with_a_large_flat_top():
    rng = np.random.default_rng(3)
    table, _ = _table_and_box(rng, n_table=4000)
    top = np.column_stack([rng.uniform(-0.1, 0.1, 12000), rng.uniform(-0.1, 0.1, 12000), np.full(12000, 0.05)])
    plane = fit_table_plane(np.vstack([table, top]), rng=0)
    assert abs(plane.height(np.array([[0, 0, 0.01]]))[0]) < 2e-4  # the lower plane, not the top
    plain = fit_table_plane(np.vstack([table, top]), PlaneConfig(prefer_lowest_fraction=1.0), rng=0)
    assert abs(plain.height(np.array([[0, 0, 0.05]]))[0]) < 2e-4  # plain RANSAC takes the top


def test_no_table_plane_raises():
    rng = np.random.default_rng(0)
    wall = np.column_stack([np.zeros(3000), rng.uniform(0, 1, 3000), rng.uniform(0, 1, 3000)])
    with pytest.raises(PlaneNotFoundError, match="no plane within 30.0 deg"):
        fit_table_plane(wall, rng=0)


def test_clusters_split_at_gaps_and_sort_by_size():
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 0.05, (3000, 3))
    b = rng.uniform(0, 0.02, (500, 3)) + [0.1, 0, 0]          # 50 mm gap
    c = rng.uniform(0, 0.01, (100, 3)) + [0.0, 0.1, 0]
    labels = cluster_labels(np.vstack([a, b, c]), cell_m=0.004)
    assert (labels[:3000] == 0).all() and (labels[3000:3500] == 1).all() and (labels[3500:] == 2).all()
    # A chain of points 3 mm apart stays one cluster at a 4 mm cell.
    chain = np.column_stack([np.arange(0, 0.3, 0.003), np.zeros(100), np.zeros(100)])
    assert len(np.unique(cluster_labels(chain, 0.004))) == 1


def test_statistical_outliers_removed():
    rng = np.random.default_rng(0)
    dense = rng.uniform(0, 0.05, (5000, 3))
    far = rng.uniform(0.2, 0.3, (20, 3))
    keep = statistical_inliers(np.vstack([dense, far]))
    assert keep[:5000].mean() > 0.97 and not keep[5000:].any()


def test_extract_workpiece_keeps_the_box_only():
    rng = np.random.default_rng(5)
    table, box = _table_and_box(rng, table_z=0.0)
    speck = rng.uniform(-0.001, 0.001, (30, 3)) + [0.12, 0.12, 0.02]  # floating debris
    scene = _ps(np.vstack([table, box, speck]))
    res = extract_workpiece(scene, AxisBox([-0.15, -0.15, -0.05], [0.15, 0.15, 0.2]),
                            ExtractionConfig(uniform_spacing_m=0), rng=0)
    wp = res.workpiece.points_m
    assert wp[:, 2].min() > 0.0019 and wp[:, 2].max() < 0.031
    assert len(wp) > 0.9 * (len(box) - 1500 * 2 / 30)  # side points within 2 mm of the table go
    assert not (np.linalg.norm(wp - [0.12, 0.12, 0.02], axis=1) < 0.005).any()


def test_nothing_on_the_table():
    rng = np.random.default_rng(5)
    table, _ = _table_and_box(rng)
    with pytest.raises(WorkpieceNotFoundError, match="nothing on the table was seen"):
        extract_workpiece(_ps(table), AxisBox([-0.2, -0.2, -0.1], [0.2, 0.2, 0.2]), rng=0)


def test_faces_of_different_density_all_survive_outlier_removal():
    """Marching cubes can give one face twice the vertices of another; thinning first keeps both."""
    rng = np.random.default_rng(2)
    table, _ = _table_and_box(rng, table_z=0.0)
    g = np.arange(-0.03, 0.03, 0.0005)                                       # dense top: 0.5 mm grid
    top = np.array([[x, y, 0.03] for x in g for y in g[:80]])
    gs = np.arange(0.0, 0.03, 0.0013)                                       # sparse side: 1.3 mm grid
    side = np.array([[0.03, y, z] for y in np.arange(-0.02, 0.02, 0.0013) for z in gs if z > 0.003])
    scene = _ps(np.vstack([table, top, side]))
    area = AxisBox([-0.15, -0.15, -0.05], [0.15, 0.15, 0.2])

    def side_covered(kept):  # share of the side face with a kept point within 1.5 mm
        d = np.linalg.norm(side[:, None, :] - kept[None, np.abs(kept[:, 0] - 0.03) < 1e-3, :], axis=2)
        return np.mean(d.min(1) < 0.0015) if d.size else 0.0

    kept = extract_workpiece(scene, area, ExtractionConfig(uniform_spacing_m=0.0013), rng=0).workpiece.points_m
    assert side_covered(kept) > 0.95
    raw = extract_workpiece(scene, area, ExtractionConfig(uniform_spacing_m=0), rng=0).workpiece.points_m
    assert side_covered(raw) < 0.5  # without thinning the global outlier test cuts the sparse side
