"""Areas drawn by hand (polygon, region grown or painted, polyline, an edge picked near a
point) on synthetic parts whose faces are known exactly."""

from __future__ import annotations

import math

import numpy as np
import pytest
from synthetic_scenes import box_points

from cadless.config import job_from_dict
from cadless.errors import ConfigError, EmptyRegionError
from cadless.select import select_regions
from cadless.surface import PointSet
from cadless.toolpath.job import parse_area

FRONT_Y = -0.47 + 0.0495  # the box's front face (toward the robot base), metres


@pytest.fixture(scope="module")
def box():
    return box_points()


def _one(points, area):
    regions = select_regions(points, parse_area(area))
    assert len(regions) == 1
    return regions[0]


def _crown(radius_m=0.10, half_width_m=0.05, length_m=0.12, height_m=0.04, step_m=0.001):
    """A cylindrical crown (axis along x) on two vertical sides: smooth on top, sharp edges."""
    phi_max = math.asin(half_width_m / radius_m)
    phi = np.arange(-phi_max, phi_max + 1e-9, step_m / radius_m)
    x = np.arange(-length_m / 2, length_m / 2 + 1e-9, step_m)
    gx, gp = np.meshgrid(x, phi, indexing="ij")
    top_y = radius_m * np.sin(gp.ravel())
    top_z = height_m + radius_m * (np.cos(gp.ravel()) - math.cos(phi_max))
    top = np.column_stack([gx.ravel(), top_y, top_z])
    top_n = np.column_stack([np.zeros(gp.size), np.sin(gp.ravel()), np.cos(gp.ravel())])
    z = np.arange(step_m, height_m + 1e-9, step_m)
    sides, side_n = [], []
    for sign in (-1, 1):
        a, b = np.meshgrid(x, z, indexing="ij")
        sides.append(np.column_stack([a.ravel(), np.full(a.size, sign * half_width_m), b.ravel()]))
        side_n.append(np.tile([0, sign, 0.0], (a.size, 1)))
    pts = np.vstack([top, *sides]) + [0.0, -0.47, 0.0]
    nrm = np.vstack([top_n, *side_n])
    return PointSet(pts, nrm, np.full((len(pts), 3), 0.6)), len(top)


def test_polygon_on_the_top_selects_exactly_the_outline(box):
    outline = [[-30, -490, 40], [30, -490, 40], [30, -450, 40], [-30, -450, 40]]
    sel = _one(box, {"mode": "polygon", "points_mm": outline}).points
    assert np.all(sel.normals[:, 2] > 0.99)
    np.testing.assert_allclose(sel.points_m[:, :2].min(0), [-0.030, -0.490], atol=1.01e-3)
    np.testing.assert_allclose(sel.points_m[:, :2].max(0), [0.030, -0.450], atol=1.01e-3)
    assert abs(len(sel) - 61 * 41) <= 61 + 41  # 1 mm grid, border points either way


def test_polygon_lasso_on_a_side_face_uses_its_normal(box):
    # A triangle drawn on the front face, seen from the robot base (the surface faces +y).
    outline = [[-20, FRONT_Y * 1e3, 10], [20, FRONT_Y * 1e3, 10], [0, FRONT_Y * 1e3, 30]]
    sel = _one(box, {"mode": "polygon", "points_mm": outline, "normal": [0, 1, 0]}).points
    np.testing.assert_allclose(sel.normals.mean(0), [0, 1, 0], atol=1e-9)
    # Inside the triangle: |x| <= (30 - z) mm, 10 mm <= z <= 30 mm.
    x, z = sel.points_m[:, 0] * 1e3, sel.points_m[:, 2] * 1e3
    assert np.all(np.abs(x) <= 30 - z + 1e-6) and z.min() >= 10 - 1e-6 and z.max() <= 30 + 1e-6
    assert len(sel) > 300  # the triangle's area is 400 mm2 on a 1 mm grid


def test_region_grown_planar_is_the_clicked_face(box):
    top = _one(box, {"mode": "region", "seed_mm": [10, -470, 40]}).points
    assert len(top) == int((box.normals[:, 2] > 0.99).sum()) and np.all(top.normals[:, 2] > 0.99)
    front = _one(box, {"mode": "region", "seed_mm": [0, FRONT_Y * 1e3, 20]}).points
    np.testing.assert_allclose(front.normals.mean(0), [0, 1, 0], atol=1e-9)
    assert len(front) == int((box.normals[:, 1] > 0.99).sum())


def test_region_grown_smooth_follows_a_curved_face_and_stops_at_its_edges():
    crown, n_top = _crown()
    apex_mm = [0, -470, 1e3 * crown.points_m[:, 2].max()]
    smooth = _one(crown, {"mode": "region", "seed_mm": apex_mm, "grow": "smooth"}).points
    # The whole crown but its last 3 mm at the sharp edges (normals are averaged over 3 mm
    # there, and the average turns fast where it meets the side) ...
    y = np.abs(crown.points_m[:n_top, 1] + 0.47)
    assert len(smooth) >= int((y < 0.050 - 0.003).sum())
    assert np.all(np.abs(smooth.normals[:, 1]) < 0.6)  # ... and no side point
    planar = _one(crown, {"mode": "region", "seed_mm": apex_mm, "grow": "planar",
                          "angle_deg": 10}).points
    # planar: normals within 10 deg of the seed's: |y| <= R sin(10 deg) = 17.4 mm
    assert np.abs(planar.points_m[:, 1] + 0.47).max() <= 0.1 * math.sin(math.radians(10)) + 1e-3
    assert len(planar) < 0.5 * n_top


def test_painted_region_stays_on_the_face_under_the_brush(box):
    strokes = [[x, FRONT_Y * 1e3 - 3, 40] for x in range(-30, 31, 3)]  # 3 mm from the front edge
    sel = _one(box, {"mode": "region", "paint_mm": strokes, "radius_mm": 6}).points
    assert np.all(sel.normals[:, 2] > 0.99)          # the front face is not painted
    assert sel.points_m[:, 0].min() < -0.035 and sel.points_m[:, 0].max() > 0.035
    assert sel.points_m[:, 1].max() <= FRONT_Y + 1e-9


def test_polyline_is_followed_and_must_lie_on_the_part(box):
    r = _one(box, {"mode": "polyline", "points_mm": [[-40, -480, 40], [0, -460, 40], [40, -480, 40]]})
    steps = np.linalg.norm(np.diff(r.polyline_m, axis=0), axis=1)
    assert steps.max() <= 1.0001e-3 and abs(steps.sum() - 2 * math.hypot(0.04, 0.02)) < 1e-9
    with pytest.raises(EmptyRegionError, match=r"points_mm\[1\]: \[0.0, -460.0, 60.0\] mm is 20.0 mm from the"):
        select_regions(box, parse_area({"mode": "polyline", "points_mm": [[-40, -480, 40], [0, -460, 60]]}))


def test_edge_picked_near_a_point_is_that_edge_only(box):
    r = _one(box, {"mode": "edges", "near_mm": [5, FRONT_Y * 1e3, 40]})
    line = r.polyline_m
    assert np.abs(line[:, 1] - FRONT_Y).max() < 0.003 and np.abs(line[:, 2] - 0.040).max() < 0.003
    assert np.ptp(line[:, 0]) > 0.08  # along the 127 mm front top edge
    with pytest.raises(EmptyRegionError, match=r"nearest of \d+ edge polylines is .* mm from near_mm"):
        select_regions(box, parse_area({"mode": "edges", "near_mm": [0, -470, 40]}))  # centre of the top


@pytest.mark.parametrize("area, pattern", [
    ({"mode": "polygon", "points_mm": [[0, 0, 0], [1, 0, 0]]}, r"area.points_mm: expected a list of 3 to 2000"),
    ({"mode": "polygon", "points_mm": [[0, 0, 0], [1, 0, 0], [0, 1]]}, r"area.points_mm\[2\].points_mm: expected 3"),
    ({"mode": "polygon", "points_mm": [[0, 0, 0], [1, 0, 0], [0, 1, 0]], "normal": [0, 0, 0]}, r"area.normal"),
    ({"mode": "region"}, r"area: a region needs either seed_mm"),
    ({"mode": "region", "seed_mm": [0, 0, 0], "paint_mm": [[0, 0, 0]]}, r"not both or neither"),
    ({"mode": "region", "seed_mm": [0, 0, 0], "grow": "flood"}, r"area.grow: expected one of planar, smooth"),
    ({"mode": "region", "seed_mm": [0, 0, 5e6]}, r"area.seed_mm: expected coordinates within \+-2000 mm"),
    ({"mode": "polyline", "points_mm": [[0, 0, 0]]}, r"area.points_mm: expected a list of 2 to"),
    ({"mode": "edges", "near_mm": [0, 0]}, r"area.near_mm: expected 3 numbers"),
    ({"mode": "polygon", "points_mm": [[0, 0, 0]] * 3, "size_mm": [1, 2]}, r"area: unknown keys \['size_mm'\]"),
])
def test_bad_drawn_areas_are_one_line_errors_naming_the_field(area, pattern):
    with pytest.raises(ConfigError, match=pattern):
        job_from_dict({"area": area})
