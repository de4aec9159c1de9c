"""The live reports of a run (cadless run --view / --rerun): what each event carries, against the
simulator's ground truth."""

from __future__ import annotations

import base64
import json

import numpy as np
import pytest

from cadless.config import RunConfig
from cadless.pipeline import run
from cadless.scan.simulate import SimConfig, simulate
from cadless.view.live import LiveView, depth_points


def _array(a):
    return np.frombuffer(base64.b64decode(a["b64"]), "<" + a["dtype"]).reshape(a["shape"])


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("live")
    scan = root / "scan"
    simulate(scan, SimConfig(workpiece="box", views=4, image_scale=0.25, preset="ideal", seed=1), progress=False)
    live = LiveView(str(scan), str(root / "out"))
    run(scan, root / "out", RunConfig(), observer=live)
    live.finished(root / "out")
    return scan, root / "out", live


def test_events_in_pipeline_order_with_the_poses_used(live_run):
    scan, out, live = live_run
    kinds = [e["type"] for e in live.events]
    assert kinds == ["scan", "volume"] + ["frame"] * 4 + ["model", "workpiece", "trajectory", "finished"]
    poses = json.loads((out / "poses.json").read_text())["frames"]
    for e, p in zip([e for e in live.events if e["type"] == "frame"], poses):
        np.testing.assert_allclose(e["cam2base"], p["cam2base"], atol=1e-6)
    assert live.since(0, batch=3)["next"] == 3 and live.since(11)["done"] is True


def test_frame_points_lie_on_the_true_scene(live_run):
    """Back-projected depth of an ideal scan: the points lie on the true box or on the table."""
    from cadless.evaluate.distance import load_cad, read_truth

    scan, _, live = live_run
    truth = read_truth(scan / "truth")
    cad = load_cad(truth.stl_path)
    table_z = json.loads((scan / "truth" / "truth.json").read_text())["table"]["height_m"]
    frames = [e for e in live.events if e["type"] == "frame"]
    pts = np.vstack([_array(e["points"]["points_mm"]) for e in frames]).astype(np.float64) * 1e-3
    assert 4 * 500 < len(pts) <= 4 * 6000
    box = next(e["box"] for e in live.events if e["type"] == "volume")
    inside = np.all((pts >= np.asarray(box["min_mm"]) * 1e-3) & (pts <= np.asarray(box["max_mm"]) * 1e-3), axis=1)
    assert inside.sum() > 400   # the part and the table around it (the rest: table and floor further out)
    pts = pts[inside]
    d = np.minimum(cad.distance(pts), np.abs(pts[:, 2] - table_z))
    assert np.median(d) < 0.5e-3 and np.percentile(d, 95) < 2e-3, (np.median(d), np.percentile(d, 95))


def test_depth_points_back_project_a_known_plane(small_camera):
    from cadless.geometry import look_at
    from synthetic_scenes import plane_depth

    cam2base = look_at([0.0, -0.45, 0.5], [0.0, -0.45, 0.0], up=(0, 1, 0))
    depth = np.round(plane_depth(small_camera, cam2base) * small_camera.depth_scale).astype(np.uint16)
    color = np.full(depth.shape + (3,), 200, np.uint8)
    pts, rgb = depth_points(depth, color, small_camera, cam2base, max_points=500)
    assert 300 <= len(pts) <= 500
    np.testing.assert_allclose(pts[:, 2], 0.0, atol=2e-4)      # the table plane z = 0 (0.1 mm depth units)
    assert np.allclose(rgb, 200 / 255)


def test_rerun_log_writes_a_recording(live_run, tmp_path):
    pytest.importorskip("rerun", reason="the optional extra cadless[rerun] (rerun-sdk) is not installed")
    from cadless.view.rerun_log import RerunLog

    scan, _, _ = live_run
    target = tmp_path / "run.rrd"
    log = RerunLog(str(target))
    run(scan, tmp_path / "out", RunConfig(), observer=log)
    log.finished(tmp_path / "out")
    assert target.stat().st_size > 10_000
