"""Planner and modifier invariants on synthetic surfaces with exact geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest
from synthetic_scenes import box_points, cylinder_top_points

from cadless.robot.frames import check_reachable_path
from cadless.robot.safety import check_trajectory
from cadless.toolpath.job import parse_path, parse_process, plan_job_from
from cadless.toolpath.modifiers import (
    ApproachRetract,
    AttachProcess,
    Orient,
    ProjectToSurface,
    Resample,
    SurfaceIndex,
)
from cadless.toolpath.plan import plan_trajectory
from cadless.toolpath.types import APPROACH, CONTACT, RETRACT, ToolPath


@pytest.fixture(scope="module")
def noisy_box():
    return box_points(noise_m=0.0003, rng=1)


def _raster_lines(coord, tol=0.0005, min_points=10):
    """Positions of the raster lines: clusters (within tol) of at least min_points waypoints."""
    v = np.sort(coord)
    groups = np.split(v, np.flatnonzero(np.diff(v) > tol) + 1)
    return np.array([g.mean() for g in groups if len(g) >= min_points])


def _contact(seg):
    return seg.positions_m[seg.contact]


def test_default_job_is_the_contract_default():
    job = plan_job_from()
    (aj,) = job.areas
    assert aj.area.mode == "center" and aj.area.size_m == pytest.approx((0.060, 0.040))
    assert aj.path.pattern == "zigzag" and aj.path.stepover_m == pytest.approx(0.005)
    assert aj.path.point_spacing_m == pytest.approx(0.002)
    assert aj.process.speed_m_s == pytest.approx(0.020) and aj.process.force_n == 10.0


def test_zigzag_spacing_coverage_and_surface(noisy_box):
    job = plan_job_from()
    traj = plan_trajectory(noisy_box, job)
    (seg,) = traj.split()
    c = _contact(seg)
    steps = np.linalg.norm(np.diff(c, axis=0), axis=1)
    assert steps.max() <= 0.002 * 1.001 and steps.min() >= 0.002 / 4      # uniform, no near-duplicates
    assert abs(np.median(steps) - 0.002) < 1e-4
    # On the surface (z = 40 mm; noise 0.3 mm is averaged out) and square to it.
    assert np.abs(c[:, 2] - 0.040).max() < 0.0002
    assert np.degrees(np.arccos(-seg.tool_z[seg.contact][:, 2])).max() < 2.0
    # Covers the 60 x 40 mm area: a square tool as wide as the stepover (5 mm) centred on the
    # path reaches every point of it (the outer lines sit up to 1 mm further in, off the
    # noisy border: EDGE_TOL_M).
    g = np.stack(np.meshgrid(np.linspace(-0.03, 0.03, 61), np.linspace(-0.49, -0.45, 41)), -1).reshape(-1, 2)
    d = np.min(np.abs(g[:, None, :] - c[None, :, :2]).max(axis=2), axis=1)
    assert d.max() <= 0.0025 + 0.001 + 0.0005  # + one 0.5 mm footprint cell
    # ... and stays inside it, inset by half a stepover.
    assert np.abs(c[:, 0]).max() <= 0.0275 + 1e-3 and np.abs(c[:, 1] + 0.47).max() <= 0.0175 + 1e-3
    # Raster lines 5 mm apart along the long side (x).
    lines = _raster_lines(c[:, 1])
    assert len(lines) == 8 and np.all(np.diff(lines) <= 0.005 + 1e-4) and np.all(np.diff(lines) > 0.0045)


def test_every_waypoint_has_speed_and_force_approach_and_retract_force_zero(noisy_box):
    traj = plan_trajectory(noisy_box, plan_job_from(process={"speed_mm_s": 30, "force_n": 12}))
    (seg,) = traj.split()
    assert seg.kind[0] == APPROACH and seg.kind[-1] == RETRACT and np.all(seg.kind[1:-1] == CONTACT)
    assert seg.force_n[0] == 0 and seg.force_n[-1] == 0 and np.all(seg.force_n[1:-1] == 12.0)
    assert np.all(seg.speed_m_s > 0)
    assert seg.speed_m_s[1] == pytest.approx(0.005)            # touch-stop
    assert np.all(seg.speed_m_s[2:-1] == pytest.approx(0.030))
    # Approach 20 mm above the first contact, along the normal.
    np.testing.assert_allclose(seg.positions_m[0] - seg.positions_m[1], [0, 0, 0.020], atol=2e-4)
    check_trajectory(traj, plan_job_from().limits)
    joints = check_reachable_path(traj)
    assert joints.shape == (len(seg), 6) and np.all(np.isfinite(joints))


def test_waypoint_bound_grows_the_spacing(noisy_box):
    job = plan_job_from(area={"mode": "face", "face": "top"}, path={"max_waypoints": 150})
    (seg,) = plan_trajectory(noisy_box, job).split()
    assert seg.contact.sum() <= 150
    steps = np.linalg.norm(np.diff(_contact(seg), axis=0), axis=1)
    assert steps.min() > 0.002  # no dense clusters: the whole pass is coarser


def test_curved_surface_waypoints_on_surface_and_normal():
    crown = cylinder_top_points()
    (seg,) = plan_trajectory(crown, plan_job_from(area={"mode": "face", "face": "top"})).split()
    c, z = _contact(seg), seg.tool_z[seg.contact]
    r = np.hypot(c[:, 0], c[:, 2] - (0.06 - 0.1))
    assert np.abs(r - 0.1).max() < 1e-4                        # on the cylinder
    true_n = np.column_stack([c[:, 0], np.zeros(len(c)), c[:, 2] + 0.04]) / r[:, None]
    ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", -z, true_n), -1, 1)))
    assert ang.mean() < 1.0 and ang.max() < 3.0


def test_several_areas_are_separate_segments(noisy_box):
    job = plan_job_from(areas=[{"mode": "center", "size_mm": [30, 20]},
                               {"mode": "face", "face": "front", "process": {"force_n": 5}},
                               {"mode": "edges"}])
    traj = plan_trajectory(noisy_box, job)
    assert traj.n_segments >= 3
    assert traj.split()[0].label == "center" and traj.split()[1].label == "face front"
    assert traj.split()[1].force_n[traj.split()[1].contact].max() == 5.0
    assert all(s.label.startswith("edges") for s in traj.split()[2:])
    check_reachable_path(traj)


def test_spot_pattern_spirals_over_the_spot():
    pts = box_points(spot=((0.0, 0.0), 0.012, (0.78, 0.12, 0.12)))
    job = plan_job_from(area={"mode": "color", "rgb": [200, 30, 30], "tolerance": 15}, path={"pattern": "spot"})
    (seg,) = plan_trajectory(pts, job).split()
    c = _contact(seg)
    r = np.hypot(c[:, 0], c[:, 1] + 0.47)
    assert r[0] < 1e-3 and r.max() <= 0.012 - 0.0025 + 1e-3    # from the centre out, inside the spot
    assert np.all(np.diff(r[2:]) > -0.001)                      # outward


def _line_path():
    x = np.linspace(0.0, 0.05, 11)
    p = np.column_stack([x, np.full_like(x, -0.47), np.full_like(x, 0.04)])
    p = np.vstack([p, [[0.05, -0.465, 0.04], [0.0, -0.465, 0.04]]])
    return ToolPath.contact_only(p, np.tile([0, 0, 1.0], (len(p), 1)), "line")


@pytest.mark.parametrize("make", [
    lambda: Resample(0.002),
    lambda: Resample(0.003, max_waypoints=20),
    lambda: AttachProcess(parse_process({"speed_mm_s": 25})),
])
def test_modifiers_are_idempotent(make):
    mod = make()
    once = mod(_line_path())
    twice = mod(once)
    np.testing.assert_allclose(twice.positions_m, once.positions_m, atol=1e-12)
    np.testing.assert_allclose(twice.speed_m_s, once.speed_m_s)
    np.testing.assert_array_equal(twice.kind, once.kind)


def test_orient_and_approach_are_idempotent():
    path = AttachProcess(parse_process({}))(Resample(0.002)(_line_path()))
    o1 = Orient()(path)
    o2 = Orient()(o1)
    np.testing.assert_allclose(o1.rotations, o2.rotations)
    a = ApproachRetract(0.02, 0.1, 0.05)
    a1 = a(o1)
    a2 = a(a1)
    assert len(a1) == len(o1) + 2 and len(a2) == len(a1)
    np.testing.assert_allclose(a1.positions_m, a2.positions_m)


def test_project_twice_changes_nothing_measurable(noisy_box):
    surf = SurfaceIndex(noisy_box)
    p = _line_path().with_(positions_m=_line_path().positions_m + [0, 0, 0.0007])
    proj = ProjectToSurface(surf)
    once = proj(p)
    twice = proj(once)
    assert np.abs(once.positions_m[:, 2] - 0.04).max() < 2e-4
    assert np.abs(twice.positions_m - once.positions_m).max() < 2e-5


def test_path_options_are_checked():
    with pytest.raises(ValueError, match=r"path.pattern: expected one of zigzag, spot, edge, got 'spiral'"):
        parse_path({"pattern": "spiral"})
    with pytest.raises(ValueError, match=r"path.stepover_mm: expected a number > 0"):
        parse_path({"stepover_mm": 0})
    angle = parse_path({"angle_deg": 90})
    assert angle.angle_rad == pytest.approx(math.pi / 2)


def test_raster_angle_turns_the_lines(noisy_box):
    (seg,) = plan_trajectory(noisy_box, plan_job_from(path={"angle_deg": 90})).split()
    c = _contact(seg)
    lines = _raster_lines(c[:, 0])
    assert 11 <= len(lines) <= 13  # lines along y now: 60 mm / 5 mm stepover
    assert np.all(np.diff(lines) <= 0.005 + 1e-4)
