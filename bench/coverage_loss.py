"""Where the reachable-visible true surface that a run misses was lost (issue 15).

For a finished ``bench/rescan_targets.py`` case folder (``scan1``, ``scan2``, ``run2``) every
true surface sample that some reachable view could see but that has no workpiece point
within 2 mm is put in the first stage that lost it:

``never measured``
    no depth pixel of any frame (true pose) measured it within ``--tol-mm`` along the ray
    (incidence limit, stereo shadow, dropouts, out of range, or truly seen by no frame);
``flying-pixel filter``
    some pixel measured it, but the fusion's flying-pixel filter dropped every such pixel;
``fusion``
    a kept pixel measured it, but the fused surface (``model.ply``) has no vertex within
    2 mm (the TSDF averaged it away, or it stayed below the weight threshold);
``extraction``
    the fused surface has it within 2 mm, the workpiece does not (table band, outliers).

Also splits each stage by the sample's true height over the table and by the incidence of
its best measuring view.

    .venv/bin/python bench/coverage_loss.py /tmp/rb/cylinder_lying [--run run2] [--scans scan1,scan2]

Needs the reachable views again (about as long as ``rescan_targets.py``'s own step).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np


def _surface(case: Path):
    from cadless.evaluate.distance import load_cad
    from cadless.evaluate.gaps import reachable_views, truth_surface
    from cadless.rescan import load_run_gaps
    from cadless.robot.clearance import ClearanceSpheres
    from cadless.scan.folder import read_scan
    from cadless.scan.sensor_range import sensor_range_m

    scan1 = read_scan(case / "scan1")
    rg = load_run_gaps(case / "run1")
    lo, hi = rg.analysis.vicinity.min_m, rg.analysis.vicinity.max_m
    true_pts = load_cad(case / "scan1" / "truth" / "workpiece.stl").sample_surface(0.005, 0)[0]
    checker = ClearanceSpheres(true_pts, (0.0, 0.0, 1.0), 0.0, scan1.cam2flange)
    reach = reachable_views(0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo)), scan1.camera,
                            scan1.cam2flange, sensor_range_m(scan1.camera, scan1.meta), checker=checker)
    return truth_surface(case / "scan1" / "truth", reach)


def _measured(pts: np.ndarray, nrm: np.ndarray, scans: list[Path], tol_m: float, fusion_cfg):
    """Per point: measured by some raw pixel, by some pixel the filter keeps; best incidence (deg)."""
    from cadless.evaluate.distance import read_truth
    from cadless.fuse.depth import relative_jump_mask
    from cadless.scan.folder import load_depth, read_scan

    raw = np.zeros(len(pts), bool)
    kept = np.zeros(len(pts), bool)
    inc_raw = np.full(len(pts), 90.0)
    for sd in scans:
        scan = read_scan(sd)
        truth = read_truth(sd / "truth")
        cam = scan.camera
        for i, view in enumerate(truth.views):
            d = load_depth(scan, i).astype(np.float32)
            s = cam.depth_scale
            drop = relative_jump_mask(d, s, cam.fx, fusion_cfg.noise_m_per_m2, fusion_cfg.edge_max_incidence_deg,
                                      fusion_cfg.edge_band_px)
            b2c = np.linalg.inv(view.cam2base)
            pc = pts @ b2c[:3, :3].T + b2c[:3, 3]
            z = pc[:, 2]
            ok = z > 1e-3
            u = np.full(len(pts), -1)
            v = np.full(len(pts), -1)
            u[ok] = np.floor(cam.fx * pc[ok, 0] / z[ok] + cam.cx + 0.5).astype(int)
            v[ok] = np.floor(cam.fy * pc[ok, 1] / z[ok] + cam.cy + 0.5).astype(int)
            ok &= (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
            idx = np.flatnonzero(ok)
            dz = d[v[idx], u[idx]] / s
            hit = (dz > 0) & (np.abs(dz - z[idx]) <= tol_m)
            h = idx[hit]
            raw[h] = True
            kept[h[~drop[v[h], u[h]]]] = True
            ray = pc[h] / np.linalg.norm(pc[h], axis=1, keepdims=True)
            n_c = nrm[h] @ b2c[:3, :3].T
            inc = np.degrees(np.arccos(np.clip(np.abs(np.sum(ray * n_c, axis=1)), 0, 1)))
            inc_raw[h] = np.minimum(inc_raw[h], inc)
    return raw, kept, inc_raw


def loss_split(case: Path, run: str, scans: list[str], tol_m: float = 0.002) -> dict:
    """The missed reachable-visible samples of ``case/run`` by stage, in % of the reachable-visible area."""
    from cadless.config import load_run_config
    from cadless.o3d_adapter import read_points
    from cadless.spatial import KDTree

    surface = _surface(case)
    cfg = load_run_config(case / run / "config.yaml")
    reach = surface.reachable
    pts, nrm = surface.points_m[reach], surface.normals[reach]
    wp = read_points(case / run / "workpiece.ply").points_m
    model = read_points(case / run / "model.ply").points_m
    d_wp = KDTree(wp).query(pts)[0]
    d_model = KDTree(model).query(pts)[0]
    raw, kept, inc = _measured(pts, nrm, [case / s for s in scans], tol_m, cfg.fusion)
    missed = d_wp > 0.002
    stage = np.where(~raw, 0, np.where(~kept, 1, np.where(d_model > 0.002, 2, 3)))
    names = ["never measured", "flying-pixel filter", "fusion", "extraction"]
    n = len(pts)
    height = pts[:, 2] - 0.0
    out = {"case": str(case), "run": run, "reachable_samples": int(n),
           "within_2mm_pct": round(100.0 * (1 - missed.mean()), 2), "stages": {}}
    for k, name in enumerate(names):
        m = missed & (stage == k)
        hb = np.histogram(height[m] * 1e3, bins=[-1, 2, 5, 10, 20, 40, 60, 80, 1000])[0]
        ib = np.histogram(inc[m], bins=[0, 45, 60, 68, 75, 89.9, 90.1])[0]
        out["stages"][name] = {"pct": round(100.0 * m.sum() / n, 3), "mm2": round(float(m.sum()) * surface.spacing_m ** 2 * 1e6),
                               "height_mm_hist[-1,2,5,10,20,40,60,80]": hb.tolist(),
                               "best_incidence_hist[0,45,60,68,75,90,never]": ib.tolist()}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case")
    ap.add_argument("--run", default="run2")
    ap.add_argument("--scans", default="scan1,scan2")
    ap.add_argument("--tol-mm", type=float, default=2.0)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    r = loss_split(Path(args.case), args.run, args.scans.split(","), args.tol_mm * 1e-3)
    print(f"{r['case']} {r['run']}: {r['within_2mm_pct']:.2f} % of {r['reachable_samples']} reachable-visible "
          f"samples within 2 mm; missed by stage:")
    for name, st in r["stages"].items():
        print(f"  {name:20s} {st['pct']:6.3f} % ({st['mm2']:5d} mm^2)  height(mm) -1,2,5,10,20,40,60,80: "
              f"{st['height_mm_hist[-1,2,5,10,20,40,60,80]']}  best incidence 0,45,60,68,75,90,-: "
              f"{st['best_incidence_hist[0,45,60,68,75,90,never]']}")
    if args.json:
        Path(args.json).write_text(json.dumps(r, indent=1))


if __name__ == "__main__":
    main()
