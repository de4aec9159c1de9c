"""``cadless serve`` through real HTTP: live scans fused as frames arrive, scan folders, errors, the queue."""

from __future__ import annotations

import json
import shutil
import urllib.request

import numpy as np
import pytest

from cadless.config import RunConfig
from cadless.scan.simulate import SimConfig, simulate
from cadless.serve.app import serve_in_thread
from cadless.serve.client import ServeClient, ServeError
from cadless.serve.jobs import ScanService
from cadless.serve.watch import FolderWatch


@pytest.fixture(scope="module")
def box_scan(tmp_path_factory):
    out = tmp_path_factory.mktemp("serve") / "scan"
    simulate(out, SimConfig(workpiece="box", views=6, image_scale=0.4, preset="d415", seed=5), progress=False)
    return out


@pytest.fixture(scope="module")
def service():
    svc = ScanService(RunConfig(poses="robot"))
    server, url = serve_in_thread(svc)
    yield svc, ServeClient(url, timeout_s=120)
    server.shutdown()
    svc.shutdown()


def _frames(scan_dir):
    doc = json.loads((scan_dir / "scan.json").read_text())
    frames = doc.pop("frames")
    return doc, [((scan_dir / f["color"]).read_bytes(), (scan_dir / f["depth"]).read_bytes(),
                  {k: v for k, v in f.items() if k not in ("color", "depth")}) for f in frames]


def _stream(client, scan_dir, out, **options):
    header, frames = _frames(scan_dir)
    scan_id = client.start_live(str(out), header, **options)
    for i, (c, d, meta) in enumerate(frames):
        assert client.post_frame(scan_id, c, d, meta) == i
    assert client.status(scan_id)["status"] == "receiving"
    client.finish(scan_id)
    return scan_id, client.wait(scan_id)


def _mean_distance_mm(a, b):
    from scipy.spatial import cKDTree

    return float(cKDTree(b).query(a)[0].mean() * 1e3)


def test_health(service):
    _, client = service
    h = client.health()
    assert h["status"] == "ok" and h["memory_mb"] > 0 and set(h["scans"]) == {"receiving", "running", "done", "failed"}


def test_live_scan_matches_the_batch_run(service, box_scan, tmp_path):
    """The frames streamed one by one give the batch run's model within 0.01 mm and the same path."""
    from cadless import o3d_adapter
    from cadless.pipeline import run

    _, client = service
    scan_id, doc = _stream(client, box_scan, tmp_path / "live")
    assert doc["status"] == "done", doc["error"]
    live = tmp_path / "live"
    assert (live / "program.script").is_file() and (live / "scan" / "scan.json").is_file()
    assert client.program(scan_id).startswith((live / "program.script").read_text()[:40])
    m = json.loads((live / "metrics.json").read_text())
    assert m["live"]["incremental"] and m["live"]["frames"] == 6 and m["frames"] == 6
    # The scan the service stored is the one it was sent: the batch run of it is the reference.
    batch = run(live / "scan", tmp_path / "batch", RunConfig(poses="robot")).out
    a = o3d_adapter.read_points(live / "workpiece.ply").points_m
    b = o3d_adapter.read_points(batch / "workpiece.ply").points_m
    assert _mean_distance_mm(a, b) < 0.01 and _mean_distance_mm(b, a) < 0.01
    ta = json.loads((live / "trajectory.json").read_text())["waypoints"]
    tb = json.loads((batch / "trajectory.json").read_text())["waypoints"]
    assert abs(len(ta) - len(tb)) <= 2
    pa = np.array([w["position_m"] for w in ta])
    pb = np.array([w["position_m"] for w in tb])
    assert _mean_distance_mm(pa, pb) < 0.1


def test_exact_live_scan_is_the_batch_run_bitwise(box_scan, tmp_path):
    from cadless.pipeline import run

    svc = ScanService(RunConfig(poses="robot"), exact=True)
    server, url = serve_in_thread(svc)
    try:
        _, doc = _stream(ServeClient(url, timeout_s=120), box_scan, tmp_path / "live")
    finally:
        server.shutdown()
        svc.shutdown()
    assert doc["status"] == "done", doc["error"]
    batch = run(tmp_path / "live" / "scan", tmp_path / "batch", RunConfig(poses="robot")).out
    for name in ("model.ply", "workpiece.ply", "trajectory.json", "program.script", "poses.tum"):
        assert (tmp_path / "live" / name).read_bytes() == (batch / name).read_bytes(), name


def test_scan_folder_and_folder_watch(service, box_scan, tmp_path):
    svc, client = service
    scan_id = client.start_folder(str(tmp_path / "run"), str(box_scan))
    doc = client.wait(scan_id)
    assert doc["status"] == "done" and (tmp_path / "run" / "program.script").is_file()
    inbox = tmp_path / "inbox"
    inbox.mkdir()
    shutil.copytree(box_scan, inbox / "part1")
    (inbox / ".part2.tmp-1-x").mkdir()           # a scan still being written: skipped
    watch = FolderWatch(svc, inbox, tmp_path / "runs")
    ids = watch.poll()
    assert len(ids) == 1 and watch.poll() == []
    assert client.wait(ids[0])["status"] == "done" and (tmp_path / "runs" / "part1" / "program.script").is_file()


def test_a_failing_scan_leaves_nothing_and_the_service_goes_on(service, box_scan, tmp_path):
    _, client = service
    header, frames = _frames(box_scan)
    # Frames that show nothing (all depth zero): the run fails at fusion, cleanly.
    import cv2

    blank = cv2.imencode(".png", np.zeros((header["camera"]["height"], header["camera"]["width"]), np.uint16))[1]
    scan_id = client.start_live(str(tmp_path / "bad"), header)
    for c, _, meta in frames[:4]:
        client.post_frame(scan_id, c, blank.tobytes(), meta)
    client.finish(scan_id)
    doc = client.wait(scan_id)
    assert doc["status"] == "failed" and doc["error"] and "\n" not in doc["error"]
    assert not (tmp_path / "bad").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".bad")]
    assert client.health()["status"] == "ok"


def test_bad_requests_answer_one_line_errors(service, box_scan, tmp_path):
    _, client = service
    header, frames = _frames(box_scan)
    with pytest.raises(ServeError) as e:
        client.start_folder(str(tmp_path / "x"), str(tmp_path / "nowhere"))
    assert e.value.status == 400 and "not a scan folder" in str(e.value)
    with pytest.raises(ServeError) as e:
        client.status("0123456789ab")
    assert e.value.status == 404
    scan_id = client.start_live(str(tmp_path / "live"), header)
    c, d, meta = frames[0]
    with pytest.raises(ServeError) as e:
        client.post_frame(scan_id, d, c, meta)          # colour and depth swapped
    assert e.value.status == 400 and "frame 0" in str(e.value)
    with pytest.raises(ServeError) as e:
        client.post_frame(scan_id, c, d, {"time_s": 0.0})   # robot poses need flange2base
    assert e.value.status == 400 and "flange2base" in str(e.value)
    with pytest.raises(ServeError) as e:
        client.post_frame(scan_id, c, d, {**meta, "flange2base": [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0],
                                                                    [0, 0, 0, 1]]})
    assert e.value.status == 400
    req = urllib.request.Request(client.url + "/scans", data=b"{not json", method="POST")
    with pytest.raises(urllib.error.HTTPError) as he:
        urllib.request.urlopen(req, timeout=30)
    assert he.value.code == 400
    with pytest.raises(ServeError) as e:
        client.start_live(str(tmp_path / "live"), header)   # the same out is being written
    assert e.value.status == 409


def test_scans_queue_one_at_a_time_and_batch_sources_run_after_the_last_frame(box_scan, tmp_path):
    """Two scan folders at once: the second waits; a live scan with pose source auto (hybrid:
    a bundle adjustment over every frame) runs the batch pipeline after its last frame."""
    svc = ScanService(RunConfig(poses="robot"))
    server, url = serve_in_thread(svc)
    client = ServeClient(url, timeout_s=120)
    try:
        a = client.start_folder(str(tmp_path / "a"), str(box_scan))
        b = client.start_folder(str(tmp_path / "b"), str(box_scan))
        assert client.status(b)["queued"] and client.status(b)["status"] == "running"
        assert client.wait(a)["status"] == "done" and client.wait(b)["status"] == "done"
        assert svc.metrics()["scans_done"] == 2
        _, doc = _stream(client, box_scan, tmp_path / "auto", poses="auto")
    finally:
        server.shutdown()
        svc.shutdown()
    assert doc["status"] == "done", doc["error"]
    m = json.loads((tmp_path / "auto" / "metrics.json").read_text())
    assert m["live"]["incremental"] is False and m["pose_source"] == "auto"
    assert m["poses"]["used"] in ("hybrid", "robot") and (tmp_path / "auto" / "program.script").is_file()


def test_a_live_result_depends_on_the_frames_not_on_their_timing(box_scan, tmp_path):
    """The same frames streamed twice, once in a rush and once with pauses: the same files."""
    import time

    from cadless.live import LiveRun

    header, frames = _frames(box_scan)
    outs = []
    for k, pause in enumerate((0.0, 0.3)):
        lr = LiveRun(tmp_path / f"live{k}", header, RunConfig(poses="robot"))
        for c, d, meta in frames:
            lr.add_frame(c, d, meta)
            time.sleep(pause)
        outs.append(lr.finish().out)
    for name in ("model.ply", "workpiece.ply", "trajectory.json", "program.script"):
        assert (outs[0] / name).read_bytes() == (outs[1] / name).read_bytes(), name



def _live_with_speculation(scan_dir, out, last_depth=None, exact=False, speculate=True, monkeypatch=None):
    """A live run of ``scan_dir`` whose speculation on all frames but the last has finished
    before the last frame is posted (``last_depth``: that frame's depth PNG instead);
    ``speculate=False``: none (the frames posted closer than the threshold, whatever it is)."""
    import time

    from cadless import live

    header, frames = _frames(scan_dir)
    monkeypatch.setattr(live, "SPECULATE_MIN_INTERVAL_S", 0.0 if speculate else float("inf"))
    lr = live.LiveRun(out, header, RunConfig(poses="robot"), exact=exact)
    for c, d, meta in frames[:-1]:
        lr.add_frame(c, d, meta)
    if speculate:
        t0 = time.perf_counter()
        while lr._fuser.speculation is None and lr._fuser.error is None and time.perf_counter() - t0 < 30:
            time.sleep(0.01)
        assert lr._fuser.error is None and lr._fuser.speculation is not None, "no speculation started"
        assert lr._fuser.speculation.done.wait(30)
    c, d, meta = frames[-1]
    lr.add_frame(c, d if last_depth is None else last_depth, meta)
    return json.loads((lr.finish().out / "metrics.json").read_text())


RUN_FILES = ("program.script", "trajectory.json", "program-dryrun.script", "workpiece.ply", "model.ply")


@pytest.fixture(scope="module")
def small_scan(tmp_path_factory):
    """5 stop-and-go views, 320x180."""
    out = tmp_path_factory.mktemp("spec") / "scan"
    simulate(out, SimConfig(workpiece="box", views=5, image_scale=0.25, preset="d415", seed=5), progress=False)
    return out


def test_a_last_frame_that_changes_the_model_is_planned_again(small_scan, tmp_path, monkeypatch):
    """The plan of the first 4 views is not reused (the 5th view moves the surface it lies on):
    the files are those of the same live run without speculation, bitwise."""
    m = _live_with_speculation(small_scan, tmp_path / "spec", monkeypatch=monkeypatch)
    spec = m["live"]["speculation"]
    assert spec["frames"] == 4 and spec["reused"] is False and "changed the model" in spec["reason"], spec
    timeline = m["live"]["after_last_frame_s"]
    assert timeline["program"] == m["live"]["program_after_last_frame_s"]
    assert timeline["extraction"] < timeline["planning"] <= timeline["program"] < timeline["dryrun"] \
        < timeline["metrics"] <= timeline["report"]   # the program first, the dry run and the report after
    m2 = _live_with_speculation(small_scan, tmp_path / "plain", speculate=False, monkeypatch=monkeypatch)
    assert m2["live"]["speculation"] is None
    for name in RUN_FILES:
        assert (tmp_path / "spec" / name).read_bytes() == (tmp_path / "plain" / name).read_bytes(), name
    # The view checks' pairs were measured as the frames arrived: the batch run's figures.
    from cadless.pipeline import run

    batch = run(tmp_path / "spec" / "scan", tmp_path / "batch", RunConfig(poses="robot")).metrics
    assert m["plausibility"]["view-agreement"] == batch["plausibility"]["view-agreement"]
    assert m["plausibility"]["view-agreement"]["pairs"] == 20


def test_a_last_frame_that_adds_nothing_reuses_the_speculative_plan(small_scan, tmp_path, monkeypatch):
    """A last frame without depth leaves the model bitwise as it was: the plan made while waiting
    for it is the run's, the files those of the same live run that planned after the last frame
    (whose program is the batch run's: test_exact_live_scan_is_the_batch_run_bitwise)."""
    import cv2

    cam = json.loads((small_scan / "scan.json").read_text())["camera"]
    empty = cv2.imencode(".png", np.zeros((cam["height"], cam["width"]), np.uint16))[1].tobytes()
    m = _live_with_speculation(small_scan, tmp_path / "spec", last_depth=empty, monkeypatch=monkeypatch)
    spec = m["live"]["speculation"]
    assert spec["reused"] is True, spec
    m2 = _live_with_speculation(small_scan, tmp_path / "plain", last_depth=empty, speculate=False,
                                monkeypatch=monkeypatch)
    # Not planned again after the last frame: a fraction of the planning the run without it did.
    assert m["timings_s"]["planning"] < 0.2 * m2["timings_s"]["planning"], (m["timings_s"], m2["timings_s"])
    for name in RUN_FILES:
        assert (tmp_path / "spec" / name).read_bytes() == (tmp_path / "plain" / name).read_bytes(), name


def test_a_speculation_that_fails_leaves_the_run_to_the_last_frame(small_scan, tmp_path, monkeypatch):
    """No surface to extract from the first 4 frames (the first extraction raises, as a volume
    with no surface above the weight threshold does): the speculation says so, and the run
    goes on to the same files as without speculation."""
    from cadless import live, pipeline
    from cadless.errors import EmptyRegionError

    real, calls = pipeline.FrameFusion.extract, []

    def extract(self):
        calls.append(self.added)
        if len(calls) == 1:
            raise EmptyRegionError("fusion: the volume holds no surface with weight >= 1")
        return real(self)

    monkeypatch.setattr(pipeline.FrameFusion, "extract", extract)
    m = _live_with_speculation(small_scan, tmp_path / "spec", monkeypatch=monkeypatch)
    spec = m["live"]["speculation"]
    assert calls == [4, 5] and spec["reused"] is False and "speculation failed: EmptyRegionError" in spec["reason"]
    monkeypatch.setattr(pipeline.FrameFusion, "extract", real)
    _live_with_speculation(small_scan, tmp_path / "plain", speculate=False, monkeypatch=monkeypatch)
    for name in RUN_FILES:
        assert (tmp_path / "spec" / name).read_bytes() == (tmp_path / "plain" / name).read_bytes(), name
