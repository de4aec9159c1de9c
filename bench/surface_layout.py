"""Stepover and coverage of zigzag paths on reconstructed curved parts, against the analytic truth.

Simulates a scan of ``cylinder_lying`` and ``sphere_cap`` (d415, 5 views, half-size images),
reconstructs it (``cadless run``, 2 mm voxels), plans the top within ``--tolerance-deg`` of +z
with each ``path.layout`` (planning alone: selection, planner and modifiers, no collision
repair) and measures on the true surface: the gap between neighbouring raster lines (arc
length around the cylinder's axis) and the share of the true surface within half a stepover
of a pass (a tool as wide as the stepover), of the nominal area (the true surface within the
tolerance) and of the selected one (the true surface next to the region the selector found on
the reconstruction). Prints a markdown table::

    .venv/bin/python bench/surface_layout.py [--out DIR] [--tolerance-deg 60]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from synthetic_scenes import coverage, cylinder_side_points, dome_points, line_offsets  # noqa: E402

from cadless import o3d_adapter  # noqa: E402
from cadless.cli import main  # noqa: E402
from cadless.scan.simulate import SimConfig, simulate  # noqa: E402
from cadless.select.registry import select_regions  # noqa: E402
from cadless.spatial import KDTree  # noqa: E402
from cadless.toolpath.job import plan_job_from  # noqa: E402
from cadless.toolpath.plan import plan_area  # noqa: E402

STEPOVER_M = 0.005


def _truth(part: str, centre_xy: tuple[float, float], tol_deg: float) -> np.ndarray:
    """Points of the true selected surface (the part's default size, placed at ``centre_xy``)."""
    if part == "cylinder_lying":
        return cylinder_side_points(half_angle_deg=tol_deg, centre_xy=centre_xy, step_m=0.0005).points_m
    a, h = 0.070, 0.045
    dome = dome_points(radius_m=(a * a + h * h) / (2 * h), height_m=h, centre_xy=centre_xy, step_m=0.0005)
    return dome.points_m[dome.normals[:, 2] >= math.cos(math.radians(tol_deg))]


def measure(root: Path, part: str, tol_deg: float, seed: int = 3, position_m: tuple[float, float] | None = None
            ) -> list[dict]:
    tag = f"{part}-{seed}" + ("" if position_m is None else f"-{position_m[0]:.3f}-{position_m[1]:.3f}")
    scan, out = root / f"scan-{tag}", root / f"run-{tag}"
    if not (scan / "scan.json").exists():
        simulate(scan, SimConfig(workpiece=part, views=5, image_scale=0.5, preset="d415", seed=seed,
                                 position_m=position_m), progress=False)
    if not (out / "workpiece.ply").exists() and main(["run", str(scan), "--out", str(out), "--voxel-mm", "2"]) != 0:
        raise SystemExit(f"{part}: cadless run failed")
    placed = json.loads((scan / "truth" / "truth.json").read_text())["workpiece"]["workpiece2base"]
    centre = (placed[0][3], placed[1][3])
    truth = _truth(part, centre, tol_deg)
    workpiece = o3d_adapter.read_points(out / "workpiece.ply")
    rows = []
    for layout in ("chart", "surface"):
        aj = plan_job_from(area={"mode": "face", "face": "top", "top_tolerance_deg": tol_deg},
                           path={"layout": layout}).areas[0]
        passes = [s.positions_m[s.contact] for s in plan_area(workpiece, aj)]
        # The selected area on the true surface: the true points next to the region the
        # selector found on the reconstruction (its rims are rounded and its borders ragged).
        region = np.vstack([r.points.points_m for r in select_regions(workpiece, aj.area)])
        near, _ = KDTree(region).query(truth, k=1)
        row = {"part": f"{part} (seed {seed})", "layout": layout, "segments": len(passes),
               "coverage": round(coverage(truth, passes, STEPOVER_M / 2), 4),
               "coverage_selected": round(coverage(truth[near <= 0.002], passes, STEPOVER_M / 2), 4)}
        if part == "cylinder_lying":
            r = 0.035
            gaps = np.diff(line_offsets(passes, lambda c: r * np.arctan2(c[:, 1] - centre[1], c[:, 2] - r)))
            row["gap_mm"] = [round(float(gaps.min()) * 1e3, 2), round(float(gaps.max()) * 1e3, 2)]
        rows.append(row)
    return rows


def run(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="folder for the scans and runs (default: a temporary one)")
    ap.add_argument("--tolerance-deg", type=float, default=60.0, help="top face: normals within this of +z")
    ap.add_argument("--seed", type=int, default=3, help="the simulated scan's seed")
    ap.add_argument("--position-mm", type=float, nargs=2, default=None,
                    help="the part's centre on the table (base x y)")
    args = ap.parse_args(argv)
    pos = None if args.position_mm is None else (args.position_mm[0] * 1e-3, args.position_mm[1] * 1e-3)
    with tempfile.TemporaryDirectory() as tmp:
        root = args.out or Path(tmp)
        root.mkdir(parents=True, exist_ok=True)
        rows = [r for part in ("cylinder_lying", "sphere_cap")
                for r in measure(root, part, args.tolerance_deg, args.seed, pos)]
    sys.stdout.write("| part | layout | segments | line gaps on the surface (mm) | coverage: nominal area | "
                     "selected area |\n|---|---|---|---|---|---|\n")
    for r in rows:
        gap = "-".join(f"{g:.2f}" for g in r["gap_mm"]) if "gap_mm" in r else "—"
        sys.stdout.write(f"| {r['part']} | {r['layout']} | {r['segments']} | {gap} | {100 * r['coverage']:.1f} % | "
                         f"{100 * r['coverage_selected']:.1f} % |\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(run())
