"""What the scan missed and the views that see it, against the simulator's truth (issue 15).

One deliberately poor scan (4 views of the papers' half rectangle at half resolution)
of the papers' box, run once; the views the rescan proposes are simulated with the same
seed and merged into the run. Figures are checked in millimetres and square millimetres
against the true box (127 x 99 x 40 mm, its back face 0.5195 m from the robot base).
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from cadless.config import RunConfig
from cadless.errors import InputError, ScanFormatError
from cadless.evaluate.gaps import gap_detection, truth_surface
from cadless.pipeline import run
from cadless.rescan import load_run_gaps, rescan
from cadless.robot.clearance import ClearanceSpheres
from cadless.robot.kinematics import UR5E
from cadless.scan.folder import read_scan
from cadless.scan.merge import merge_scans
from cadless.scan.plan import read_scan_plan
from cadless.scan.sim_options import SimOptions, sim_config_from_options
from cadless.scan.simulate import simulate

BOX_BACK_Y_M = -0.5195
BOX_FACE_M2 = {"top": 0.127 * 0.099, "front": 0.127 * 0.040, "back": 0.127 * 0.040}


@pytest.fixture(scope="module")
def rounds(tmp_path_factory):
    d = tmp_path_factory.mktemp("rescan")
    opts = dict(workpiece="box", image_scale=0.5, seed=0, preset="d415")
    simulate(d / "scan1", sim_config_from_options(SimOptions(views=4, **opts)), progress=False)
    run1 = run(d / "scan1", d / "run1", RunConfig(seed=0))
    res = rescan(d / "run1", 3)
    simulate(d / "scan2", sim_config_from_options(SimOptions(plan=str(res.path), **opts)), progress=False)
    run2 = run(merge_scans([read_scan(d / "scan1"), read_scan(d / "scan2")]), d / "run2", RunConfig(seed=0))
    return d, run1.metrics, res, run2.metrics


def test_gaps_json_names_the_unseen_back_face(rounds):
    d, m1, _, _ = rounds
    doc = json.loads((d / "run1" / "gaps.json").read_text())
    assert doc["format"] == "cadless-gaps" and doc["frame"] == "base" and m1["gaps"]["file"] == "gaps.json"
    unseen = [p for p in doc["patches"] if p["kind"] == "unseen" and p["on"] == "workpiece"]
    back = max(unseen, key=lambda p: p["area_m2"])
    # the half rectangle never looks at the far side: its hole is the largest, on the back face
    assert back["face"] == "back" and "no view saw it" in back["why"]
    assert abs(back["centre_m"][1] - BOX_BACK_Y_M) < 0.005 and back["normal"][1] < -0.9
    assert 0.3 * BOX_FACE_M2["back"] < back["area_m2"] < 1.2 * BOX_FACE_M2["back"]
    t = doc["totals"]
    assert math.isclose(t["coverage_estimate"], t["seen_workpiece_m2"] / (t["seen_workpiece_m2"]
                                                                          + t["unseen_workpiece_m2"]), abs_tol=1e-4)
    # the estimate is near the truth: the true unseen share of the box (no bottom) is 5080 / 30653 mm^2
    assert 0.80 < t["coverage_estimate"] < 0.95


def test_gap_detection_agrees_with_truth(rounds):
    d, _, _, _ = rounds
    a = load_run_gaps(d / "run1").analysis
    det = gap_detection(a, truth_surface(d / "scan1" / "truth", None))
    assert det["unobserved_true_m2"] == pytest.approx(BOX_FACE_M2["back"], rel=0.05)
    assert det["recall"] >= 0.85 and det["false_share"] < 0.10, det


def test_rescan_plan_is_executable_and_aims_at_gaps(rounds):
    d, _, res, _ = rounds
    plan = read_scan_plan(res.path)
    assert res.path == d / "run1" / "rescan-plan.json" and 1 <= len(plan.views) <= 3
    scan = read_scan(d / "scan1")
    assert np.allclose(plan.cam2flange, scan.cam2flange)
    wp = load_run_gaps(d / "run1").analysis.workpiece.points_m
    checker = ClearanceSpheres(wp, (0.0, 0.0, 1.0), 0.0, plan.cam2flange)
    for v in plan.views:
        assert np.allclose(UR5E.forward(v.joints_rad), v.flange2base, atol=1e-6)
        assert UR5E.check_reachable(v.flange2base, v.joints_rad).ok
        assert checker.pose_reason(v.joints_rad) is None
        cam = v.flange2base @ plan.cam2flange
        dist = np.linalg.norm(wp - cam[:3, 3], axis=1)
        assert dist.min() > 0.45  # the D415 at 1280x720 sees nothing nearer
        assert v.expected_gain_m2 > 100e-6 and v.reason
        # it looks at the workpiece: its centre within the field of view
        to_c = wp.mean(axis=0) - cam[:3, 3]
        assert cam[:3, 2] @ to_c / np.linalg.norm(to_c) > math.cos(math.radians(30))


def test_merged_run_covers_more_of_the_true_surface(rounds):
    d, m1, res, m2 = rounds
    assert m2["frames"] == m1["frames"] + len(res.proposal.views)
    g1, g2 = m1["gaps"], m2["gaps"]
    # The estimate counts the far side no view reaches, and it moves with the poses of the
    # merged run (hybrid: 0.899 -> 0.904 or -> 0.925 for two calibrations of the same views,
    # the true coverage the same): it must not fall; the gain is judged on the truth below.
    assert g2["coverage_estimate"] >= g1["coverage_estimate"]
    assert [grp["scans"] for grp in g2["coverage_by_group"]] == [1, 2]
    assert g2["single_view_m2"] < 0.5 * g1["single_view_m2"]
    from cadless.evaluate.gaps import reachable_coverage
    from cadless.o3d_adapter import read_points

    s = truth_surface(d / "scan1" / "truth", None)
    before = reachable_coverage(read_points(d / "run1" / "workpiece.ply").points_m, s)["scan_visible"]
    after = reachable_coverage(read_points(d / "run2" / "workpiece.ply").points_m, s)["scan_visible"]
    # The back face the first scan never saw (5080 of 30653 mm^2 of the box) is seen now:
    # 96.9 -> 98.5-98.6 % of the true surface within 2 mm.
    assert after > before + 0.01 and after > 0.95


def test_rescan_refuses_bad_input(rounds, tmp_path):
    d, _, _, _ = rounds
    with pytest.raises(InputError, match="not a finished run folder"):
        rescan(tmp_path, 3)
    with pytest.raises(InputError, match="exists"):
        rescan(d / "run1", 3)
    with pytest.raises(InputError, match="views"):
        rescan(d / "run1", 0, out_file=tmp_path / "p.json")
    assert not (tmp_path / "p.json").exists()


def test_merge_refuses_another_hand_eye(rounds, tmp_path):
    import dataclasses

    d, _, _, _ = rounds
    a = read_scan(d / "scan1")
    moved = a.cam2flange.copy()
    moved[0, 3] += 0.002
    with pytest.raises(ScanFormatError, match="same hand-eye"):
        merge_scans([a, dataclasses.replace(a, cam2flange=moved)])
    m = merge_scans([a, a])
    assert len(m.frames) == 2 * len(a.frames) and [f.index for f in m.frames] == list(range(len(m.frames)))
    assert m.meta["merged"]["frames"] == [len(a.frames)] * 2


def test_clearance_spheres_against_table_and_scene():
    from cadless.scan.simulate import DEFAULT_CAM2FLANGE

    checker = ClearanceSpheres(np.array([[0.0, -0.47, 0.04]]), (0.0, 0.0, 1.0), 0.0, DEFAULT_CAM2FLANGE)
    q = UR5E.inverse(np.array([[1, 0, 0, 0.0], [0, -1, 0, -0.47], [0, 0, -1, 0.6], [0, 0, 0, 1.0]]))
    assert len(q) and checker.pose_reason(q[0]) is None  # flange 0.6 m over the part, looking down
    low = UR5E.inverse(np.array([[1, 0, 0, 0.0], [0, -1, 0, -0.47], [0, 0, -1, 0.15], [0, 0, 0, 1.0]]))
    assert any("scanned scene" in (checker.pose_reason(x) or "") or "table" in (checker.pose_reason(x) or "")
               for x in low)


def test_cli_rescan_and_run_add(rounds, tmp_path, capsys):
    from cadless.cli import main

    d, _, _, _ = rounds
    assert main(["rescan", str(d / "run1"), "--views", "2", "--out", str(tmp_path / "p.json")]) == 0
    out = capsys.readouterr().out
    assert "view 1: +" in out and "plan written" in out and len(read_scan_plan(tmp_path / "p.json").views) <= 2
    assert main(["run", str(d / "scan1"), "--add", str(d / "scan2"), "--out", str(tmp_path / "run")]) == 0
    out = capsys.readouterr().out
    assert "2 scan(s):" in out


def test_job_area_hole_is_warned_and_closed_by_one_rescan(rounds, tmp_path):
    """The right face (as seen from the robot) has small unseen pockets near the table after the
    poor scan; with it as the work area they are warnings, the rescan aims at them first, and
    after one round the work area has no hole (the unseen back face, out of the area and out of
    reach, stays)."""
    import dataclasses

    from cadless.config import job_from_dict

    d, _, _, _ = rounds
    job = job_from_dict({"area": {"mode": "face", "face": "right"}})
    cfg = dataclasses.replace(RunConfig(seed=0), job=job)
    m1 = run(d / "scan1", tmp_path / "run1", cfg).metrics
    holes = [w for w in m1["warnings"] if "work area has a hole" in w]
    assert holes and m1["gaps"]["job_area"]["holes"] == len(holes)
    assert all("right face" in w or "back face" in w for w in holes)
    res = rescan(tmp_path / "run1", 3)
    assert "in the job's work area" in res.proposal.views[0].reason
    opts = dict(workpiece="box", image_scale=0.5, seed=0, preset="d415", plan=str(res.path))
    simulate(tmp_path / "scan2", sim_config_from_options(SimOptions(**opts)), progress=False)
    m2 = run(merge_scans([read_scan(d / "scan1"), read_scan(tmp_path / "scan2")]), tmp_path / "run2", cfg).metrics
    assert m2["gaps"]["job_area"]["holes"] == 0, m2["warnings"]
    assert m2["gaps"]["unseen_workpiece_m2"] > 0.001  # the back face: a hole, but not the job's


def test_cadless_plan_warns_of_holes_in_the_new_jobs_area(rounds, tmp_path, monkeypatch):
    import shutil

    from cadless import pipeline
    from cadless.config import job_from_dict
    from cadless.pipeline import replan

    d, m1, _, _ = rounds
    assert m1["gaps"]["job_area"]["holes"] == 0  # the default job: the top face's centre, fully seen
    shutil.copytree(d / "run1", tmp_path / "run")
    # Working this 40 mm face square-on brings the camera into the table, which the collision
    # check (issue 14) refuses; this test is about the gap warning: plan against the part alone.
    monkeypatch.setattr(pipeline, "_replan_scene", lambda *a: None)
    res = replan(tmp_path / "run", job_from_dict({"area": {"mode": "face", "face": "right"}}), overwrite=True)
    holes = [w for w in res.warnings if "work area has a hole" in w]
    assert holes
    doc = json.loads((tmp_path / "run" / "gaps.json").read_text())
    assert doc["job_area"]["labels"] == ["face"] and doc["totals"]["job_area"]["holes"] == len(holes)
    assert "What the scan missed" in (tmp_path / "run" / "report.html").read_text()


def test_the_runs_overlapped_gap_analysis_equals_the_sequential_one(rounds):
    """analyse_gaps finds the frontier on another thread while the workpiece's views are found:
    the same analysis as observing and assembling one after the other, random draws for the
    patches' points included (the unseen patches draw before the weak ones)."""
    from cadless import o3d_adapter
    from cadless.config import load_run_config
    from cadless.gaps.analyse import analyse_gaps, assemble_gaps, point_areas_m2, surface_tolerance_m
    from cadless.gaps.job_area import job_area
    from cadless.gaps.observed import observe_surface
    from cadless.gaps.patches import MAX_PATCH_POINTS
    from cadless.gaps.space import carve_space
    from cadless.geometry import AxisBox
    from cadless.pipeline import _table_from_metrics
    from cadless.poses.io import read_poses
    from cadless.scan.folder import FrameLoader

    d, m1, _, _ = rounds
    run1, scan = d / "run1", read_scan(d / "scan1")
    cfg = load_run_config(run1 / "config.yaml")
    # 2 mm voxels: the back face's hole holds more elements than a patch keeps, so the unseen
    # patches draw from the generator too, before the weak ones do
    gc = dataclasses.replace(cfg.gaps, space=dataclasses.replace(
        cfg.gaps.space, voxel_size_m=0.002, noise_m_per_m2=float(cfg.fusion.noise_m_per_m2))).check()
    frames, cam2base = read_poses(run1 / "poses.json")
    depths = [FrameLoader(scan).result()[1][i] for i in frames]
    workpiece, model = o3d_adapter.read_points(run1 / "workpiece.ply"), o3d_adapter.read_mesh(run1 / "model.ply")
    volume = AxisBox(m1["working_area"]["min_m"], m1["working_area"]["max_m"])
    table, job, cam = _table_from_metrics(m1, run1), job_area(workpiece, cfg.job.plan_job()), scan.camera
    overlapped = analyse_gaps(workpiece, model, depths, cam2base, cam, table, volume, gc, job, rng=cfg.seed)
    grid = carve_space(depths, cam2base, cam, cam.depth_scale, volume, gc.space)
    views = observe_surface(workpiece.points_m, workpiece.normals, point_areas_m2(workpiece, model), depths,
                            cam2base, cam, cam.depth_scale, surface_tolerance_m(grid, gc), gc.max_incidence_deg)
    sequential = assemble_gaps(grid, workpiece, views, table, gc, job, rng=cfg.seed)
    assert overlapped.to_json() == sequential.to_json()
    drawn = [p for p in sequential.patches if len(p.points_m) == MAX_PATCH_POINTS]
    assert {p.kind for p in drawn} >= {"unseen", "single_view"}  # both draw: their order matters
