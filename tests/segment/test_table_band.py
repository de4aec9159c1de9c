"""The table band keeps the foot of a side face and no table (issue 15: coverage at the table).

The papers' extraction removes everything within 2 mm of the table plane, and with it the
lowest 2 mm of every side face. Checked twice against ground truth: on synthetic points
(a box's side face whose vertices reach down to the table, beside table points with steep
normals and ridges beside the foot), and on a simulated D415 scan of the papers' box at
half resolution, fused by the pipeline.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from cadless.config import RunConfig
from cadless.evaluate.distance import load_cad, read_truth, visible_mask
from cadless.geometry import AxisBox
from cadless.o3d_adapter import read_mesh
from cadless.pipeline import run
from cadless.scan.sim_options import SimOptions, sim_config_from_options
from cadless.scan.simulate import simulate
from cadless.segment.workpiece import ExtractionConfig, extract_workpiece
from cadless.spatial import KDTree
from cadless.surface import PointSet

VOXEL_M = 0.0013
AREA = AxisBox([-0.15, -0.15, -0.05], [0.15, 0.15, 0.2])
PAPERS_CUT = ExtractionConfig(min_height_m=0.002, uniform_spacing_m=0)


def _synthetic(rng):
    """Table (0.1 mm noise, up normals), a 60 x 40 x 30 mm box whose +x face reaches the
    table, table points with steep normals away from the box, a ridge 3 mm beside its foot
    and points at its foot facing 30 deg down.

    Returns the points, their normals, and index masks (foot of the +x face, steep table)."""
    xy = rng.uniform(-0.14, 0.14, (30000, 2))
    xy = xy[~((np.abs(xy[:, 0]) < 0.035) & (np.abs(xy[:, 1]) < 0.025))]
    table = np.column_stack([xy, rng.normal(0.0, 0.0001, len(xy))])
    g = np.arange(-0.03, 0.03, VOXEL_M)
    top = np.array([[x, y, 0.03] for x in g for y in g if abs(y) < 0.02])
    zs = np.arange(0.3 * VOXEL_M, 0.03, VOXEL_M)                       # face vertices every voxel
    side = np.array([[0.03 + rng.normal(0, 1e-4), y, z] for y in g if abs(y) < 0.02 for z in zs])
    steep = np.column_stack([rng.uniform(-0.12, -0.06, (300, 2)), rng.uniform(0.0006, 0.0019, 300)])
    ridge = np.column_stack([np.full(40, 0.033), np.linspace(-0.015, 0.015, 40), np.full(40, 0.0013)])
    # at the face, facing 30 deg down: the fused table under an overhang, not a foot
    under = np.column_stack([np.full(40, 0.0303), np.linspace(-0.015, 0.015, 40), np.full(40, 0.0012)])
    pts = np.vstack([table, top, side, steep, ridge, under])
    tilt = np.radians(60.0)
    normals = np.vstack([np.tile([0, 0, 1.0], (len(table) + len(top), 1)), np.tile([1.0, 0, 0], (len(side), 1)),
                         np.tile([np.sin(tilt), 0, np.cos(tilt)], (len(steep) + len(ridge), 1)),
                         np.tile([np.cos(np.radians(30.0)), 0, -0.5], (len(under), 1))])
    i_side = len(table) + len(top)
    foot = np.zeros(len(pts), bool)
    foot[i_side:i_side + len(side)] = side[:, 2] < 0.002
    not_part = np.zeros(len(pts), bool)
    not_part[:len(table)] = True
    not_part[i_side + len(side):] = True
    return pts, normals, foot, not_part


def test_synthetic_foot_kept_and_no_table_point():
    pts, normals, foot, not_part = _synthetic(np.random.default_rng(4))
    scene = PointSet(pts, normals, np.full((len(pts), 3), 0.5))
    kept = extract_workpiece(scene, AREA, ExtractionConfig(uniform_spacing_m=0), rng=0,
                             voxel_size_m=VOXEL_M).workpiece.points_m
    index = {tuple(p) for p in np.round(kept, 9)}
    is_kept = np.array([tuple(p) in index for p in np.round(pts, 9)])
    # the face's vertices above the table's noise (4 x 0.1 mm) are kept, no table point is
    assert is_kept[foot & (pts[:, 2] > 0.0006)].all()
    assert not is_kept[not_part].any()
    # the papers' cut loses the whole foot
    cut = extract_workpiece(scene, AREA, PAPERS_CUT, rng=0, voxel_size_m=VOXEL_M).workpiece.points_m
    assert cut[:, 2].min() > 0.002


@pytest.fixture(scope="module")
def box_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("band")
    simulate(d / "scan", sim_config_from_options(SimOptions(workpiece="box", image_scale=0.5, seed=0,
                                                            preset="d415")), progress=False)
    run(d / "scan", d / "run", RunConfig(seed=0))
    return d


def test_simulated_box_foot_within_2_mm_and_no_table(box_run):
    d = box_run
    truth = read_truth(d / "scan" / "truth")
    cad = load_cad(truth.stl_path)
    s, n = cad.sample_surface(0.0005, np.random.default_rng(0))
    up = np.asarray(truth.table.normal)
    h = truth.table.height_of(s)
    seen = visible_mask(cad, s, n, truth.views, (truth.table,))
    foot = s[seen & (np.abs(n @ up) < 0.3) & (h < 0.0015)]            # the lowest 1.5 mm of the side faces
    m = json.loads((d / "run" / "metrics.json").read_text())
    mesh = read_mesh(d / "run" / "model.ply")
    scene = PointSet(np.asarray(mesh.vertices_m), np.asarray(mesh.normals), np.asarray(mesh.colors))
    area = AxisBox(m["working_area"]["min_m"], m["working_area"]["max_m"])

    def extract(cfg):
        return extract_workpiece(scene, area, cfg, 0, None, m["model"]["voxel_size_m"]).workpiece.points_m

    def foot_within_2mm(w):
        return float(np.mean(KDTree(w).query(foot)[0] <= 0.002))

    band, cut = extract(ExtractionConfig()), extract(PAPERS_CUT)
    assert len(foot) > 1000
    assert foot_within_2mm(band) > 0.95          # 99.7 % measured
    assert foot_within_2mm(cut) < 0.75           # 56.4 %: the band costs the foot
    d_band, h_band = cad.distance(band), truth.table.height_of(band)
    low = h_band < 0.002
    assert low.sum() > 100                       # the foot points are there ...
    assert not (low & (h_band < 0.001) & (d_band > 0.001)).any()   # ... and no table beside the part
    assert np.mean(d_band[low] > 0.001) < 0.02
    # no outlier worse than those the fused surface already has above the band; p95 unchanged
    assert d_band[low].max() < cad.distance(cut).max() + 0.0002
    assert abs(np.percentile(d_band, 95) - np.percentile(cad.distance(cut), 95)) < 2e-5
