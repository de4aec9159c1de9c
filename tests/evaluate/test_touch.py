"""Touch-stop on known surfaces: the touched heights are exact."""

import numpy as np
import pytest

from cadless.errors import EmptyRegionError, InputError
from cadless.evaluate.touch import TouchConfig, touch_report, touch_stop


def _box(lo, hi):
    v = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])], float)
    f = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1), (2, 3, 7), (2, 7, 6),
         (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)]
    return v, np.array(f)


def test_flat_top_exact_heights():
    v, f = _box((-0.05, -0.5, 0.0), (0.05, -0.4, 0.04))
    rng = np.random.default_rng(0)
    p = np.column_stack([rng.uniform(-0.04, 0.04, 50), rng.uniform(-0.49, -0.41, 50), 0.04 + rng.normal(0, 1e-3, 50)])
    down = np.tile([0.0, 0.0, -1.0], (50, 1))
    res = touch_stop(p, down, v, f)
    assert res.hit.all()
    np.testing.assert_allclose(res.touched_base_m[:, 2], 0.04, atol=1e-6)
    np.testing.assert_allclose(res.height_error_m, p[:, 2] - 0.04, atol=1e-6)
    np.testing.assert_allclose(res.touched_base_m[:, :2], p[:, :2], atol=1e-9)
    rep = touch_report(res)
    assert rep["abs_error_m"]["max"] == pytest.approx(np.abs(p[:, 2] - 0.04).max(), abs=1e-6)
    assert rep["signed_error_m"]["mean"] == pytest.approx((p[:, 2] - 0.04).mean(), abs=1e-6)


def test_tilted_plane_along_tool_z():
    # Plane z = 0.1 + 0.2 x, probed along a tilted tool z: touched point on the plane.
    v = np.array([[-0.1, -0.1, 0.08], [0.1, -0.1, 0.12], [0.1, 0.1, 0.12], [-0.1, 0.1, 0.08]])
    f = np.array([[0, 1, 2], [0, 2, 3]])
    z = np.array([0.1, 0.0, -1.0])
    z /= np.linalg.norm(z)
    p = np.array([[0.0, 0.0, 0.105], [0.05, 0.02, 0.105]])
    res = touch_stop(p, np.tile(z, (2, 1)), v, f)
    t = res.touched_base_m
    np.testing.assert_allclose(t[:, 2], 0.1 + 0.2 * t[:, 0], atol=1e-6)
    np.testing.assert_allclose(np.cross(t - p, z), 0.0, atol=1e-7)  # on the tool-z line
    np.testing.assert_allclose(res.height_error_m, p[:, 2] - t[:, 2], atol=1e-9)


def test_miss_and_errors():
    v, f = _box((0, 0, 0), (0.01, 0.01, 0.01))
    res = touch_stop([[1.0, 1.0, 0.01]], [[0, 0, -1.0]], v, f, TouchConfig(max_travel_m=0.05))
    assert not res.hit.any() and np.isnan(res.height_error_m[0])
    with pytest.raises(EmptyRegionError):
        touch_report(res)
    with pytest.raises(InputError):
        touch_stop([[0, 0, 0]], [[0, 0, 0]], v, f)


def _front_face_probe(offset_m, tilt_deg, n=50):
    """Waypoints ``offset_m`` in front of the box's front face (y = -0.4), tool z into it tilted
    ``tilt_deg`` (per waypoint) downward about base x."""
    v, f = _box((-0.05, -0.5, 0.0), (0.05, -0.4, 0.04))
    rng = np.random.default_rng(1)
    p = np.column_stack([rng.uniform(-0.04, 0.04, n), np.full(n, -0.4 + offset_m), rng.uniform(0.01, 0.03, n)])
    a = np.radians(np.broadcast_to(tilt_deg, (n,)))
    z = np.column_stack([np.zeros(n), -np.cos(a), -np.sin(a)])
    return p, z, v, f


def test_front_face_error_along_the_tool_axis_and_the_tool_angle():
    # The case: base z sees almost nothing of a 0.31 mm error on a front face.
    p, z, v, f = _front_face_probe(0.00031, 7.0)
    res = touch_stop(p, z, v, f)
    assert res.hit.all()
    t = 0.00031 / np.cos(np.radians(7.0))
    np.testing.assert_allclose(res.along_tool_error_m, t, atol=1e-7)
    np.testing.assert_allclose(res.height_error_m, t * np.sin(np.radians(7.0)), atol=1e-7)
    np.testing.assert_allclose(np.degrees(res.tool_angle_rad), 7.0, atol=1e-4)
    rep = touch_report(res)
    assert rep["tool_axis_error_m"]["mean"] == pytest.approx(t, abs=1e-7)
    assert rep["abs_error_m"]["mean"] == pytest.approx(t * np.sin(np.radians(7.0)), abs=1e-7)
    assert rep["tool_angle_rad"]["max"] == pytest.approx(np.radians(7.0), abs=1e-6)
    assert rep["verdict"]["ok"] and rep["verdict"]["problems"] == []


@pytest.mark.parametrize("offset_m, tilts, problem", [
    (0.004, 0.0, "along the tool axis by up to 4.00 mm"),           # the whole path 4 mm short of the face
    (0.0002, 15.0, "off the true surface normal by up to 15.0"),    # tilted everywhere
    (0.0002, [25.0] + [1.0] * 49, "off the true surface normal by up to 25.0"),   # one beyond twice the limit
    (0.0002, [15.0] + [1.0] * 49, None),                            # one outlier within twice the limit
])
def test_touch_verdicts(offset_m, tilts, problem):
    res = touch_stop(*_front_face_probe(offset_m, tilts))
    verdict = touch_report(res)["verdict"]
    if problem is None:
        assert verdict["ok"], verdict
    else:
        assert not verdict["ok"] and len(verdict["problems"]) == 1 and problem in verdict["problems"][0], verdict
    # The angle is not judged where the caller says so (edge passes).
    assert touch_report(res, judge_angle=np.zeros(len(res.hit), bool))["verdict"]["ok"] == (offset_m < 0.003)


def test_edge_areas_are_found_by_their_labels_in_the_config(tmp_path):
    from cadless.evaluate.touch import edge_area_labels

    cfg = tmp_path / "config.yaml"
    cfg.write_text("job:\n  area: {mode: center}\n  areas:\n  - {mode: edges, label: rim}\n  - {mode: face, face: top}\n"
                   "  - {mode: edges}\n")
    assert edge_area_labels(cfg) == {"rim", "edges"}
    cfg.write_text("job:\n  area: {mode: center}\n")
    assert edge_area_labels(cfg) == {"edges"}
    assert edge_area_labels(tmp_path / "missing.yaml") == {"edges"}


def test_a_waypoint_past_a_step_edge_is_judged_by_the_pad(tmp_path):
    """A pass on the upper face of a step (z = 40 mm for x < 0, 32 mm beyond) whose last waypoint
    lies 0.8 mm past the edge (the reconstruction's error there): the probe line runs down to
    the lower face, 8 mm on; the 20 mm pad still rests on the upper face. The probe's figures
    stay, the verdict passes with the pad and fails without it."""
    from cadless.evaluate.touch import pad_radius_m

    v1, f1 = _box((-0.06, -0.03, 0.0), (0.0, 0.03, 0.04))
    v2, f2 = _box((0.0, -0.03, 0.0), (0.06, 0.03, 0.032))
    v, f = np.vstack([v1, v2]), np.vstack([f1, f2 + len(v1)])
    x = np.r_[np.linspace(-0.05, -0.002, 49), 0.0008]
    p = np.column_stack([x, np.zeros(50), np.full(50, 0.0404)])
    down = np.tile([0.0, 0.0, -1.0], (50, 1))
    res = touch_stop(p, down, v, f)
    assert res.along_tool_error_m[-1] == pytest.approx(0.0084, abs=1e-6)    # the probe: 8 mm on
    assert res.pad_along_tool_error_m[-1] == pytest.approx(0.0004, abs=1e-6)  # the pad: on the upper face
    rep = touch_report(res)
    assert rep["tool_axis_error_m"]["max"] == pytest.approx(0.0084, abs=1e-6)
    assert rep["verdict"]["ok"] and rep["verdict"]["pad_cleared"] == 1, rep["verdict"]
    probe_only = touch_report(touch_stop(p, down, v, f, TouchConfig(pad_radius_m=0.0)))["verdict"]
    assert not probe_only["ok"] and "8.40 mm" in probe_only["problems"][0]
    # A waypoint 7 mm above the face (beyond twice the limit) is not cleared: the pad is 7 mm off too.
    p[-1, 0], p[-1, 2] = -0.001, 0.047
    assert not touch_report(touch_stop(p, down, v, f))["verdict"]["ok"]
    # The pad radius is the job's tool's.
    cfg = tmp_path / "config.yaml"
    cfg.write_text("job:\n  tool: {radius_mm: 35}\n")
    assert pad_radius_m(cfg, 0.02) == pytest.approx(0.035)
    cfg.write_text("job:\n  area: {mode: center}\n")
    assert pad_radius_m(cfg, 0.02) == 0.02


def test_a_riser_under_the_pad_beside_the_pass_is_judged_by_the_pad():
    """A pass on the lower face of the same step, 10 mm beside the 8 mm riser: the probe line
    touches the lower face (0.3 mm), the 20 mm pad meets the riser's top 8 mm earlier: blocked,
    and the verdict fails. 25 mm away (beyond the pad) it passes."""
    v1, f1 = _box((-0.06, -0.03, 0.0), (0.0, 0.03, 0.04))
    v2, f2 = _box((0.0, -0.03, 0.0), (0.06, 0.03, 0.032))
    v, f = np.vstack([v1, v2]), np.vstack([f1, f2 + len(v1)])
    p = np.column_stack([np.full(30, 0.010), np.linspace(-0.02, 0.02, 30), np.full(30, 0.0323)])
    down = np.tile([0.0, 0.0, -1.0], (30, 1))
    res = touch_stop(p, down, v, f)
    np.testing.assert_allclose(res.along_tool_error_m, 0.0003, atol=1e-6)
    np.testing.assert_allclose(res.pad_along_tool_error_m, -0.0077, atol=1e-6)
    np.testing.assert_allclose(res.pad_off_face_m, 0.008, atol=1e-6)
    verdict = touch_report(res)["verdict"]
    assert not verdict["ok"] and verdict["pad_blocked"] == 30 and "7.70 mm" in verdict["problems"][0], verdict
    p[:, 0] = 0.025
    verdict = touch_report(touch_stop(p, down, v, f))["verdict"]
    assert verdict["ok"] and verdict["pad_blocked"] == 0, verdict
