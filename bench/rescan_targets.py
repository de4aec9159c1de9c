"""Issue 15's targets on simulated scans: gap detection against truth, and coverage after a rescan.

For every case: a first scan (a deliberately poor one: 4 views), ``cadless run``, the gap
detection against the simulator's truth (recall / false share,
:func:`cadless.evaluate.gaps.gap_detection`), ``cadless rescan --views K``, the plan
simulated with the same seed (same calibration error), the merged run
(``cadless run SCAN --add RESCAN``), and the share of the *reachable-visible* true
surface within 2 mm of the workpiece before and after
(:func:`cadless.evaluate.gaps.reachable_coverage`).

    .venv/bin/python bench/rescan_targets.py --work /tmp/rescan-bench [--image-scale 0.5] [--cases box,l_shape]

Prints one line per case and a JSON summary (``--json FILE``). Timings are wall times on
whatever machine runs it (noisy on a shared one).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

#: (name, simulator options of the first scan, job file dict or None)
CASES: dict[str, dict[str, Any]] = {
    "box": {"workpiece": "box", "views": 4},
    "box_random": {"workpiece": "box", "views": 4, "path": "random", "seed": 3},
    "cylinder_lying": {"workpiece": "cylinder_lying", "views": 4},
    "cylinder_lying_seed1": {"workpiece": "cylinder_lying", "views": 4, "seed": 1},
    "cylinder_lying_seed2": {"workpiece": "cylinder_lying", "views": 4, "seed": 2},
    "l_shape": {"workpiece": "l_shape", "views": 4},
    "wedge": {"workpiece": "wedge", "views": 4},
    "curved": {"workpiece": "curved", "views": 4},
    "box_yaw": {"workpiece": "box", "views": 4, "yaw_deg": 30.0, "position_mm": [120.0, -450.0]},
}


def run_case(name: str, opts: dict[str, Any], work: Path, views: int, image_scale: float | None) -> dict[str, Any]:
    from cadless.config import RunConfig
    from cadless.evaluate.gaps import gap_detection, reachable_coverage, reachable_views, truth_surface
    from cadless.o3d_adapter import read_points
    from cadless.pipeline import run
    from cadless.rescan import load_run_gaps, rescan
    from cadless.scan.folder import read_scan
    from cadless.scan.merge import merge_scans
    from cadless.scan.sensor_range import sensor_range_m
    from cadless.scan.sim_options import SimOptions, sim_config_from_options
    from cadless.scan.simulate import simulate

    d = work / name
    d.mkdir(parents=True, exist_ok=True)
    seed = int(opts.get("seed", 0))
    base = {k: v for k, v in opts.items() if k != "seed"}
    cfg1 = sim_config_from_options(SimOptions(**base, seed=seed, image_scale=image_scale, preset="d415"))
    simulate(d / "scan1", cfg1, progress=False)
    run(d / "scan1", d / "run1", RunConfig(seed=seed), overwrite=True)
    scan1 = read_scan(d / "scan1")
    rg = load_run_gaps(d / "run1")
    lo, hi = rg.analysis.vicinity.min_m, rg.analysis.vicinity.max_m
    t0 = time.perf_counter()
    from cadless.evaluate.distance import load_cad
    from cadless.robot.clearance import ClearanceSpheres

    true_pts = load_cad(d / "scan1" / "truth" / "workpiece.stl").sample_surface(0.005, 0)[0]
    checker = ClearanceSpheres(true_pts, (0.0, 0.0, 1.0), 0.0, scan1.cam2flange)
    reach = reachable_views(0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo)), scan1.camera,
                            scan1.cam2flange, sensor_range_m(scan1.camera, scan1.meta), checker=checker)
    surface = truth_surface(d / "scan1" / "truth", reach)
    t_reach = time.perf_counter() - t0
    detection = gap_detection(rg.analysis, surface)
    before = reachable_coverage(read_points(d / "run1" / "workpiece.ply").points_m, surface)
    res = rescan(d / "run1", views, overwrite=True)
    plan_opts = {k: v for k, v in base.items() if k not in ("views", "path")}
    cfg2 = sim_config_from_options(SimOptions(**plan_opts, seed=seed, image_scale=image_scale, preset="d415",
                                              plan=str(res.path)))
    simulate(d / "scan2", cfg2, progress=False)
    merged = merge_scans([read_scan(d / "scan1"), read_scan(d / "scan2")])
    m = run(merged, d / "run2", RunConfig(seed=seed), overwrite=True).metrics
    after = reachable_coverage(read_points(d / "run2" / "workpiece.ply").points_m, surface)
    return {"case": name, "reachable_views": len(reach), "reachable_s": round(t_reach, 1),
            "detection": detection, "before": before, "after": after, "rescan_views": len(res.proposal.views),
            "rescan_s": round(res.seconds, 3), "stop": res.proposal.stop_reason,
            "gains_mm2": [round(v.expected_gain_m2 * 1e6) for v in res.proposal.views],
            "estimate_before": rg.analysis.totals["coverage_estimate"],
            "estimate_after": (m.get("gaps") or {}).get("coverage_estimate")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", default="/tmp/rescan-bench")
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--views", type=int, default=3)
    ap.add_argument("--image-scale", type=float, default=None)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    out = []
    for name in args.cases.split(","):
        r = run_case(name, CASES[name], Path(args.work), args.views, args.image_scale)
        out.append(r)
        det, b, a = r["detection"], r["before"], r["after"]
        print(f"{name:15s} gaps: recall {100 * det['recall']:5.1f} %, false {100 * det['false_share']:4.1f} % "
              f"(unobserved {det['unobserved_true_m2'] * 1e6:6.0f} mm^2, reported {det['reported_m2'] * 1e6:6.0f}) | "
              f"reachable-visible within 2 mm: {100 * b['reachable_visible']:5.1f} % -> {100 * a['reachable_visible']:5.1f} "
              f"% with {r['rescan_views']} views (gains {r['gains_mm2']} mm^2; rescan {r['rescan_s']:.2f} s) | "
              f"estimate {100 * r['estimate_before']:.1f} -> {100 * (r['estimate_after'] or 0):.1f} %", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
