"""report.html: generated from a small run folder, self-contained, and drawn by a real browser."""

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from cadless import o3d_adapter
from cadless.report import write_report
from cadless.trajectory import write_trajectory
from cadless.surface import Mesh, PointSet
from synthetic_scenes import zigzag_trajectory

CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None)


@pytest.fixture
def small_run(tmp_path):
    """A run folder with a model, workpiece, trajectory, accuracy and evaluation curves."""
    out = tmp_path / "out"
    out.mkdir()
    rng = np.random.default_rng(0)
    g = np.stack(np.meshgrid(np.linspace(-0.05, 0.05, 40), np.linspace(-0.52, -0.42, 40)), -1).reshape(-1, 2)
    pts = np.column_stack([g, 0.04 + rng.normal(0, 3e-4, len(g))])
    tri = np.array([[i, i + 1, i + 40] for i in range(40 * 39) if (i + 1) % 40])
    col = np.tile([0.7, 0.7, 0.72], (len(pts), 1))
    nrm = np.tile([0, 0, 1.0], (len(pts), 1))
    o3d_adapter.write_mesh(out / "model.ply", Mesh(pts, tri.astype(np.int32), nrm, col))
    o3d_adapter.write_points(out / "workpiece.ply", PointSet(pts, nrm, col))
    write_trajectory(out / "trajectory.json", zigzag_trajectory([0, -0.47, 0.04], (0.04, 0.02), force_n=10.0))
    d = np.abs(pts[:, 2] - 0.04)
    counts = np.bincount(np.minimum((d / 2.5e-4).astype(int), 39), minlength=40)
    stats = {k: float(v) for k, v in zip(("min", "mean", "median", "p95", "max"),
                                          (d.min(), d.mean(), np.median(d), np.percentile(d, 95), d.max()))}
    metrics = {"format": "cadless-metrics", "version": 1, "frames": 8, "pose_source": "robot", "scan": "scan",
               "timings_s": {"load": 0.1, "total": 0.5}, "acquisition_time_s": 13.5,
               "accuracy": {"alignment": "none", "to_cad": stats, "from_cad": {"coverage": 0.97},
                            "histogram": {"edges_m": (np.arange(41) * 2.5e-4).tolist(), "counts": counts.tolist()}},
               "trajectory_accuracy": {"abs_error_m": {"min": 1e-4, "mean": 5e-4, "max": 9e-4, "p95": 8e-4},
                                       "signed_error_m": {"mean": -5e-4, "std": 1e-4}, "missed": 0},
               "force": {"backend": "mujoco", "definition": "test",
                         "runs": [{"setpoint_n": 10.0, "mean_n": 10.0, "std_n": 0.4, "min_n": 8.0, "max_n": 11.0,
                                   "contact_lost_path_fraction": 0.0, "contact_lost_time_fraction": 0.0,
                                   "execution": {"real_time_factor": 3.0}}]}}
    (out / "metrics.json").write_text(json.dumps(metrics))
    t = np.linspace(0, 5, 200)
    s = np.linspace(0, 0.2, 50)
    ev = {"touch": {"path_s_m": s.tolist(), "generated_z_m": (0.0395 + 1e-4 * np.sin(40 * s)).tolist(),
                    "touched_z_m": [0.04] * 50},
          "force": {"10": {"time_s": t.tolist(), "force_n": (10 + 0.4 * np.sin(7 * t)).tolist(),
                           "setpoint_n": [10.0] * 200}}}
    (out / "evaluation.json").write_text(json.dumps(ev))
    return out


def test_report_sections_and_no_external_urls(small_run):
    path = write_report(small_run)
    page = path.read_text()
    for title in ("Key figures", "Model, workpiece and trajectory", "Model accuracy",
                  "Trajectory accuracy (touch-stop)", "Contact force along the path"):
        assert title in page
    assert "papers: robot poses, 8 images" in page
    # Self-contained: no URL the browser would fetch (xmlns names are not fetched).
    urls = [u for u in re.findall(r"(?:https?:)?//[\w.-]+\.[a-z]{2,}[^\s\"'<>)]*", page)
            if not u.startswith("http://www.w3.org/2000/svg")]
    assert urls == []
    assert not re.search(r"<(script|link|img|iframe)[^>]+(src|href)=", page)
    assert path.stat().st_size < 5e6


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (Debian package `chromium`; "
                                              "scripts/setup.sh installs it)")
def test_report_renders_in_headless_chromium(small_run, tmp_path):
    path = write_report(small_run)
    shot = tmp_path / "shot.png"
    flags = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             "--enable-logging=stderr", "--v=0"]
    dom = subprocess.run(flags + [f"--user-data-dir={tmp_path / 'u1'}", "--dump-dom", path.as_uri()],
                         capture_output=True, text=True, timeout=60)
    body = re.search(r"<body[^>]*>", dom.stdout)
    assert body, dom.stderr[-2000:]
    assert 'data-errors="0"' in body.group(0), body.group(0)
    assert 'data-views-drawn="1"' in body.group(0), body.group(0)  # the 3D view (no truth: no colour map)
    console = [ln for ln in dom.stderr.splitlines() if "CONSOLE" in ln]
    assert console == [], console
    res = subprocess.run(flags + [f"--user-data-dir={tmp_path / 'u2'}", "--window-size=1000,1400",
                                  f"--screenshot={shot}", path.as_uri()], capture_output=True, text=True, timeout=60)
    assert shot.is_file(), res.stderr[-2000:]
    import cv2

    img = cv2.imread(str(shot))
    assert img is not None and img.shape[0] >= 1000
    # Not blank: the 3D view (canvas at ~y 300-820) has drawn points and the red trajectory.
    view = img[250:900, 20:900]
    non_bg = np.mean(np.abs(view.astype(int) - 251).sum(-1) > 30)
    assert non_bg > 0.02, non_bg  # an empty canvas is ~0.002 (its border)
    red = (view[..., 2] > 180) & (view[..., 1] < 90) & (view[..., 0] < 90)
    assert red.sum() > 50
    # The plots further down are drawn too (not a uniform page).
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 50


def test_colour_map_on_the_true_surface(small_run, tmp_path):
    import open3d as o3d

    from cadless.geometry import look_at

    truth = tmp_path / "truth"
    truth.mkdir()
    box = o3d.geometry.TriangleMesh.create_box(0.1, 0.1, 0.04)
    box.translate((-0.05, -0.52, 0.0))
    o3d.io.write_triangle_mesh(str(truth / "workpiece.stl"), box.compute_triangle_normals())
    cam2base = look_at([0.0, -0.47, 0.5], [0.0, -0.47, 0.0], up=(0, 1, 0))
    (truth / "truth.json").write_text(json.dumps({
        "format": "cadless-truth", "version": 1, "workpiece": {"stl": "workpiece.stl"},
        "camera": {"width": 640, "height": 480, "fx": 500.0, "fy": 500.0, "cx": 319.5, "cy": 239.5},
        "frames": [{"cam2base": cam2base.tolist()}]}))
    page = write_report(small_run, truth_dir=truth).read_text()
    assert 'id="viewcad"' in page
    data = json.loads(re.search(r'id="viewcad-data">(.*?)</script>', page).group(1))
    rgb = np.asarray(data["layers"][0]["rgb"]).reshape(-1, 3)
    assert len(rgb) > 1000 and len(np.unique(rgb, axis=0)) > 5  # a real colour map, not one colour


def test_3d_view_separates_contact_from_travel_and_labels_segments(small_run):
    page = write_report(small_run).read_text()
    layers = json.loads(re.search(r'id="view3d-data">(.*?)</script>', page).group(1))["layers"]
    by_kind = {}
    for layer in layers:
        by_kind.setdefault(layer["kind"], []).append(layer)
    contact = [ly for ly in by_kind["line"] if ly["name"].startswith("segment")]
    assert len(contact) == 1 and contact[0]["color"] != by_kind["segments"][0]["color"]
    travel = by_kind["segments"][0]
    assert travel["dash"] and len(travel["p"]) % 6 == 0 and len(travel["p"]) >= 12   # approach + retract
    labels = by_kind["labels"][0]
    assert labels["text"] == ["0"] and len(labels["p"]) == 3
    # the contact line holds only contact waypoints (force > 0): none at the approach height
    z = np.asarray(contact[0]["p"]).reshape(-1, 3)[:, 2]
    assert np.ptp(z) < 1.0  # mm


def test_3d_view_marks_the_closest_approach_of_the_robot(small_run):
    """Issue 14: the closest approach of the free moves and of the contact passes, as the
    collision check measured it (metrics.json planning.motion), marked where the TCP was."""
    metrics = json.loads((small_run / "metrics.json").read_text())
    motion = {"min_free_clearance_m": 0.0142, "min_contact_clearance_m": 0.0271,
              "closest_free": {"move": 0, "body": "tool", "object": "workpiece", "tcp_m": [-0.01, -0.47, 0.06]},
              "closest_contact": {"move": 3, "body": "shoulder", "object": "table", "tcp_m": [0.01, -0.47, 0.04]}}
    metrics["planning"] = {"ok": True, "motion": motion}
    (small_run / "metrics.json").write_text(json.dumps(metrics))
    page = write_report(small_run).read_text()
    layers = json.loads(re.search(r'id="view3d-data">(.*?)</script>', page).group(1))["layers"]
    marks = next(ly for ly in layers if ly["name"].startswith("closest approach: labels"))
    free = motion["closest_free"]
    assert marks["text"][0] == (f"closest, free moves: {free['body']} - {free['object']} "
                                f"{1e3 * motion['min_free_clearance_m']:.1f} mm")
    assert np.allclose(np.asarray(marks["p"][:3]), np.asarray(free["tcp_m"]) * 1000.0, atol=0.01)


def test_config_dump_links_every_key_to_its_meaning(small_run):
    from cadless.config import RunConfig

    (small_run / "config.yaml").write_text(RunConfig().to_yaml())
    page = write_report(small_run).read_text()
    dump = re.search(r"<pre class='config'>(.*?)</pre>", page, re.S).group(1)
    keys = [ln for ln in dump.splitlines() if re.match(r"^\s*(<a [^>]+>)?[a-z_]+(</a>)?:", ln)]
    linked = [ln for ln in keys if "<a href='#cfg-" in ln]
    assert len(keys) > 80 and len(linked) == len(keys), [ln for ln in keys if ln not in linked][:5]
    for target in set(re.findall(r"href='#cfg-([\w.]+)'", dump)):
        assert f"id='cfg-{target}'" in page


def test_error_map_has_a_colour_bar(small_run, tmp_path):
    from cadless.report.figures import colour_bar

    svg = colour_bar(3.0, "distance (mm)", missing="none within 2 mm")
    assert svg.count("<stop ") == 9 and ">3+</text>" in svg and ">0</text>" in svg and "none within 2 mm" in svg


def test_plan_rewrites_the_report_and_sets_old_measurements_aside(small_run, tmp_path):
    from cadless.cli import main
    from cadless.config import RunConfig

    (small_run / "config.yaml").write_text(RunConfig().to_yaml())
    write_report(small_run)
    before = (small_run / "report.html").read_text()
    assert "0: face top" not in before and "Trajectory accuracy (touch-stop)" in before
    job = tmp_path / "job.yaml"
    job.write_text("area: {mode: face, face: top}\npath: {stepover_mm: 10}\n")
    assert main(["plan", str(small_run), "--job", str(job), "--overwrite"]) == 0
    after = (small_run / "report.html").read_text()
    layers = json.loads(re.search(r'id="view3d-data">(.*?)</script>', after).group(1))["layers"]
    assert [ly["text"] for ly in layers if ly["kind"] == "labels" and ly["name"] == "segment labels"] == [["0: face top"]]
    # the touch-stop and force figures measured the previous program: not shown for the new one
    assert "Trajectory accuracy (touch-stop)" not in after and "re-planned after evaluation" in after
    m = json.loads((small_run / "metrics.json").read_text())
    assert "trajectory_accuracy" not in m and set(m["previous_program"]) == {"trajectory_accuracy", "force"}


def _key_figures(page: str) -> str:
    start = page.index("<h2>Key figures</h2>")
    return page[start:page.index("</p>", start)]


def test_an_imported_scene_shows_no_robot_time_and_no_meaningless_accuracy(small_run):
    """An imported shelf scan: no acquisition time (no robot), no workpiece -> CAD headline (a scene)."""
    m = json.loads((small_run / "metrics.json").read_text())
    m["acquisition_time_s"] = None
    m["extraction"] = {"mode": "scene", "reason": "test"}
    m["accuracy"]["from_cad"].update({"min": 0.0, "mean": 0.012, "median": 0.0091, "p95": 0.04, "max": 0.2})
    m["accuracy"]["meaningful"] = {"to_cad": False, "from_cad": True, "why": "the reconstruction holds the scene"}
    m.pop("trajectory_accuracy")
    m.pop("force")
    (small_run / "metrics.json").write_text(json.dumps(m))
    (small_run / "evaluation.json").unlink()
    page = write_report(small_run).read_text()
    kpi = _key_figures(page)
    assert "acquisition time (s)" not in kpi and "records no robot" in kpi
    assert "accuracy mean" not in kpi and "CAD → reconstruction median (mm)" in kpi and "9.10" in kpi
    assert "papers:" not in kpi
    assert "workpiece → CAD (mm)" not in page and "Workpiece → CAD is not shown" in page


def test_no_evaluation_no_accuracy_figures(small_run):
    m = json.loads((small_run / "metrics.json").read_text())
    m["accuracy"] = None
    (small_run / "metrics.json").write_text(json.dumps(m))
    page = write_report(small_run).read_text()
    kpi = _key_figures(page)
    assert "not evaluated" in kpi and "Model accuracy" not in page
    assert "papers: robot poses, 8 images" in kpi   # a robot scan of a part: the papers' rows stay
