"""The fast clearance query (cadless.robot.cellquery) against the plain definition.

:meth:`CellModel.clearance` proves groups of spheres far and measures only the rest;
:meth:`CellModel.clearance_reference` measures every sphere against every object. On a
synthetic cell with every kind of object (a 40 mm slab as the workpiece, a 150 mm block
beside it as the rest of the scene, the table, a keep-out box) and the camera on the
flange, random configurations near and far (some through the table and the part, some in
contact passes) must give the same clearance (within 1e-9 m), the same closest body and
the same closest object.
"""

from __future__ import annotations

import numpy as np
import pytest

from cadless.geometry import make_transform
from cadless.robot.cellmodel import OBJECTS, _heightmap_distance, cell_model
from cadless.robot.cellquery import sphere_map_lower
from cadless.robot.frames import HOME_JOINTS_RAD
from cadless.robot.kinematics import UR5E

TCP2FLANGE = make_transform(None, (0.0, 0.0, 0.100))
CAM2FLANGE = make_transform(np.diag([-1.0, -1.0, 1.0]), (0.0, -0.07, 0.04))
DOWN = np.diag([1.0, -1.0, -1.0])        # tool z = base -z


def _box_surface(lo, hi, step):
    g = np.stack(np.meshgrid(*[np.arange(a, b + 1e-9, step) for a, b in zip(lo, hi)]), -1).reshape(-1, 3)
    on = np.any((np.abs(g - lo) < 1e-9) | (np.abs(g - hi) < 1e-9), axis=1)
    return g[on]


@pytest.fixture(scope="module")
def cell():
    slab = _box_surface(np.array([-0.20, -0.55, 0.0]), np.array([0.20, -0.40, 0.04]), 0.004)
    block = _box_surface(np.array([0.24, -0.52, 0.0]), np.array([0.27, -0.44, 0.15]), 0.004)
    boxes = np.array([[[-0.45, -0.60, 0.0], [-0.35, -0.45, 0.30]]])
    return cell_model(slab, TCP2FLANGE, scene_points_m=np.vstack([slab, block]),
                      table_plane=np.array([0, 0, 1.0, 0.0]), cam2flange=CAM2FLANGE, keepout_boxes_m=boxes)


def _configurations(n, rng):
    """Half random joints about the home posture (arm anywhere, often through the table),
    half inverse kinematics of tool poses over and into the slab, block and box."""
    home = np.asarray(HOME_JOINTS_RAD, float)
    wild = home + rng.uniform(-1.5, 1.5, size=(n // 2, 6))
    near = []
    while len(near) < n - len(wild):
        p = rng.uniform((-0.45, -0.62, -0.01), (0.30, -0.36, 0.20))
        a = rng.uniform(-0.6, 0.6)
        tilt = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]]) @ DOWN
        sols = UR5E.inverse(make_transform(tilt, p) @ np.linalg.inv(TCP2FLANGE), home)
        if len(sols):
            near.append(sols[rng.integers(len(sols))])
    return np.vstack([wild, np.array(near)])


def test_without_table_scene_or_camera_the_fast_clearance_is_the_plain_one():
    """The workpiece alone (no table, an empty scene map, no boxes, no camera)."""
    slab = _box_surface(np.array([-0.20, -0.55, 0.0]), np.array([0.20, -0.40, 0.04]), 0.004)
    bare = cell_model(slab, TCP2FLANGE)
    q = _configurations(600, np.random.default_rng(5))
    touch = np.arange(len(q)) % 2 == 0
    c, body, obj = bare.clearance(q, touch)
    c_ref, body_ref, obj_ref = bare.clearance_reference(q, touch)
    assert np.abs(c - c_ref).max() <= 1e-9 and np.array_equal(body, body_ref) and np.array_equal(obj, obj_ref)
    assert (c_ref < bare.cutoff_m).mean() > 0.2 and (c_ref < 0).sum() > 20


@pytest.mark.parametrize("seed", [0, 1])
def test_fast_clearance_equals_the_plain_definition(cell, seed):
    rng = np.random.default_rng(seed)
    q = _configurations(1200, rng)
    touch = rng.random(len(q)) < 0.5
    for contact in (None, touch):
        c, body, obj = cell.clearance(q, contact)
        c_ref, body_ref, obj_ref = cell.clearance_reference(q, contact)
        within = c_ref < cell.cutoff_m
        assert np.abs(c - c_ref).max() <= 1e-9
        assert np.array_equal(body, body_ref) and np.array_equal(obj, obj_ref)
        # The check is not empty: near and colliding configurations, every object closest somewhere.
        assert within.mean() > 0.3 and (c_ref < 0).sum() > 50
        assert set(OBJECTS[o] for o in obj_ref[within]) == set(OBJECTS)
    # Batches give the same answer as single configurations (the chunks and rounds).
    one = np.array([cell.clearance(q[i:i + 1], touch[i:i + 1])[0][0] for i in range(0, len(q), 97)])
    assert np.abs(one - cell.clearance_reference(q[::97], touch[::97])[0]).max() <= 1e-9


def test_the_template_path_gives_the_plain_definition_too(cell):
    """Where a far sphere's plain value is not exactly the cutoff (a radius whose reach less
    it rounds below the cutoff), every measured group is compared with the per-sphere
    template instead of the two rounds: forced here on the same cell."""
    import dataclasses

    forced = dataclasses.replace(cell, spheres=cell.spheres)          # a fresh model: its own plan
    forced.__dict__["_plan"] = dataclasses.replace(forced._plan, uniform=False)
    q = _configurations(400, np.random.default_rng(7))
    touch = np.arange(len(q)) % 3 == 0
    c, body, obj = forced.clearance(q, touch)
    c_ref, body_ref, obj_ref = cell.clearance_reference(q, touch)
    assert np.abs(c - c_ref).max() <= 1e-9 and np.array_equal(body, body_ref) and np.array_equal(obj, obj_ref)


def test_map_lower_bound_is_below_the_exact_distance_and_exact_where_it_says(cell):
    rng = np.random.default_rng(3)
    hm, layers, b = cell.maps[0], cell.layers[0], cell._plan.bounds[0]
    pts = rng.uniform((-0.30, -0.65, -0.02), (0.30, -0.30, 0.20), size=(20000, 3))
    exact_d = _heightmap_distance(hm, layers, pts, b.reach_m)
    lower, exact = sphere_map_lower(b, hm.heights_m, layers, pts)
    assert np.all(lower <= exact_d + 1e-12)
    assert np.array_equal(lower[exact], exact_d[exact])
    # The bound is useful: most points are decided without the layered distance, and where
    # it is not exact it is within a cell of the truth for most near points.
    assert exact.mean() > 0.3
    near = ~exact & (exact_d < cell.cutoff_m)
    gap = exact_d[near] - lower[near]
    assert near.sum() > 100 and np.quantile(gap, 0.9) < hm.cell_m
