"""Can a turn of the tool about its axis clear a side face? Every 15 deg x every IK branch.

For a run folder (``cadless run``) and a face (``front``, ``left``, ...): the face's passes as
planned (``plan_trajectory``, before the collision check), and at about 40 of their contact
waypoints the best clearance (sphere model, its error subtracted, in a contact pass) over
every turn of the tool about its own axis (0, 15, ... 345 deg) and every inverse-kinematics
branch, with the TCP's height above the table and the body that limits it::

    .venv/bin/python bench/face_turns.py RUN front

(docs/planning.md, "No turn of the tool helps").
"""

from __future__ import annotations

import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

from cadless import o3d_adapter
from cadless.config import load_job
from cadless.pipeline import _replan_scene, _table_from_metrics
from cadless.robot.cellmodel import BODIES, cell_model
from cadless.robot.configuration import rz
from cadless.robot.frames import flange2base_from_tcp, tcp2base_matrices
from cadless.toolpath.plan import plan_trajectory
from cadless.trajectory import CONTACT


def main(run: Path, face: str, samples: int = 40) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        job = Path(tmp) / "job.yaml"
        job.write_text(f"area: {{mode: face, face: {face}}}\n")
        plan_job = load_job(job).plan_job()
    wp = o3d_adapter.read_points(run / "workpiece.ply")
    traj = plan_trajectory(wp, plan_job)
    metrics = json.loads((run / "metrics.json").read_text())
    sc = _replan_scene(run, _table_from_metrics(metrics, run), metrics)
    cell = cell_model(wp.points_m, traj.tcp2flange, scene_points_m=sc.scene_points_m, table_plane=sc.table_plane,
                      cam2flange=sc.cam2flange, keepout_boxes_m=sc.keepout_boxes_m)
    n, d = cell.table_plane[:3], cell.table_plane[3]
    ci = np.flatnonzero(traj.kind == CONTACT)
    ci = ci[:: max(1, len(ci) // samples)]
    print(f"{run.name} face {face}: {int((traj.kind == CONTACT).sum())} contact waypoints")
    print("| TCP height above the table (mm) | best clearance (mm) | at turn (deg) | closest body |")
    print("|---|---|---|---|")
    for i in ci:
        best = (-math.inf, 0.0, "")
        for deg in range(0, 360, 15):
            r = traj.rotations[i] @ rz(math.radians(deg))
            f2b = flange2base_from_tcp(tcp2base_matrices(traj.positions_m[i:i + 1], r[None]), traj.tcp2flange)[0]
            sols = cell.robot.inverse(f2b, np.zeros(6))
            if not len(sols):
                continue
            c, b, _ = cell.clearance(np.asarray(sols), np.ones(len(sols), bool))
            k = int(np.argmax(c))
            if c[k] - cell.model_error_m > best[0]:
                best = (float(c[k]) - cell.model_error_m, float(deg), BODIES[int(b[k])])
        h = float(traj.positions_m[i] @ n + d)
        print(f"| {1e3 * h:.1f} | {1e3 * best[0]:.1f} | {best[1]:.0f} | {best[2]} |")


if __name__ == "__main__":
    main(Path(sys.argv[1]), sys.argv[2])
