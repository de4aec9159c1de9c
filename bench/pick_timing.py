"""Page load and re-plan times of `cadless pick` on a run folder (docs/planning.md).

    .venv/bin/cadless demo --out /tmp/demo
    .venv/bin/python bench/pick_timing.py /tmp/demo

Re-plans go through the page's own API (/api/plan: job text, selection, planners, safety
limits, UR5e reachability); the page load is timed in headless Chromium up to the first
plan drawn. Wall-clock: noisy on a shared machine.
"""
import json
import statistics
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np
from playwright.sync_api import sync_playwright
from cadless import o3d_adapter
from cadless.view.pick import serve_pick

run = sys.argv[1]
t0 = time.perf_counter()
srv = serve_pick(run, str(Path(tempfile.mkdtemp()) / "job.yaml"), port=0)
t_session = time.perf_counter() - t0
wp = o3d_adapter.read_points(run + "/workpiece.ply")
top = wp.points_m[wp.normals[:, 2] > 0.95]
c = top.mean(0) * 1e3
edge = [c[0], np.percentile(top[:, 1], 99.5) * 1e3, c[2]]

def post(path, body):
    req = urllib.request.Request(srv.url + path.lstrip("/"), json.dumps(body).encode(), {"Content-Type": "application/json"})
    t = time.perf_counter(); r = json.loads(urllib.request.urlopen(req).read()); return r, time.perf_counter() - t

area = lambda a: {**a, "path": {"pattern": "zigzag", "stepover_mm": 5, "point_spacing_mm": 2}, "process": {"speed_mm_s": 20, "force_n": 10}}
jobs = {"face top": [area({"mode": "face", "face": "top"})],
        "face top + edge": [area({"mode": "face", "face": "top"}), area({"mode": "edges", "near_mm": edge})],
        "centre (default)": [area({"mode": "center", "size_mm": [60, 40]})],
        "grow planar": [area({"mode": "region", "seed_mm": c.tolist()})],
        "lasso 60x40": [area({"mode": "polygon", "points_mm": [[c[0]+dx, c[1]+dy, c[2]] for dx, dy in [(-30,-20),(30,-20),(30,20),(-30,20)]]})]}
t = time.perf_counter()
urllib.request.urlopen(srv.url + "api/edges").read()   # the page asks for the edges once it is loaded
print(f"edge search (the page's /api/edges, once per run): {time.perf_counter() - t:.2f} s")
for name, areas in jobs.items():
    ts = []
    for k in range(4):
        r, t = post("/api/plan", {"areas": areas})
        assert r["ok"], r["error"]
        ts.append(r["time_s"])
    print(f"re-plan {name:18s}: first {ts[0]:.2f} s, then median {statistics.median(ts[1:]):.2f} s  ({r['summary']['contact_waypoints']} contact waypoints)")
loads = []
with sync_playwright() as p:
    b = p.chromium.launch(executable_path="/usr/bin/chromium", args=["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"])
    for k in range(3):
        pg = b.new_page(viewport={"width": 1280, "height": 900})
        t = time.perf_counter(); pg.goto(srv.url)
        while not pg.evaluate("window.cadlessView && window.cadlessView.ready"): time.sleep(0.02)
        loads.append(time.perf_counter() - t); pg.close()
    b.close()
srv.stop()
print(f"session start (read run, ray caster, faces) {t_session:.2f} s; page load to first plan drawn: " + ", ".join(f"{x:.2f}" for x in loads) + " s")
