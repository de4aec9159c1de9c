"""Pass modifiers (order, join, minimum length), lead arcs and raster order: geometry and idempotence."""

from __future__ import annotations

import math

import numpy as np
import pytest
from synthetic_scenes import box_points

from cadless.toolpath.job import parse_path, plan_job_from
from cadless.toolpath.modifiers import LEAD_TAG, LeadArcs, ProjectToSurface, SurfaceIndex
from cadless.toolpath.passes import JoinClose, MinSegmentLength, OrderPasses, reversed_pass, travel_m
from cadless.toolpath.plan import plan_trajectory
from cadless.toolpath.types import ToolPath

UP = np.array([0.0, 0.0, 1.0])


def _line(a, b, spacing=0.002, z=0.04):
    a, b = np.r_[a, z], np.r_[b, z]
    k = max(1, int(math.ceil(np.linalg.norm(b - a) / spacing)))
    p = a + (b - a) * np.linspace(0, 1, k + 1)[:, None]
    return ToolPath.contact_only(p, np.tile(UP, (len(p), 1)), "t")


@pytest.fixture(scope="module")
def noisy_box():
    return box_points(noise_m=0.0003, rng=1)


def test_order_two_opt_beats_nearest_neighbour_and_is_idempotent():
    # Parallel lines 5 mm apart, shuffled: the best open path is the snake (travel 5 mm per line).
    rng = np.random.default_rng(0)
    lines = [_line((-0.02, -0.47 + 0.005 * k), (0.02, -0.47 + 0.005 * k)) for k in range(8)]
    shuffled = [lines[i] if rng.random() < 0.5 else reversed_pass(lines[i]) for i in rng.permutation(8)]
    greedy = OrderPasses(max_rounds=0)(shuffled)
    best = OrderPasses()(shuffled)
    assert travel_m(best) <= travel_m(greedy) + 1e-12
    assert travel_m(best) == pytest.approx(7 * 0.005, abs=1e-9)
    again = OrderPasses()(best)
    assert travel_m(again) == pytest.approx(travel_m(best))
    assert all(np.array_equal(a.positions_m, b.positions_m) for a, b in zip(again, best))


def test_raster_order_never_reverses_a_line():
    lines = [_line((-0.02, -0.47 + 0.005 * k), (0.02, -0.47 + 0.005 * k)) for k in range(5)]
    out = OrderPasses(reverse=False)(lines[::-1])
    assert all(p.positions_m[-1, 0] > p.positions_m[0, 0] for p in out)


def test_join_close_bridges_small_gaps_on_the_surface_only(noisy_box):
    a, b = _line((-0.02, -0.47), (0.0, -0.47)), _line((0.004, -0.47), (0.02, -0.47))
    project = ProjectToSurface(SurfaceIndex(noisy_box))
    joined = JoinClose(0.005, 0.002, project)([a, b])
    assert len(joined) == 1
    steps = np.linalg.norm(np.diff(joined[0].positions_m, axis=0), axis=1)
    assert steps.max() <= 0.002 + 1e-6
    assert len(JoinClose(0.003, 0.002, project)([a, b])) == 2              # farther than the distance
    twice = JoinClose(0.005, 0.002, project)(joined)
    assert len(twice) == 1 and np.array_equal(twice[0].positions_m, joined[0].positions_m)
    # Off the part (beyond x = 63.5 mm): nothing to project onto, no join.
    c, d = _line((0.05, -0.47), (0.062, -0.47)), _line((0.070, -0.47), (0.09, -0.47))
    assert len(JoinClose(0.01, 0.002, project)([c, d])) == 2


def test_min_segment_length_drops_short_passes():
    long_, short = _line((-0.02, -0.47), (0.02, -0.47)), _line((0.0, -0.45), (0.004, -0.45))
    assert MinSegmentLength(0.01)([long_, short]) == [long_]
    assert MinSegmentLength(0.01)([short]) == [short]                      # never all of them
    assert MinSegmentLength(0.0)([long_, short]) == [long_, short]
    once = MinSegmentLength(0.01)([long_, short, long_])
    assert MinSegmentLength(0.01)(once) == once                            # idempotent


def test_lead_arcs_are_tangent_quarter_circles_on_the_surface(noisy_box):
    # Two lines of a snake: the lead-in curves towards the second line (into the area).
    a = _line((-0.02, -0.47), (0.02, -0.47)).positions_m
    b = _line((0.02, -0.465), (-0.02, -0.465)).positions_m
    p = np.vstack([a, b])
    path = ToolPath.contact_only(p, np.tile(UP, (len(p), 1)), "t")
    mod = LeadArcs(0.005, 0.002, ProjectToSurface(SurfaceIndex(noisy_box)))
    out = mod(path)
    k = len(out) - len(path)
    assert k >= 2 * 4 and LEAD_TAG in out.tags
    lead_in = out.positions_m[: k // 2]
    # The arc: radius 5 mm about (start + 5 mm toward the second line), on the surface.
    centre = p[0] + [0.0, 0.005, 0.0]
    r = np.linalg.norm((lead_in - centre)[:, :2], axis=1)
    assert np.abs(r - 0.005).max() < 3e-4 and np.abs(lead_in[:, 2] - 0.04).max() < 3e-4
    np.testing.assert_allclose(lead_in[0, :2], p[0, :2] + [-0.005, 0.005], atol=3e-4)   # touch-down off the pass
    # Arriving along the pass's direction (+x): the last arc step is nearly along +x.
    step = out.positions_m[k // 2] - lead_in[-1]
    assert step[0] / np.linalg.norm(step) > math.cos(math.radians(25))
    assert mod(out) is out                                                   # idempotent
    assert LeadArcs(0.0, 0.002)(path) is path


def test_lead_arc_leaving_the_part_is_not_added(noisy_box):
    # A line ending 1 mm before the box's +x edge: the lead-out arc would run off the part.
    path = _line((0.03, -0.47), (0.0625, -0.47))
    out = LeadArcs(0.005, 0.002, ProjectToSurface(SurfaceIndex(noisy_box)))(path)
    assert np.all(out.positions_m[:, 0] <= 0.0636)


def test_raster_order_and_leads_in_a_plan(noisy_box):
    job = plan_job_from(area={"mode": "center", "size_mm": [40, 30]},
                        path={"order": "raster", "lead_mm": 4, "min_segment_mm": 10})
    traj = plan_trajectory(noisy_box, job)
    segs = traj.split()
    assert len(segs) >= 6                                   # one per raster line
    for s in segs:
        c = s.positions_m[s.contact]
        main = c[len(c) // 2 - 3: len(c) // 2 + 3]
        assert main[-1, 0] > main[0, 0]                     # all the same direction (+u: base +x)
    snake = plan_trajectory(noisy_box, plan_job_from(area={"mode": "center", "size_mm": [40, 30]}))
    assert snake.n_segments == 1
    # The waypoint bound of a segment holds with the arcs.
    (seg,) = plan_trajectory(noisy_box, plan_job_from(area={"mode": "center", "size_mm": [40, 30]},
                                                      path={"lead_mm": 10, "max_waypoints": 100})).split()
    assert 80 <= seg.contact.sum() <= 100
    # ... and the arcs are there: the first contact is 10 mm off the first line's start, across it.
    c = seg.positions_m[seg.contact]
    assert abs(abs(c[0, 1] - c[8, 1]) - 0.010) < 0.002


def test_new_path_keys_are_read_and_checked():
    p = parse_path({"layout": "chart", "order": "raster", "lead_mm": 5, "min_segment_mm": 10, "join_mm": 3})
    assert (p.layout, p.order) == ("chart", "raster")
    assert (p.lead_m, p.min_segment_m, p.join_m) == pytest.approx((0.005, 0.010, 0.003))
    d = parse_path({})
    assert (d.layout, d.order, d.lead_m, d.min_segment_m, d.join_m) == ("surface", "snake", 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match=r"path.order: expected one of snake, raster, got 'zigzag'"):
        parse_path({"order": "zigzag"})
    with pytest.raises(ValueError, match=r"path.layout: expected one of surface, chart"):
        parse_path({"layout": 3})
    with pytest.raises(ValueError, match=r"path.lead_mm: expected a number >= 0"):
        parse_path({"lead_mm": -1})
    with pytest.raises(ValueError, match=r"path.lead_mm: expected .*50"):
        parse_path({"lead_mm": 2000})
