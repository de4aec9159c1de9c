"""Hybrid calibration against the truth of simulated scans (docs/poses.md, issue 10).

    .venv/bin/cadless simulate --randomize 208 /tmp/s208
    .venv/bin/python bench/hybrid_placement.py /tmp/s208 [more scans...]

Per scan, from the calibration alone (no fusion): the placement error of the robot poses
and of the hybrid poses (mean distance between where the poses and depth scale put the
depth samples on the part and where they truly are: true height above 3 mm, within 0.6
part sizes of its centre), the depth scale found and true, and the views' geometric
agreement (robust RMS point-to-plane over the calibration's pairs at a 3 mm gate) at the
robot poses, at the true calibration (true hand-eye, depth scale and flange poses) and at
the estimate. One JSON line per scan; CPU seconds of the calibration.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from cadless.geometry import invert_transform, matrix_to_rotvec
from cadless.poses import calibration as cal
from cadless.poses import hybrid
from cadless.poses.consistency import default_stride, predicted_overlap, sample_pixels
from cadless.scan.folder import load_frame, read_scan


def placement_mm(scan, depths, truth, cam2base, factor, step=8):
    cam, bias = scan.camera, truth["errors"]["depth_scale_bias"]
    wp = truth["workpiece"]
    centre, size = np.array(wp["workpiece2base"])[:2, 3], max(wp["size_m"][:2])
    errs = []
    for i, d in enumerate(depths):
        v, u = np.mgrid[0:d.shape[0]:step, 0:d.shape[1]:step]
        z = d[::step, ::step].astype(np.float64) / cam.depth_scale
        ok = z > 0
        z, u, v = z[ok], u[ok], v[ok]
        p = np.stack([(u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z], 1)
        t = np.array(truth["frames"][i]["cam2base"])
        p_true = p / (1 + bias) @ t[:3, :3].T + t[:3, 3]
        p_used = p / factor @ cam2base[i][:3, :3].T + cam2base[i][:3, 3]
        on = (p_true[:, 2] > 0.003) & (np.linalg.norm(p_true[:, :2] - centre, axis=1) < 0.6 * size)
        errs.append(np.linalg.norm(p_used[on] - p_true[on], axis=1))
    return float(np.concatenate(errs).mean() * 1e3)


def agreement_mm(f2b, reported, views, truth, frames, res, cfg=cal.CalibrationConfig()):
    """Geometric agreement at the robot poses, the truth and the estimate (mm)."""
    gen = np.random.default_rng(0)
    pairs = cal.select_pairs(predicted_overlap(f2b @ reported, views, rng=gen), cfg.min_overlap, cfg.max_pairs)
    samples = [sample_pixels(v, cfg.samples_per_view, gen, with_normal=True) for v in views]
    depth = float(np.median([v.median_depth_m for v in views]))
    lever = depth + float(np.linalg.norm(reported[:3, 3]))
    prob = cal._Problem(f2b, views, pairs, samples, cfg, np.array([lever] * 3 + [1.0] * 3 + [depth]))
    n = len(views)

    def state(c, log_scale, fr):
        return cal._State(matrix_to_rotvec(c[:3, :3]), c[:3, 3].copy(), log_scale, fr)

    c_true = np.array(truth["cam2flange_true"]) @ invert_transform(reported)
    fr_true = np.stack([invert_transform(np.array(truth["frames"][i]["flange2base_reported"]))
                        @ np.array(truth["frames"][i]["flange2base_true"]) for i in frames])
    est_frames = res.frame_corrections if len(res.frame_corrections) == n else np.repeat(np.eye(4)[None], n, 0)
    states = {"robot": state(np.eye(4), 0.0, np.repeat(np.eye(4)[None], n, 0)),
              "truth": state(c_true, -math.log(1 + truth["errors"]["depth_scale_bias"]), fr_true),
              "estimate": state(res.correction_flange, -math.log(res.depth_scale_factor), est_frames)}
    return {k: round(cal._disagreement(prob, s, reported, cfg.gate_min_m * 2)[0] * 1e3, 4) for k, s in states.items()}


def measure(path: str) -> dict:
    scan = read_scan(path)
    colors, depths = zip(*[load_frame(scan, i) for i in range(len(scan.frames))])
    truth = json.loads((Path(path) / "truth" / "truth.json").read_text())
    f2b = np.stack([f.flange2base for f in scan.frames])
    frames = hybrid._calibration_frames(scan, f2b, list(depths), cal.CalibrationConfig().max_frames)
    views = hybrid._depth_views(list(depths), list(colors), frames, scan.camera, default_stride(scan.camera))
    t0 = time.process_time()
    res = cal.self_calibrate(f2b[frames], scan.cam2flange, views)
    cpu = time.process_time() - t0
    used = f2b @ res.frame_corrections if (res.applied and len(frames) == len(f2b)) else f2b
    x, factor = (res.cam2flange, res.depth_scale_factor) if res.applied else (scan.cam2flange, 1.0)
    return {"scan": Path(path).name, "applied": res.applied, "reason": res.reason,
            "placement_robot_mm": round(placement_mm(scan, depths, truth, f2b @ scan.cam2flange, 1.0), 3),
            "placement_hybrid_mm": round(placement_mm(scan, depths, truth, used @ x, factor), 3),
            "depth_scale_found_pct": round(100 * (res.depth_scale_factor - 1), 3),
            "depth_scale_true_pct": round(100 * truth["errors"]["depth_scale_bias"], 3),
            "agreement_mm": agreement_mm(f2b[frames], scan.cam2flange, views, truth, frames, res),
            "calibration_cpu_s": round(cpu, 2)}


if __name__ == "__main__":
    for p in sys.argv[1:]:
        print(json.dumps(measure(p)), flush=True)
