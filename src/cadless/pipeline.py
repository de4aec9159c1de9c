"""The one place that knows the order of the stages.

``run``: scan -> camera poses -> working volume -> TSDF fusion -> workpiece extraction ->
(planning and export, added by later stages) -> outputs written atomically.
"""

from __future__ import annotations

import json
import logging
import os
import resource
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cadless import __version__
from cadless.config import RunConfig
from cadless.errors import ScanFormatError
from cadless.outdir import atomic_output_dir
from cadless.progress import progress
from cadless.scan.folder import Scan, load_frame, read_scan

log = logging.getLogger(__name__)


@dataclass
class StageTimer:
    """Wall-clock seconds per stage, in the order the stages ran."""

    timings_s: dict[str, float] = field(default_factory=dict)
    _t0: float = field(default_factory=time.perf_counter)

    def stage(self, name: str) -> _Stage:
        return _Stage(self, name)


class _Stage:
    def __init__(self, timer: StageTimer, name: str):
        self.timer, self.name = timer, name

    def __enter__(self) -> _Stage:
        self.t = time.perf_counter()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.timer.timings_s[self.name] = self.timer.timings_s.get(self.name, 0.0) + time.perf_counter() - self.t


@dataclass(frozen=True, eq=False)
class RunResult:
    """What :func:`run` produced (the folder is already written)."""

    out: Path
    metrics: dict[str, Any]


def load_frames(scan: Scan, threads: int = 2) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Decode every frame (PNG decoding runs in ``threads`` threads; OpenCV drops the GIL)."""
    n = len(scan.frames)
    if threads <= 1 or n == 1:
        pairs = [load_frame(scan, i) for i in progress(range(n), "load", n)]
    else:
        with ThreadPoolExecutor(max_workers=threads) as ex:
            pairs = list(progress(ex.map(lambda i: load_frame(scan, i), range(n)), "load", n))
    colors = [c for c, _ in pairs]
    depths = [d for _, d in pairs]
    empty = [i for i, d in enumerate(depths) if not d.any()]
    if len(empty) == n:
        raise ScanFormatError(f"{scan.root}: no frame has any depth (all {n} depth images are 0)")
    if empty:
        log.warning("frames %s have no depth at all; they add nothing", empty)
    return colors, depths


def run(scan_path: str | os.PathLike, out: str | os.PathLike, cfg: RunConfig = RunConfig()) -> RunResult:
    """Reconstruct the workpiece of a scan and write the run folder (contracts section 3).

    Parameters
    ----------
    scan_path : path
        A scan folder (contracts section 1).
    out : path
        Output folder; written to a temporary sibling and renamed only when complete.
    cfg : RunConfig

    Returns
    -------
    RunResult

    Raises
    ------
    CadlessError
        Any stage error, with a one-line message naming the file, frame or field.
    """
    # Deferred imports: the CLI imports this module for every command.
    from cadless import o3d_adapter
    from cadless.fuse.tsdf import TSDFVolume
    from cadless.fuse.volume import infer_working_volume
    from cadless.poses.robot import acquisition_time_s, robot_camera_poses
    from cadless.segment.workpiece import extract_workpiece
    from cadless.surface import PointSet

    cfg = cfg.check()
    timer = StageTimer()
    rng = np.random.default_rng(cfg.seed)
    with timer.stage("load"):
        scan = read_scan(scan_path)
        colors, depths = load_frames(scan, cfg.load_threads)
    with timer.stage("poses"):
        cam2base = robot_camera_poses(scan)
    with timer.stage("working_volume"):
        if cfg.job.working_area is not None:
            area = cfg.job.working_area
            area_source = "job"
        else:
            inferred = infer_working_volume(cam2base, scan.camera, depths, cfg.volume, rng)
            area = inferred.box
            area_source = f"inferred ({inferred.method})"
    log.info("working volume (%s): %s", area_source, area)
    with timer.stage("fusion"):
        volume = TSDFVolume(scan.camera, cfg.fusion, area)
        for i in progress(range(len(scan.frames)), "fuse", len(scan.frames)):
            volume.integrate(depths[i], colors[i], cam2base[i])
        model = volume.extract_mesh()
    with timer.stage("extraction"):
        scene = PointSet(model.vertices_m, model.normals, model.colors)
        extraction = extract_workpiece(scene, area, cfg.extraction, rng, cam2base[:, :3, 3],
                                       cfg.fusion.voxel_size_m)
    warnings = []
    if extraction.touches:
        warnings.append(f"the workpiece reaches the working area's {', '.join(extraction.touches)} side(s); "
                        "it may extend beyond the area and be cut there (give a larger "
                        "cell.working_area in the job)")
    for w in warnings:
        log.warning(w)
    timer.timings_s["planning"] = 0.0
    with atomic_output_dir(out) as tmp:
        with timer.stage("export"):
            o3d_adapter.write_mesh(tmp / "model.ply", model)
            o3d_adapter.write_points(tmp / "workpiece.ply", extraction.workpiece)
            (tmp / "config.yaml").write_text(cfg.to_yaml())
        wp = extraction.workpiece.points_m
        metrics = {
            "format": "cadless-metrics", "version": 1, "cadless": __version__,
            "scan": str(scan.root), "frames": len(scan.frames), "pose_source": cfg.poses,
            "timings_s": {}, "acquisition_time_s": acquisition_time_s(scan), "accuracy": None,
            "working_area": {"source": area_source, **area.to_json()},
            "table_plane": extraction.table.to_json(),
            "points": extraction.counts,
            "model": {"vertices": len(model), "triangles": int(len(model.triangles)),
                      "voxel_size_m": cfg.fusion.voxel_size_m, "blocks": volume.block_count,
                      "volume_memory_mb": round(volume.memory_bytes / 1e6, 1)},
            "workpiece": {"points": len(wp), "bbox_min_m": wp.min(0).tolist(), "bbox_max_m": wp.max(0).tolist()},
            "warnings": warnings,
        }
        timings = dict(timer.timings_s)
        timings["total"] = time.perf_counter() - timer._t0
        order = ["load", "poses", "working_volume", "fusion", "extraction", "planning", "export", "total"]
        metrics["timings_s"] = {k: round(timings.get(k, 0.0), 4) for k in order}
        metrics["peak_memory_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
        (tmp / "metrics.json").write_text(json.dumps(metrics, indent=1))
    return RunResult(Path(out), metrics)
