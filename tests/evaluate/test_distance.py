"""Synthetic ground truth for the distance-to-CAD evaluation: known offsets, known areas."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

from cadless.camera import CameraIntrinsics
from cadless.errors import InputError
from cadless.evaluate.distance import (
    CadModel,
    CameraView,
    TablePlane,
    align,
    align_with_info,
    distance_report,
    evaluate_output,
    load_cad,
    measure_distances,
    read_matrix_file,
    read_truth,
    visible_mask,
    visible_surface_samples,
)
from cadless.geometry import look_at, make_transform, rotvec_to_matrix, transform_points

# The papers' metal box, 127 x 99 x 40 mm, resting on the table z = 0 in front of the robot.
SIZE = np.array([0.127, 0.099, 0.040])
ORIGIN = np.array([0.40, -0.05, 0.0])
CENTRE = ORIGIN + SIZE / 2
TOP_Z = SIZE[2]


def box_cad() -> CadModel:
    """The box as a 12-triangle closed mesh with outward winding."""
    m = o3d.geometry.TriangleMesh.create_box(*SIZE)
    return CadModel(np.asarray(m.vertices) + ORIGIN, np.asarray(m.triangles), source="box")


@pytest.fixture(scope="module")
def cad() -> CadModel:
    return box_cad()


def area_top() -> float:
    return float(SIZE[0] * SIZE[1])


def area_sides() -> float:
    return float(2 * (SIZE[0] + SIZE[1]) * SIZE[2])


def top_down_view(max_incidence_deg: float = 75.0) -> CameraView:
    cam2base = look_at(CENTRE + [0.0, 0.0, 0.46], CENTRE, up=(1.0, 0.0, 0.0))
    return CameraView(cam2base, CameraIntrinsics(640, 480, 600.0, 600.0, 319.5, 239.5), 0.1, 1.5, max_incidence_deg)


def ring_views(n: int = 4, radius: float = 0.35, height: float = 0.40) -> list[CameraView]:
    views = []
    for a in np.linspace(0.0, 2 * np.pi, n, endpoint=False):
        eye = CENTRE + [radius * np.cos(a), radius * np.sin(a), height]
        views.append(CameraView(look_at(eye, CENTRE), CameraIntrinsics(1280, 720, 920.0, 920.0, 639.5, 359.5), 0.15, 2.0))
    return views


# ----------------------------------------------------------------------------- distances


def test_offset_along_normals_gives_exact_mean(cad):
    pts, nrm = cad.sample_surface(0.001, rng=1)
    # Outward winding: every normal points away from the box centre.
    assert np.all(np.einsum("ij,ij->i", pts - CENTRE, nrm) > 0)
    res = measure_distances(pts + 0.0005 * nrm, cad, align="none", rng=2)
    r = res.report
    assert r["to_cad"]["mean"] == pytest.approx(0.0005, abs=1e-5)
    assert r["to_cad"]["max"] == pytest.approx(0.0005, abs=1e-5)
    assert r["to_cad_signed"]["mean"] == pytest.approx(0.0005, abs=1e-5)  # outside
    assert r["to_cad_signed"]["outside_fraction"] == 1.0
    inside = distance_report(pts - 0.0005 * nrm, cad, rng=2)
    assert inside["to_cad_signed"]["mean"] == pytest.approx(-0.0005, abs=1e-5)
    assert res.to_cad_m.shape == (len(pts),)
    assert r["points"] == len(pts)
    assert set(r["to_cad"]) == {"min", "mean", "median", "rms", "max", "p50", "p90", "p95", "p99"}
    h = r["histogram"]
    assert len(h["edges_m"]) == 41 and len(h["counts"]) == 40
    assert h["edges_m"][-1] == pytest.approx(0.010) and h["edges_m"][1] == pytest.approx(0.00025)
    assert sum(h["counts"]) == len(pts)
    assert h["counts"][2] == len(pts)  # 0.5 mm falls in [0.5, 0.75) mm
    json.dumps(r)  # JSON-ready


def test_histogram_last_bin_is_open(cad):
    pts, nrm = cad.sample_surface(0.003, rng=3)
    r = distance_report(pts + 0.05 * nrm, cad, rng=3)  # 50 mm away
    assert r["histogram"]["counts"][-1] == len(pts)


def test_point_cloud_cad_uses_nearest_points(cad):
    dense, _ = cad.sample_surface(0.0005, rng=4)
    cloud_cad = CadModel(dense, None, source="cloud")
    assert not cloud_cad.is_mesh
    q = np.array([[CENTRE[0], CENTRE[1], TOP_Z + 0.002]])
    assert cloud_cad.distance(q)[0] == pytest.approx(0.002, abs=0.0005)
    assert cad.distance(q)[0] == pytest.approx(0.002, abs=1e-7)


# ----------------------------------------------------------------------------- alignment


def test_bbox_and_icp_recover_translation(cad):
    pts, _ = cad.sample_surface(0.001, rng=5)
    shift = np.array([0.002, -0.002, 0.001])  # 3 mm
    moved = pts + shift
    none = distance_report(moved, cad, rng=6)
    assert none["to_cad"]["mean"] > 0.0008
    aligned, recon2cad = align(moved, cad, "bbox")
    np.testing.assert_allclose(recon2cad[:3, 3], -shift, atol=5e-5)
    np.testing.assert_allclose(recon2cad[:3, :3], np.eye(3))
    a = align_with_info(moved, cad, "icp", rng=7)
    np.testing.assert_allclose(a.recon2cad[:3, 3], -shift, atol=5e-5)
    assert a.info["fitness"] > 0.99 and a.info["inlier_rmse_m"] < 5e-5
    r = distance_report(moved, cad, align="icp", rng=8)
    assert r["alignment"] == "icp" and r["to_cad"]["mean"] < 5e-5
    np.testing.assert_allclose(np.asarray(r["recon2cad"])[:3, 3], -shift, atol=5e-5)


def test_icp_recovers_5mm_and_rotation(cad):
    pts, _ = cad.sample_surface(0.0015, rng=9)
    rot = rotvec_to_matrix(np.radians([0.8, -0.5, 1.0]))
    true = make_transform(rot, CENTRE + [0.003, 0.004, 0.0] - rot @ CENTRE)  # 5 mm, ~1.4 deg
    aligned, recon2cad = align(transform_points(true, pts), cad, "icp", rng=10)
    err = recon2cad @ true
    np.testing.assert_allclose(err, np.eye(4), atol=5e-5)
    assert np.abs(aligned - pts).max() < 5e-5


def test_bbox_is_biased_when_the_bottom_is_missing(cad):
    # Documented limitation: no points below 10 mm -> the bbox centre is 5 mm too high.
    pts, _ = cad.sample_surface(0.001, rng=11)
    pts = pts[pts[:, 2] > 0.010]
    _, recon2cad = align(pts, cad, "bbox")
    assert recon2cad[2, 3] == pytest.approx(-0.005, abs=1e-4)


def test_unknown_alignment_is_an_input_error(cad):
    with pytest.raises(InputError, match="unknown method"):
        align(np.zeros((3, 3)), cad, "procrustes")


# ----------------------------------------------------------------------------- coverage


def test_coverage_of_top_face_only_equals_area_share(cad):
    pts, nrm = cad.sample_surface(0.0005, rng=12)
    top = pts[nrm[:, 2] > 0.5]
    thr = 0.001
    # Side samples within `thr` below the top edge are also covered: a strip of width thr.
    strip = 2 * (SIZE[0] + SIZE[1]) * thr
    whole = distance_report(top, cad, coverage_threshold_m=thr, rng=13, sample_spacing_m=0.0007)
    expected_whole = (area_top() + strip) / cad.area_m2
    assert whole["from_cad"]["coverage"] == pytest.approx(expected_whole, abs=0.01)
    assert whole["from_cad"]["coverage_within_1mm"] == whole["from_cad"]["coverage"]
    assert whole["from_cad"]["coverage_over"] == "whole CAD surface"

    visible = visible_surface_samples(cad, ring_views(), 0.0007, (TablePlane(),), rng=14)
    seen = distance_report(top, cad, visible_samples=visible, coverage_threshold_m=thr, rng=15)
    expected_seen = (area_top() + strip) / (area_top() + area_sides())
    assert seen["from_cad"]["coverage"] == pytest.approx(expected_seen, abs=0.02)
    assert seen["from_cad"]["coverage_over"] == "visible CAD surface"
    assert seen["from_cad"]["samples"] == len(visible)
    full = distance_report(pts, cad, visible_samples=visible, rng=16)
    assert full["from_cad"]["coverage_within_2mm"] == 1.0


def test_top_down_camera_sees_only_the_top(cad):
    spacing = 0.001
    vis = visible_surface_samples(cad, [top_down_view()], spacing, rng=17)
    assert np.all(vis[:, 2] > TOP_Z - 1e-6)
    assert len(vis) == pytest.approx(area_top() / spacing**2, rel=0.02)
    # Even at near-grazing incidence a camera above the centre cannot see the sides (the
    # box is in the way) nor the bottom.
    grazing = visible_surface_samples(cad, [top_down_view(89.9)], spacing, rng=17)
    assert np.all(grazing[:, 2] > TOP_Z - 1e-6)


def test_incidence_limit_decides_a_side_face(cad):
    # Looking straight down from 0.2 m beyond the +x side: that face is seen at 73.5-74.7 deg.
    eye = CENTRE + [0.2, 0.0, 0.46]
    cam2base = look_at(eye, eye - [0.0, 0.0, 1.0], up=(1.0, 0.0, 0.0))
    spacing = 0.001
    px_face = SIZE[1] * SIZE[2] / spacing**2

    def sides_seen(max_incidence_deg):
        view = CameraView(cam2base, CameraIntrinsics(640, 480, 600.0, 600.0, 319.5, 239.5), 0.1, 1.5, max_incidence_deg)
        vis = visible_surface_samples(cad, [view], spacing, (TablePlane(),), rng=18)
        side = vis[(vis[:, 2] < TOP_Z - 1e-6)]
        return side, vis

    side, _ = sides_seen(70.0)
    assert len(side) == 0
    side, vis = sides_seen(75.0)
    assert len(side) == pytest.approx(px_face, rel=0.05)
    assert np.allclose(side[:, 0], ORIGIN[0] + SIZE[0])  # only the +x face
    assert not np.any(vis[:, 2] == 0.0)  # the bottom (exactly z = 0) is never seen


def test_bottom_never_visible_with_table(cad):
    samples, normals = cad.sample_surface(0.001, rng=18)
    bottom = (samples[:, 2] < 1e-9) & (normals[:, 2] < -0.5)
    below = CameraView(look_at(CENTRE - [0.0, 0.0, 0.4], CENTRE, up=(1.0, 0.0, 0.0)),
                       CameraIntrinsics(1280, 720, 920.0, 920.0, 639.5, 359.5), 0.1, 2.0)
    views = ring_views() + [top_down_view(), below]
    no_table = visible_mask(cad, samples, normals, views)
    assert no_table[bottom].mean() > 0.9  # a camera under a glass table would see it
    with_table = visible_mask(cad, samples, normals, views, occluders=(TablePlane(0.0),))
    assert not with_table[bottom].any()
    assert with_table[~bottom].mean() > 0.99
    # Cameras above only: self-occlusion alone hides the bottom too.
    above = visible_mask(cad, samples, normals, ring_views())
    assert not above[bottom].any()


def test_visibility_needs_a_mesh():
    cloud = CadModel(np.random.default_rng(0).random((100, 3)), None, source="cloud.ply")
    with pytest.raises(InputError, match="cloud.ply"):
        visible_surface_samples(cloud, [top_down_view()], 0.001)


# ----------------------------------------------------------------------------- files


def test_read_matrix_file_text_and_json(tmp_path):
    m = make_transform(rotvec_to_matrix([0.1, -0.2, 0.3]), [0.5, -0.1, 0.02])
    text = tmp_path / "cad2base.txt"
    rows = "\n".join(" ".join(f"{x:.17g}" for x in row) + "  # row" for row in m)
    text.write_text("# cad2base, metres\n\n" + rows + "\n")
    np.testing.assert_allclose(read_matrix_file(text), m, atol=1e-12)
    nested = tmp_path / "m.json"
    nested.write_text(json.dumps(m.tolist()))
    np.testing.assert_allclose(read_matrix_file(nested), m)
    obj = tmp_path / "obj.json"
    obj.write_text(json.dumps({"cad2base": m.tolist(), "note": "measured"}))
    np.testing.assert_allclose(read_matrix_file(obj), m)


@pytest.mark.parametrize("content", [
    "2 0 0 0\n0 2 0 0\n0 0 2 0\n0 0 0 1\n",  # scaled: not rigid
    "1 0 0\n0 1 0\n0 0 1\n",  # 3x3
    '{"a": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]], "b": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}',
    "1 0 0 x\n",
])
def test_read_matrix_file_errors_name_the_file(tmp_path, content):
    f = tmp_path / "bad_matrix.txt"
    f.write_text(content)
    with pytest.raises(InputError, match="bad_matrix.txt"):
        read_matrix_file(f)


def test_read_matrix_file_missing(tmp_path):
    with pytest.raises(InputError, match="nope.txt"):
        read_matrix_file(tmp_path / "nope.txt")


def test_load_cad_mesh_and_placement(tmp_path, cad):
    m = o3d.geometry.TriangleMesh.create_box(*SIZE)
    m.compute_triangle_normals()
    stl = tmp_path / "box.stl"
    assert o3d.io.write_triangle_mesh(str(stl), m)
    cad2base = make_transform(rotvec_to_matrix([0.0, 0.0, 0.3]), ORIGIN)
    loaded = load_cad(stl, cad2base)
    assert loaded.is_mesh and len(loaded.triangles) == 12 and loaded.is_watertight
    assert loaded.area_m2 == pytest.approx(cad.area_m2, rel=1e-6)
    expected = transform_points(cad2base, np.asarray(m.vertices))
    gap = np.linalg.norm(loaded.vertices[:, None] - expected[None], axis=2).min(axis=1)
    assert len(loaded.vertices) == 8 and gap.max() < 1e-6  # STL duplicates merged


def test_load_cad_faceless_point_cloud(tmp_path):
    pts = np.random.default_rng(19).random((500, 3)) * 0.1
    ply = tmp_path / "cloud.ply"
    assert o3d.io.write_point_cloud(str(ply), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)))
    shift = make_transform(None, [0.0, 0.0, 0.5])
    model = load_cad(ply, shift)
    assert model.triangles is None and model.kind == "points"
    np.testing.assert_allclose(model.vertices, pts + [0, 0, 0.5], atol=1e-6)
    samples, normals = model.sample_surface(0.001)
    assert normals is None and len(samples) == 500
    r = distance_report(model.vertices[:100], model)
    assert r["to_cad"]["max"] == pytest.approx(0.0, abs=1e-9)
    assert r["from_cad"]["coverage_over"] == "CAD points" and r["from_cad"]["samples"] == 500


APC_BIN = Path("/work/shared/data/apc2016-shelf-scene0000/models/binB.ply")


@pytest.mark.skipif(not APC_BIN.is_file(), reason="APC 2016 data not present")
def test_load_cad_apc_bin_model():
    model = load_cad(APC_BIN)
    assert model.triangles is None and len(model.vertices) == 20566


def test_load_cad_errors(tmp_path):
    with pytest.raises(InputError, match="missing.stl"):
        load_cad(tmp_path / "missing.stl")
    empty = tmp_path / "empty.stl"
    empty.write_bytes(b"")
    with pytest.raises(InputError, match="empty.stl"):
        load_cad(empty)
    junk = tmp_path / "junk.ply"
    junk.write_text("this is not a mesh\n")
    with pytest.raises(InputError, match="junk.ply"):
        load_cad(junk)


# ----------------------------------------------------------------------------- evaluate


def _write_run(tmp_path: Path, points: np.ndarray) -> Path:
    out = tmp_path / "out"
    out.mkdir(parents=True)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    assert o3d.io.write_point_cloud(str(out / "workpiece.ply"), cloud)
    (out / "metrics.json").write_text(json.dumps({"format": "cadless-metrics", "version": 1, "frames": 4,
                                                  "pose_source": "robot", "accuracy": None}))
    return out


def _write_truth(tmp_path: Path) -> Path:
    truth = tmp_path / "scan" / "truth"
    truth.mkdir(parents=True)
    m = o3d.geometry.TriangleMesh.create_box(*SIZE)
    m.translate(ORIGIN)
    m.compute_triangle_normals()
    assert o3d.io.write_triangle_mesh(str(truth / "workpiece.stl"), m)
    views = ring_views()
    (truth / "truth.json").write_text(json.dumps({
        "format": "cadless-truth", "version": 1,
        "workpiece": {"stl": "workpiece.stl", "size_m": SIZE.tolist()},
        "table": {"height_m": 0.0, "normal": [0, 0, 1]},
        "camera": {"width": 1280, "height": 720, "fx": 920.0, "fy": 920.0, "cx": 639.5, "cy": 359.5,
                   "depth_scale": 1000.0, "min_range_m": 0.15, "max_range_m": 2.0},
        "errors": {"max_incidence_deg": 75},
        "frames": [{"cam2base": v.cam2base.tolist(), "flange2base": np.eye(4).tolist()} for v in views],
    }))
    return truth


def test_evaluate_output_with_truth(tmp_path, cad):
    pts, nrm = cad.sample_surface(0.001, rng=20)
    keep = nrm[:, 2] > -0.5  # a scan never sees the bottom
    out = _write_run(tmp_path, pts[keep] + 0.0005 * nrm[keep])
    truth = _write_truth(tmp_path)
    assert len(read_truth(truth).views) == 4
    acc = evaluate_output(out, truth_dir=truth)
    assert acc["to_cad"]["mean"] == pytest.approx(0.0005, abs=2e-5)
    assert acc["from_cad"]["coverage_within_2mm"] > 0.999
    assert acc["from_cad"]["coverage_over"] == "visible CAD surface"
    assert acc["cad"]["source"] == "truth" and acc["cad"]["views"] == 4
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["frames"] == 4 and metrics["pose_source"] == "robot"
    assert metrics["accuracy"]["to_cad"] == acc["to_cad"]
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temp file left


def test_evaluate_output_with_cad_file(tmp_path, cad):
    pts, nrm = cad.sample_surface(0.001, rng=21)
    keep = nrm[:, 2] > -0.5
    out = _write_run(tmp_path, pts[keep] + [0.001, 0.0, 0.0])
    m = o3d.geometry.TriangleMesh.create_box(*SIZE)
    m.compute_triangle_normals()
    stl = tmp_path / "part.stl"
    assert o3d.io.write_triangle_mesh(str(stl), m)
    placement = tmp_path / "cad2base.txt"
    placement.write_text("\n".join(" ".join(str(x) for x in row) for row in make_transform(None, ORIGIN)))
    acc = evaluate_output(out, cad_path=stl, cad2base=placement, align="bbox")
    assert acc["alignment"] == "bbox"
    assert acc["from_cad"]["coverage_over"] == "whole CAD surface"
    # Translation only: the bbox recovers x exactly here, since all sides were seen.
    assert acc["recon2cad"][0][3] == pytest.approx(-0.001, abs=5e-5)
    # Only the bottom is uncovered, less a 2 mm strip along its edges that the sides cover.
    strip = 2 * (SIZE[0] + SIZE[1]) * 0.002
    assert acc["from_cad"]["coverage"] == pytest.approx(1 - (area_top() - strip) / cad.area_m2, abs=0.01)


def test_evaluate_output_bad_input(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    truth = _write_truth(tmp_path)
    with pytest.raises(InputError, match="metrics.json"):
        evaluate_output(out, truth_dir=truth)
    (out / "metrics.json").write_text("{}")
    with pytest.raises(InputError, match="workpiece.ply"):
        evaluate_output(out, truth_dir=truth)
    out2 = _write_run(tmp_path / "b", np.random.default_rng(0).random((10, 3)))
    with pytest.raises(InputError, match="truth.json"):
        evaluate_output(out2, truth_dir=tmp_path / "nowhere")
    (truth / "workpiece.stl").unlink()
    with pytest.raises(InputError, match="workpiece.stl"):
        evaluate_output(out2, truth_dir=truth)
    with pytest.raises(InputError, match="exactly one"):
        evaluate_output(out2)
