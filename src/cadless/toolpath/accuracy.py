"""Accuracy of a planned trajectory against a known true surface (simulator truth or CAD).

For every contact waypoint: the distance to the true surface *along the tool z axis* (the
direction the force controller corrects in), and the angle between tool z and the inward
true normal where that line meets the surface. Run on a finished run folder::

    .venv/bin/python -m cadless.toolpath.accuracy OUT SCAN/truth/workpiece.stl
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from cadless.geometry import rotvec_to_matrix

#: Half-length of the line searched along tool z, metres.
SEARCH_M = 0.02


def trajectory_errors(positions_m: np.ndarray, tool_z: np.ndarray, vertices_m: np.ndarray,
                      triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance along tool z to the true mesh, and the normal error, per waypoint.

    Parameters
    ----------
    positions_m : (N, 3) float64, metres, base frame
    tool_z : (N, 3) float64, unit, base frame
    vertices_m, triangles : the true surface (outward winding)

    Returns
    -------
    distance_m : (N,) float64, metres (inf where the line misses the surface)
    angle_rad : (N,) float64, radians, between tool z and the inward true normal
    """
    import open3d as o3d  # start-up: Open3D on first use

    centre = vertices_m.mean(0)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor((vertices_m - centre).astype(np.float32)),
                        o3d.core.Tensor(triangles.astype(np.uint32)))
    start = positions_m - SEARCH_M * tool_z - centre
    rays = np.hstack([start, tool_z]).astype(np.float32)
    hit = scene.cast_rays(o3d.core.Tensor(rays))
    t = hit["t_hit"].numpy().astype(np.float64)
    n = hit["primitive_normals"].numpy().astype(np.float64)
    dist = np.where(np.isfinite(t), np.abs(t - SEARCH_M), np.inf)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    ang = np.arccos(np.clip(np.einsum("ij,ij->i", tool_z, -n), -1.0, 1.0))
    return dist, np.where(np.isfinite(t), ang, np.nan)


def trajectory_accuracy(trajectory_json: str | Path, truth_mesh: str | Path) -> dict[str, Any]:
    """Summary (mm, degrees) of :func:`trajectory_errors` for a ``trajectory.json``."""
    from cadless.o3d_adapter import read_mesh  # start-up: Open3D on first use

    doc = json.loads(Path(trajectory_json).read_text())
    wps = [w for w in doc["waypoints"] if w["force_n"] > 0]
    p = np.array([w["position_m"] for w in wps])
    z = np.array([rotvec_to_matrix(w["rotvec_rad"])[:, 2] for w in wps])
    mesh = read_mesh(truth_mesh)
    d, a = trajectory_errors(p, z, mesh.vertices_m, mesh.triangles)
    return {"contact_waypoints": len(wps), "missed": int((~np.isfinite(d)).sum()),
            "distance_mm": {"mean": float(np.mean(d) * 1e3), "max": float(np.max(d) * 1e3)},
            "angle_deg": {"mean": float(np.degrees(np.nanmean(a))), "max": float(np.degrees(np.nanmax(a)))}}


if __name__ == "__main__":  # pragma: no cover
    out, truth = sys.argv[1], sys.argv[2]
    sys.stdout.write(json.dumps(trajectory_accuracy(Path(out) / "trajectory.json", truth), indent=1) + "\n")
