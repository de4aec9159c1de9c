"""Passes laid out on the surface (issue 14 item 6): stepover and coverage measured on the true surface.

Exact synthetic surfaces (tests/synthetic_scenes.py) with depth-like noise on the points, and
one small simulated scan of ``cylinder_lying``; the truth is the analytic surface. Targets: stepover within 10 % of the requested value on a
60 deg slope and on a cylinder's side, coverage of the selected area >= 95 % at the tool
width (a round pad as wide as the stepover, centred on the path).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from synthetic_scenes import (
    box_points,
    coverage,
    cylinder_side_points,
    dome_points,
    line_offsets,
    roof_points,
)

from cadless import o3d_adapter
from cadless.cli import main
from cadless.scan.simulate import SimConfig, simulate
from cadless.select.registry import select_regions
from cadless.spatial import KDTree
from cadless.toolpath.develop import develop
from cadless.toolpath.job import plan_job_from
from cadless.toolpath.plan import plan_area
from cadless.toolpath.planners import layout, make_chart, plan_zigzag, surface_extents

STEPOVER = 0.005
R_CYL = 0.035


def _plan(points, area, **path):
    aj = plan_job_from(area=area, path=path).areas[0]
    segs = plan_area(points, aj)
    return [s.positions_m[s.contact] for s in segs]


@pytest.fixture(scope="module")
def cylinder():
    return cylinder_side_points(noise_m=0.0003, rng=2), cylinder_side_points(step_m=0.0005)


def _cylinder_arc_m(c):
    """Arc length around the axis from the top line, on the true cylinder."""
    return R_CYL * np.arctan2(c[:, 1] + 0.47, c[:, 2] - R_CYL)


CYL_AREA = {"mode": "face", "face": "top", "top_tolerance_deg": 65}


def test_cylinder_side_stepover_and_coverage_on_the_surface(cylinder):
    pts, truth = cylinder
    passes = _plan(pts, CYL_AREA)
    c = np.vstack(passes)
    # On the surface: the waypoints sit on the true cylinder (depth noise 0.3 mm averaged out).
    assert np.abs(np.hypot(c[:, 1] + 0.47, c[:, 2] - R_CYL) - R_CYL).max() < 3e-4
    lines = line_offsets(passes, _cylinder_arc_m)
    gaps = np.diff(lines)
    # Lines run along the axis across the whole 120 deg (73 mm) of arc, 5 mm apart on the
    # surface (spread evenly: 4.8 mm here), also on the flanks that slope 50-60 deg.
    assert len(lines) >= 14 and lines[0] < -0.030 and lines[-1] > 0.030
    assert np.all(np.abs(gaps - STEPOVER) <= 0.1 * STEPOVER), gaps
    flank = np.abs(lines[1:] + lines[:-1]) / 2 > R_CYL * math.radians(50)
    assert flank.sum() >= 2 and np.all(np.abs(gaps[flank] - STEPOVER) <= 0.1 * STEPOVER)
    assert coverage(truth.points_m, passes, STEPOVER / 2) >= 0.95


def test_the_flat_chart_layout_misses_the_stepover_on_the_cylinder(cylinder):
    """The layout before issue 14: the test above fails on it (the stepover grows to 7 mm)."""
    pts, truth = cylinder
    passes = _plan(pts, CYL_AREA, layout="chart")
    gaps = np.diff(line_offsets(passes, _cylinder_arc_m))
    assert gaps.max() > 1.3 * STEPOVER
    assert coverage(truth.points_m, passes, STEPOVER / 2) < 0.9


def test_cylinder_passes_around_the_axis(cylinder):
    """Lines around the cylinder (angle_deg 90): stepover along the axis, spacing along the arcs."""
    pts, truth = cylinder
    passes = _plan(pts, CYL_AREA, angle_deg=90)
    c = np.vstack(passes)
    gaps = np.diff(line_offsets(passes, lambda p: p[:, 0]))
    assert len(gaps) >= 28 and np.all(np.abs(gaps - STEPOVER) <= 0.1 * STEPOVER)
    arc = _cylinder_arc_m(c)
    assert arc.min() < -0.030 and arc.max() > 0.030           # each line wraps over the 120 deg
    assert coverage(truth.points_m, passes, STEPOVER / 2) >= 0.95


def test_60_degree_slope_beside_a_flat_top():
    """A flat top with a 60 deg chamfer, one area: 5 mm on both faces and across the crease."""
    pts, _ = roof_points(noise_m=0.0002, rng=4)
    truth, _ = roof_points(step_m=0.0005)
    area = {"mode": "face", "face": "top", "top_tolerance_deg": 70}
    passes = _plan(pts, area)
    lines = line_offsets(passes, _roof_s)
    gaps = np.diff(lines)
    assert (lines > 0.022).sum() >= 4                          # lines on the slope
    assert np.all(np.abs(gaps - STEPOVER) <= 0.1 * STEPOVER), gaps
    assert coverage(truth.points_m, passes, STEPOVER / 2) >= 0.95
    chart = np.diff(line_offsets(_plan(pts, area, layout="chart"), _roof_s))
    assert chart.max() > 1.1 * STEPOVER                        # the flat projection: up to 6 mm


def _roof_s(c):
    """The true surface coordinate of each waypoint: across the flat top, then down the slope."""
    y, z = c[:, 1] + 0.47, c[:, 2]
    return np.where(y > 0.020 + 1e-4, 0.020 + np.hypot(y - 0.020, 0.06 - z), y)


def test_dome_is_covered():
    """A spherical cap (doubly curved: rows and columns measured on it, passes overlap a little)."""
    pts = dome_points()
    area = {"mode": "face", "face": "top", "top_tolerance_deg": 60}
    passes = _plan(pts, area)
    top = pts.normals[:, 2] >= math.cos(math.radians(60))
    assert coverage(pts.points_m[top], passes, STEPOVER / 2) >= 0.95
    assert coverage(pts.points_m[top], _plan(pts, area, layout="chart"), STEPOVER / 2) < 0.9


def test_flat_faces_keep_the_paths_of_the_chart_layout():
    """On a plane the development is the chart: the same raster lines within 0.1 mm."""
    pts = box_points(noise_m=0.0003, rng=1)
    rng = np.random.default_rng(5)
    tilt = pts.normals + rng.normal(0, math.radians(2), pts.normals.shape)   # reconstructed normals: 2 deg noise
    pts = type(pts)(pts.points_m, tilt / np.linalg.norm(tilt, axis=1, keepdims=True), pts.colors)
    aj = plan_job_from(area={"mode": "face", "face": "top"}).areas[0]
    (region,) = select_regions(pts, aj.area)
    (surf,) = plan_zigzag(region, aj.path)
    (flat,) = plan_zigzag(region, replace(aj.path, layout="chart"))
    d_sf, _ = KDTree(flat.positions_m).query(surf.positions_m, k=1)
    d_fs, _ = KDTree(surf.positions_m).query(flat.positions_m, k=1)
    assert abs(len(surf) - len(flat)) <= 0.02 * len(flat)
    assert np.percentile(d_sf, 95) < 1e-4 and np.percentile(d_fs, 95) < 1e-4


def test_development_is_an_isometry_of_the_cylinder_and_inverts():
    pts = cylinder_side_points()
    aj = plan_job_from(area=CYL_AREA).areas[0]
    (region,) = select_regions(pts, aj.area)
    chart = make_chart(region, None)
    dev = develop(chart, region)
    uv = chart.to_uvw(pts.points_m)[:, :2]
    us = dev.forward(uv)
    # S is the arc length around the axis (from the top line), U the length along it.
    arc = _cylinder_arc_m(pts.points_m)
    sign = np.sign(np.corrcoef(us[:, 1], arc)[0, 1])
    assert np.abs(sign * us[:, 1] - arc).max() < 2e-4
    assert np.abs(np.abs(us[:, 0]) - np.abs(uv[:, 0])).max() < 1e-4
    np.testing.assert_allclose(dev.inverse(us), uv, atol=2e-6)
    lay = layout(region, aj.path)
    np.testing.assert_allclose(lay.points_us, us)
    # The waypoint budget is checked on the surface's extent (the arc, not its chord).
    ext_u, ext_v = surface_extents(region, aj.path)
    # (+-60 deg of arc; from the mean slope, an over-estimate by 4 % here)
    assert ext_u == pytest.approx(0.16, rel=0.01) and ext_v == pytest.approx(2 * R_CYL * math.radians(60), rel=0.06)
    assert surface_extents(region, replace(aj.path, layout="chart"))[1] == pytest.approx(2 * R_CYL * math.sin(
        math.radians(60)), rel=0.01)


def test_development_inverts_on_a_dome():
    pts = dome_points()
    aj = plan_job_from(area={"mode": "face", "face": "top", "top_tolerance_deg": 60}).areas[0]
    (region,) = select_regions(pts, aj.area)
    chart = make_chart(region, None)
    dev = develop(chart, region)
    uv = chart.to_uvw(region.points.points_m)[:, :2]
    us = dev.forward(uv)
    np.testing.assert_allclose(dev.forward(dev.inverse(us)), us, atol=1e-5)
    # Longer on the surface than in the chart, and not by more than the 60 deg slope allows.
    r = np.abs(us[:, 1]) / np.maximum(np.abs(uv[:, 1]), 1e-9)
    big = np.abs(uv[:, 1]) > 0.01
    assert np.all(r[big] >= 1 - 1e-3) and np.all(r[big] <= 1 / math.cos(math.radians(62)))


@pytest.fixture(scope="module")
def reconstructed_cylinder(tmp_path_factory):
    """A reconstructed ``cylinder_lying`` (the analytic part of the tests above, scanned: d415, 5 views)."""
    root = tmp_path_factory.mktemp("cylinder-scan")
    scan, out = root / "scan", root / "run"
    simulate(scan, SimConfig(workpiece="cylinder_lying", views=5, image_scale=0.35, preset="d415", seed=3),
             progress=False)
    assert main(["run", str(scan), "--out", str(out), "--voxel-mm", "2"]) == 0
    return o3d_adapter.read_points(out / "workpiece.ply")


def test_reconstructed_cylinder_side_stepover(reconstructed_cylinder):
    """On the scan: lines 5 mm +-10 % apart on the true cylinder; the uncovered rest lies at the
    selection's borders (the reconstruction rounds the end caps), so coverage is a little lower."""
    truth = cylinder_side_points(step_m=0.0005)
    passes = _plan(reconstructed_cylinder, {"mode": "face", "face": "top", "top_tolerance_deg": 60})
    lines = line_offsets(passes, _cylinder_arc_m)
    gaps = np.diff(lines)
    assert len(lines) >= 14 and np.all(np.abs(gaps - STEPOVER) <= 0.1 * STEPOVER), gaps
    assert coverage(truth.points_m, passes, STEPOVER / 2) >= 0.93
    flat = _plan(reconstructed_cylinder, {"mode": "face", "face": "top", "top_tolerance_deg": 60}, layout="chart")
    assert np.diff(line_offsets(flat, _cylinder_arc_m)).max() > 1.3 * STEPOVER
