"""`cadless pick` in a real browser: headless Chromium (the system's, driven by Playwright) loads
the page of a simulated box run, a user clicks the top face and an edge and saves; the saved
job re-plans with `cadless plan` to exactly the path the page showed and wrote.

Set CADLESS_UPDATE_DOCS=1 to copy the screenshot to docs/images/pick.png.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from cadless.cli import main

CHROMIUM = "/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else shutil.which("chromium")
sync_api = pytest.importorskip("playwright.sync_api", reason="the playwright package is not installed "
                                                             "(pinned in the test extra: make test installs it)")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (Debian package `chromium`; "
                                                         "scripts/setup.sh installs it)")
DOCS_SHOT = Path(__file__).resolve().parents[2] / "docs" / "images" / "pick.png"
#: Chromium flags: no sandbox (root in CI), software WebGL (SwiftShader) and nothing that
#: phones home.
FLAGS = ["--no-sandbox", "--disable-gpu-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
         "--disable-background-networking", "--disable-component-update", "--no-first-run"]


def _wait(page, expr, timeout_s=30.0):
    """Poll a JavaScript expression (the page's CSP forbids Playwright's eval-based waits)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        value = page.evaluate(expr)
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {expr}: errors {page.evaluate('window.cadlessView.errors')}")


def _click_at(page, point_mm):
    xy = page.evaluate("p => window.cadlessPick.screenOf(p)", list(point_mm))
    page.mouse.click(xy["x"], xy["y"])


def _planned(page, n_areas):
    """Wait until the page has re-planned its n areas; the plan result."""
    _wait(page, f"window.cadlessPick.state.areas.length === {n_areas} && !window.cadlessPick.state.pending")
    return page.evaluate("window.cadlessPick.state.plan")


def _positions(doc):
    return np.array([w["position_m"] for w in doc["waypoints"]])


def test_top_face_and_an_edge_picked_saved_and_replanned_identically(box_run, tmp_path):
    from cadless import o3d_adapter
    from cadless.view.pick import serve_pick

    run = tmp_path / "run"
    shutil.copytree(box_run, run)
    job = tmp_path / "job.yaml"
    wp = o3d_adapter.read_points(run / "workpiece.ply")
    top = wp.points_m[wp.normals[:, 2] > 0.95]
    top_centre_mm = top.mean(axis=0) * 1e3
    # The front top edge (toward the robot base, +y here): the top face's +y border.
    front_edge_mm = np.array([top_centre_mm[0], np.percentile(top[:, 1], 99.5) * 1e3, top_centre_mm[2]])

    server = serve_pick(run, job, port=0)
    outside: list[str] = []
    try:
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
            page = browser.new_page(viewport={"width": 1280, "height": 900})

            def only_local(route):
                if route.request.url.startswith(server.url):
                    return route.continue_()
                outside.append(route.request.url)
                return route.abort()

            page.route("**/*", only_local)
            t0 = time.monotonic()
            page.goto(server.url)
            _wait(page, "window.cadlessView && window.cadlessView.ready")
            load_s = time.monotonic() - t0
            # The run's job (the default centre area) is listed; the user removes it ...
            assert page.evaluate("window.cadlessPick.state.areas.map(a => a.mode)") == ["center"]
            user_t0 = time.monotonic()
            page.click("[data-testid=area-0] [data-act=del]")
            # ... clicks the top face with the face tool ...
            page.click("[data-testid=tool-face]")
            _click_at(page, top_centre_mm)
            plan = _planned(page, 1)
            assert plan["ok"], plan["error"]
            # ... and the front top edge with the edge tool, then saves.
            page.click("[data-testid=tool-edge]")
            _click_at(page, front_edge_mm)
            plan = _planned(page, 2)
            assert plan["ok"], plan["error"]
            page.click("[data-testid=save]")
            saved = _wait(page, "window.cadlessPick.state.saved")
            user_s = time.monotonic() - user_t0
            shot = tmp_path / "pick.png"
            page.evaluate("document.getElementById('panel').scrollTop = 0")
            page.screenshot(path=str(shot))
            errors = page.evaluate("window.cadlessView.errors")
            browser.close()
    finally:
        server.stop()

    assert errors == [] and outside == []
    assert load_s < 10.0, load_s  # target 2 s on an idle machine (docs/planning.md); a loose bound here
    assert user_s < 60.0
    assert saved["job_path"] == str(job)
    doc = yaml.safe_load(job.read_text())
    areas = doc["areas"]
    assert [a["mode"] for a in areas] == ["face", "edges"] and areas[0]["face"] == "top"
    assert np.linalg.norm(np.asarray(areas[1]["near_mm"]) - front_edge_mm) < 5.0

    written = json.loads((run / "trajectory.json").read_text())
    # What the page showed is what Save wrote (float32 on the page's side).
    shown = np.frombuffer(__import__("base64").b64decode(plan["trajectory"]["positions_mm"]["b64"]), "<f4")
    np.testing.assert_allclose(shown.reshape(-1, 3) * 1e-3, _positions(written), atol=1e-6)
    # The path: the top face in zigzag, then the front edge.
    contact = [w for w in written["waypoints"] if w["kind"] == "contact"]
    seg_top = np.array([w["position_m"] for w in contact if w["segment"] == 0])
    assert len(seg_top) > 300 and np.all(np.abs(seg_top[:, 2] - top_centre_mm[2] * 1e-3) < 0.003)
    edge = np.array([w["position_m"] for w in contact if w["segment"] > 0])
    assert len(edge) > 20 and np.ptp(edge[:, 0]) > 0.08                     # along the 127 mm edge
    assert np.all(np.abs(edge[:, 1] - front_edge_mm[1] * 1e-3) < 0.004)
    # The saved job re-plans to the same path with `cadless plan`, in a fresh copy of the run.
    again = tmp_path / "again"
    shutil.copytree(box_run, again)
    assert main(["plan", str(again), "--job", str(job), "--overwrite"]) == 0
    replanned = json.loads((again / "trajectory.json").read_text())
    assert replanned["waypoints"] == written["waypoints"]
    assert (again / "program.script").read_text() == (run / "program.script").read_text()

    import cv2

    img = cv2.imread(str(shot))
    assert img is not None and len(np.unique(img.reshape(-1, 3), axis=0)) > 200  # a drawn model, not a blank
    if os.environ.get("CADLESS_UPDATE_DOCS"):
        DOCS_SHOT.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(shot, DOCS_SHOT)


def test_live_view_of_a_run_draws_every_frame_the_model_and_the_path(box_scan, tmp_path):
    from cadless.config import RunConfig
    from cadless.pipeline import run
    from cadless.view.live import LiveView
    from cadless.view.server import ViewServer

    live = LiveView(str(box_scan), str(tmp_path / "out"))
    with ViewServer(live) as server, sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        page = browser.new_page(viewport={"width": 1100, "height": 700})
        page.goto(server.url)   # before the run starts: the page waits for events
        _wait(page, "window.cadlessView && window.cadlessView.ready")
        run(box_scan, tmp_path / "out", RunConfig(), observer=live)
        live.finished(tmp_path / "out")
        _wait(page, "window.cadlessLive.finished")
        state = page.evaluate("({fused: window.cadlessLive.fused, frames: window.cadlessLive.frames, "
                              "errors: window.cadlessView.errors, stage: document.getElementById('live-stage')"
                              ".textContent, layers: Object.keys(window.cadlessView.viewer.layers)})")
        page.screenshot(path=str(tmp_path / "live.png"))
        browser.close()
    assert state["errors"] == [] and state["fused"] == state["frames"] == 5
    assert state["stage"].startswith("run written")
    assert {"volume", "cameras", "model", "contact", "travel"} <= set(state["layers"])
