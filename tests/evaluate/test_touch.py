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
