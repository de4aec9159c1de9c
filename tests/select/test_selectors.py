"""Area selectors on synthetic boxes with known faces, edges and a painted spot."""

from __future__ import annotations

import math

import numpy as np
import pytest
from synthetic_scenes import box_points

from cadless.errors import EmptyRegionError
from cadless.select import select_regions
from cadless.select.color import delta_e, srgb_to_lab
from cadless.toolpath.job import parse_area


@pytest.fixture
def box():
    return box_points()


def _one(points, area):
    regions = select_regions(points, parse_area(area))
    assert len(regions) == 1
    return regions[0].points


def test_center_is_the_rectangle_around_the_top_centroid(box):
    sel = _one(box, {"mode": "center", "size_mm": [60, 40]})
    p = sel.points_m
    assert np.all(sel.normals[:, 2] > 0.99)
    np.testing.assert_allclose(p[:, :2].min(0), [-0.030, -0.490], atol=1.1e-3)
    np.testing.assert_allclose(p[:, :2].max(0), [0.030, -0.450], atol=1.1e-3)


@pytest.mark.parametrize("face, normal", [("top", (0, 0, 1)), ("front", (0, 1, 0)), ("back", (0, -1, 0)),
                                          ("right", (-1, 0, 0)), ("left", (1, 0, 0))])
def test_faces_in_front_of_the_robot(box, face, normal):
    # Box at y = -0.47 in front of the base: front faces +y (toward the origin); seen from the
    # base looking along -y, the right-hand side is -x.
    sel = _one(box, {"mode": "face", "face": face})
    np.testing.assert_allclose(sel.normals.mean(0), normal, atol=1e-6)


def test_faces_follow_the_workpiece_position_and_yaw():
    # Box to the robot's left (+x): front faces -x; looking along +x from the base, right is -y.
    side = box_points(centre_xy=(0.47, 0.0), yaw_rad=math.radians(20))
    front = _one(side, {"mode": "face", "face": "front"}).normals.mean(0)
    right = _one(side, {"mode": "face", "face": "right"}).normals.mean(0)
    c, s = math.cos(math.radians(20)), math.sin(math.radians(20))
    np.testing.assert_allclose(front, [-c, -s, 0], atol=1e-6)  # the -x face, yawed by 20 deg
    np.testing.assert_allclose(right, [s, -c, 0], atol=1e-6)


def test_edges_are_ordered_polylines_along_the_box_edges(box):
    regions = select_regions(box, parse_area({"mode": "edges"}))
    assert len(regions) >= 4
    for r in regions:
        line = r.polyline_m
        steps = np.linalg.norm(np.diff(line, axis=0), axis=1)
        assert steps.max() < 0.006                       # consecutive, not scattered
        direction = line[-1] - line[0]
        assert np.linalg.norm(direction) > 0.8 * steps.sum()  # straight edges, no back-and-forth
        # On an edge: two of |x|, |y - c|, z at their extreme values.
        d = np.abs(line - [0.0, -0.47, 0.0])
        at = (np.abs(d[:, 0] - 0.0635) < 0.003).astype(int) + (np.abs(d[:, 1] - 0.0495) < 0.003) \
            + (np.abs(line[:, 2] - 0.040) < 0.003)
        assert np.mean(at >= 2) > 0.9


def test_color_finds_the_spot_in_lab_and_names_the_nearest_colour():
    spot = ((0.02, 0.01), 0.012, (0.78, 0.12, 0.12))  # workpiece frame; base (0.02, -0.46)
    pts = box_points(spot=spot)
    regions = select_regions(pts, parse_area({"mode": "color", "rgb": [200, 30, 30], "tolerance": 15}))
    assert len(regions) == 1
    c = regions[0].points.points_m[:, :2].mean(0)
    np.testing.assert_allclose(c, [0.02, -0.46], atol=1e-3)
    with pytest.raises(EmptyRegionError, match=r"color \(rgb \[230, 80, 20\].*nearest colour present rgb \[199, 31, 31\] at Delta E 20.7"):
        select_regions(pts, parse_area({"mode": "color", "rgb": [230, 80, 20], "tolerance": 15}))


def test_lab_conversion_known_values():
    np.testing.assert_allclose(srgb_to_lab([1.0, 1.0, 1.0]), [100, 0, 0], atol=0.05)
    np.testing.assert_allclose(srgb_to_lab([1.0, 0.0, 0.0]), [53.24, 80.09, 67.20], atol=0.05)
    assert delta_e(srgb_to_lab([0.5, 0.5, 0.5]), srgb_to_lab([0.5, 0.5, 0.5])) == 0


def test_box_keeps_the_dominant_face(box):
    sel = _one(box, {"mode": "box", "min_mm": [-30, -480, 0], "max_mm": [30, -400, 100]})
    assert np.all(sel.normals[:, 2] > 0.99)  # mostly top; the front strip inside is dropped
    assert sel.points_m[:, 1].min() >= -0.4801


@pytest.mark.parametrize("area, pattern", [
    ({"mode": "box", "min_mm": [500, 500, 0], "max_mm": [600, 600, 100]}, r"box \(min_mm .*the workpiece spans"),
    ({"mode": "center", "size_mm": [60, 40], "top_tolerance_deg": 1}, None),
])
def test_empty_selections_name_the_mode_and_what_was_found(box, area, pattern):
    if pattern is None:
        tilted = box_points(yaw_rad=0.0)
        tilted = type(tilted)(tilted.points_m, tilted.normals @ np.array(
            [[1, 0, 0], [0, math.cos(0.2), -math.sin(0.2)], [0, math.sin(0.2), math.cos(0.2)]]).T, tilted.colors)
        with pytest.raises(EmptyRegionError, match=r"area center .*no top face"):
            select_regions(tilted, parse_area(area))
    else:
        with pytest.raises(EmptyRegionError, match=pattern):
            select_regions(box, parse_area(area))
