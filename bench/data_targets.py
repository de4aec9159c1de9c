"""Measure issue 11's targets (real data with no hand-tuning) and print them as a table.

    .venv/bin/python bench/data_targets.py --out /tmp/targets [--only apc room cad]

- apc:  the APC shelf scene of ../shared/data: import + run with no flags, the bin model's
        median distance to the reconstruction (target <= 10 mm) and the run's process time
        (target <= 2 s; best of 3 runs).
- room: a Kinect-like simulated room (640x480, 1 mm units, 50 frames): a default run with
        the true poses keeps >= 95 % of the surface the depth sees (the true surface where the
        depth samples fall) within 2 voxels of the fused model (the noisy samples themselves
        are shown too: at 1-4 m their noise alone puts ~12 % beyond 2 voxels of the truth); the odometry pose source's ATE against the truth (target <= 1 % of the
        path), with its default depth range and with the one derived from the scan.
- cad:  the simulated d415 box, curved and plane_top scans (full size), the true part written
        as a CAD in its own frame in millimetres: `evaluate --cad` with no --cad2base, its
        mean against the truth frame's (ICP) mean (target within 0.1 mm).

Runs take minutes (the simulations most of it); times are wall clock on whatever else the
machine runs.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CADLESS = str(ROOT / ".venv" / "bin" / "cadless")
APC = ROOT.parent / "shared" / "data" / "apc2016-shelf-scene0000"


def sh(*args: str) -> subprocess.CompletedProcess:
    r = subprocess.run([CADLESS, *args], capture_output=True, text=True)
    if r.returncode:
        raise SystemExit(f"cadless {' '.join(args)} failed ({r.returncode}): {r.stderr.strip()[-400:]}")
    return r


def metrics(out: Path) -> dict:
    return json.loads((out / "metrics.json").read_text())


def apc(out: Path) -> list[tuple[str, str, str]]:
    scan, run = out / "apc-scan", out / "apc-out"
    shutil.rmtree(scan, ignore_errors=True)
    sh("import", str(APC), str(scan), "--format", "apc2016")
    times = []
    for _ in range(3):
        shutil.rmtree(run, ignore_errors=True)
        sh("run", str(scan), "--out", str(run))
        times.append(metrics(run)["timings_s"].get("process", float("nan")))
    sh("evaluate", str(run), "--cad", str(APC / "models" / "binB.ply"), "--cad2base", str(scan / "bin2world.txt"))
    acc = metrics(run)["accuracy"]["from_cad"]
    m = metrics(run)
    return [("APC: bin model -> reconstruction median, no flags", f"{acc['median'] * 1e3:.2f} mm", "<= 10 mm"),
            ("APC: run time (process, best of 3)", f"{min(times):.2f} s (runs {', '.join(f'{t:.2f}' for t in times)})",
             "<= 2 s"),
            ("APC: extraction / voxel", f"{m['extraction']['mode']} / {m['model']['voxel_size_m'] * 1e3:.2f} mm", "")]


def _true_pose_copy(scan: Path, dst: Path) -> Path:
    if not dst.exists():
        shutil.copytree(scan, dst)
        doc = json.loads((dst / "scan.json").read_text())
        truth = json.loads((scan / "truth" / "truth.json").read_text())
        for f, t in zip(doc["frames"], truth["frames"]):
            f["flange2base"] = t["cam2base"]
        (dst / "scan.json").write_text(json.dumps(doc))
    return dst


def room(out: Path) -> list[tuple[str, str, str]]:
    from cadless import o3d_adapter
    from cadless.evaluate.distance import load_cad
    from cadless.fuse.defaults import valid_depth_range_m
    from cadless.poses.odometry import OdometryConfig, odometry_camera_poses
    from cadless.scan.folder import FrameLoader, read_scan
    from cadless.spatial import KDTree

    scan = out / "room50"
    if not (scan / "scan.json").is_file():
        sh("simulate", str(scan), "--scene", "room", "--frames", "50", "--overwrite")
    run = out / "room50-out"
    shutil.rmtree(run, ignore_errors=True)
    sh("run", str(_true_pose_copy(scan, out / "room50-truepose")), "--out", str(run))
    vox = metrics(run)["model"]["voxel_size_m"]
    s = read_scan(scan)
    colors, depths = FrameLoader(s).result()
    truth = json.loads((scan / "truth" / "truth.json").read_text())
    true = np.array([f["cam2base"] for f in truth["frames"]])
    cam, k = s.camera, 4
    v, u = np.mgrid[0:cam.height:k, 0:cam.width:k]
    rays = np.stack([(u.ravel() - cam.cx) / cam.fx, (v.ravel() - cam.cy) / cam.fy, np.ones(u.size)], 1)
    pts = []
    for c, d in zip(true, depths):
        z = d[::k, ::k].ravel() / cam.depth_scale
        pts.append((rays[z > 0] * z[z > 0, None]) @ c[:3, :3].T + c[:3, 3])
    pts = np.concatenate(pts)
    import open3d as o3d

    scene = load_cad(scan / "truth" / "scene.stl")
    d_true = scene.distance(pts)
    seen = pts[d_true < 3 * vox]   # samples on a true surface (not flying pixels)
    # The true surface the depth sees: each such sample moved onto the true mesh (no sensor noise).
    ans = scene._scene.compute_closest_points(o3d.core.Tensor((seen - scene._centre).astype(np.float32)))
    seen_true = ans["points"].numpy().astype(np.float64) + scene._centre
    model = KDTree.centred(o3d_adapter.read_mesh(run / "model.ply").vertices_m)
    d_model = model.query(seen_true)[0]
    d_samples = model.query(seen)[0]
    rows = [("room: true surface the depth sees within 2 voxels of the model (true poses)",
             f"{100 * np.mean(d_model <= 2 * vox):.1f} % (voxel {vox * 1e3:.1f} mm; median {np.median(d_model) * 1e3:.1f}, "
             f"p90 {np.percentile(d_model, 90) * 1e3:.1f} mm)", ">= 95 %"),
            ("room: the noisy depth samples themselves within 2 voxels of the model / of the true surface",
             f"{100 * np.mean(d_samples <= 2 * vox):.1f} % / {100 * np.mean(d_true <= 2 * vox):.1f} % (sensor noise "
             f"and flying pixels: the truth itself scores the second)", "")]
    path = float(np.sum(np.linalg.norm(np.diff(true[:, :3, 3], axis=0), axis=1)))
    derived = valid_depth_range_m(depths, cam, s.meta)[1]
    for name, cfg in (("odometry defaults", OdometryConfig()),
                      (f"odometry, depth_max_m {derived:.2f} (derived)", OdometryConfig(depth_max_m=derived))):
        try:
            c2b, frames, _ = odometry_camera_poses(s, colors, depths, cfg)
        except Exception as exc:  # noqa: BLE001 - a failed pose source is a result here
            rows.append((f"room: ATE, {name}", f"failed: {exc}", "<= 1 % of the path"))
            continue
        e = np.linalg.norm(c2b[:, :3, 3] - true[list(frames), :3, 3], axis=1)
        ate = float(np.sqrt(np.mean(e ** 2)))
        rows.append((f"room: ATE, {name}", f"{ate * 1e3:.1f} mm = {100 * ate / path:.2f} % of the {path:.2f} m path",
                     "<= 1 % of the path"))
    return rows


def _cad_mm(scan: Path, path: Path) -> Path:
    import open3d as o3d

    truth = json.loads((scan / "truth" / "truth.json").read_text())
    b2w = np.linalg.inv(np.array(truth["workpiece"]["workpiece2base"]))
    mesh = o3d.io.read_triangle_mesh(str(scan / "truth" / "workpiece.stl"))
    v = np.asarray(mesh.vertices) @ b2w[:3, :3].T + b2w[:3, 3]
    v = v - v.min(axis=0)
    mesh.vertices = o3d.utility.Vector3dVector(1000.0 * v @ np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0.0]]).T)
    o3d.io.write_triangle_mesh(str(path), mesh.compute_triangle_normals())
    return path


def cad(out: Path) -> list[tuple[str, str, str]]:
    rows = []
    for part in ("box", "curved", "plane_top"):
        scan, run = out / f"sim-{part}", out / f"sim-{part}-out"
        if not (scan / "scan.json").is_file():
            sh("simulate", str(scan), "--workpiece", part, "--preset", "d415", "--overwrite")
        shutil.rmtree(run, ignore_errors=True)
        sh("run", str(scan), "--out", str(run))
        means = {}
        for key, args in (("truth", ["--truth", str(scan / "truth"), "--align", "icp"]),
                          ("truth-none", ["--truth", str(scan / "truth")]),
                          ("cad", ["--cad", str(_cad_mm(scan, out / f"{part}_mm.stl"))])):
            copy = out / f"sim-{part}-{key}"
            shutil.rmtree(copy, ignore_errors=True)
            shutil.copytree(run, copy)
            t0 = time.perf_counter()
            sh("evaluate", str(copy), *args, "--no-execution")
            means[key] = (metrics(copy)["accuracy"], time.perf_counter() - t0)
        c, t = means["cad"], means["truth"][0]
        rows.append((f"mm CAD, no --cad2base: {part}", f"mean {c[0]['to_cad']['mean'] * 1e3:.3f} mm ({c[0]['cad']['unit']}, "
                     f"{c[0]['alignment']}, {c[1]:.1f} s) vs truth frame ICP {t['to_cad']['mean'] * 1e3:.3f} mm, no "
                     f"alignment {means['truth-none'][0]['to_cad']['mean'] * 1e3:.3f} mm", "within 0.1 mm"))
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--only", nargs="*", default=["apc", "room", "cad"], choices=["apc", "room", "cad"])
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in args.only:
        rows += {"apc": apc, "room": room, "cad": cad}[name](args.out)
    sys.stdout.write("| target | measured | goal |\n|---|---|---|\n")
    sys.stdout.write("".join(f"| {a} | {b} | {c} |\n" for a, b, c in rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
