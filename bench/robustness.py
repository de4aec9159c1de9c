#!/usr/bin/env python3
"""``cadless bench --robustness``: a fixed matrix of randomized cells through every pose source.

Each scene of :data:`MATRIX` is a seed and a few pinned families for
:func:`cadless.scan.randomize.randomize` (so the matrix covers every family value, at least
12 continuous sweeps and 12 stop-and-go one-ring scans); it is simulated at full
resolution, then run through ``cadless run --poses SOURCE`` for every pose source
(``robot``, ``hybrid``, ``odometry`` on sweeps only, and ``auto`` when ``cadless run
--help`` lists it) and measured with ``cadless evaluate OUT --truth SCAN/truth
--no-execution``. Collected per scene and source: success (exit code and the one-line
error), mean / p95 distance to the true surface, coverage (share of the visible true
surface within 2 mm), trajectory errors (ATE / RPE of ``OUT/poses.json`` against the true
camera poses, n/a without that file), hand-eye error (``metrics.json``
``poses.calibration.cam2flange_estimated`` vs ``truth cam2flange_true``; for robot poses
the reported one), depth-scale bias found vs true, and the wall time of the run. On each
sweep the legacy pairwise odometry chain of the baseline (``bench/baseline_o3d019.py
--odometry --no-fusion`` in ``.venv-o3d019``) runs too: whether it completes, its failed
pairs and its trajectory error.

Results: ``OUT/robustness.json`` (raw) and a section of ``docs/benchmarks.md`` (per-family
tables), replaced on each run. Scenes and runs already done are kept (``--force`` redoes
them); each scene is locked while it runs, so several harnesses (or ``--jobs N``) can share
one ``OUT``. ``--quick`` runs 3 tiny scenes (quarter-size images, few frames) for the test
suite; its figures are not benchmarks.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import fcntl
import hashlib
import json
import logging
import math
import os
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cadless.benchmark import ROBUSTNESS_BEGIN as SECTION_BEGIN
from cadless.benchmark import ROBUSTNESS_END as SECTION_END
import yaml

from cadless.config import RunConfig, run_config_from_dict
from cadless.errors import CadlessError
from cadless.evaluate.trajectory_error import run_trajectory_errors, trajectory_errors
from cadless.geometry import invert_transform, rotation_angle_rad
from cadless.scan.randomize import randomize
from cadless.scan.simulate import ContinuousConfig, SimConfig, scene_families, simulate, write_stl
from cadless.scan.textures import TEXTURE_KINDS, TextureConfig
from cadless.scan.workpieces import l_shape

log = logging.getLogger("cadless.bench.robustness")

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "bench" / "out" / "robustness"
DOC = ROOT / "docs" / "benchmarks.md"
DEFAULT_SOURCES = ("robot", "hybrid", "odometry")
#: Wall-time limit of one ``cadless run`` / evaluation / baseline, seconds.
RUN_TIMEOUT_S = 1800
#: A scene has a systematic error (issue 10's targets) from these sizes on.
SYSTEMATIC_HAND_EYE_M, SYSTEMATIC_HAND_EYE_DEG, SYSTEMATIC_SCALE = 0.0005, 0.1, 0.001


@dataclass(frozen=True)
class Scene:
    """One scene of the matrix: ``randomize(seed, pins, overrides)``."""

    key: str
    seed: int
    pins: dict[str, Any] = field(default_factory=dict)
    overrides: dict[str, Any] = field(default_factory=dict)

    def config(self, work: Path) -> SimConfig:
        overrides = dict(self.overrides)
        if overrides.get("workpiece") == "MESH":
            overrides["workpiece"] = str(_mesh_file(work))
            overrides["mesh_scale"] = 0.001
        return randomize(self.seed, self.pins, overrides)


#: The issue's repetitive table: a smooth checker of ~4 cm period (the motion between keyframes).
ISSUE_CHECKER = TextureConfig(kind="checker", albedo=(0.55, 0.5, 0.42), contrast=0.35, period_m=0.04, sharp=False)
_SWEEPS = [  # (path, texture, sensor, resolution, step_mm, part)
    ("half_rectangle", "checker", "d415", (1280, 720), 14, "box"),
    ("ring", "stripes", "d415", (1280, 720), 10, "curved"),
    ("half_rectangle", "speckle", "d415", (848, 480), 20, "cylinder"),
    ("ring", "none", "d435", (848, 480), 12, "wedge"),
    ("half_rectangle", "low_contrast", "d415", (1280, 720), 8, "l_shape"),
    ("ring", "wood", "kinect", (640, 480), 25, "sphere_cap"),
    ("half_rectangle", "checker", "d435", (848, 480), 16, "extruded_polygon"),
    ("ring", "stripes", "d415", (848, 480), 18, "cylinder_lying"),
    ("half_rectangle", "wood", "d415", (1280, 720), 6, "plane_top"),
    ("ring", "speckle", "d435", (1280, 720), 22, "box"),
    ("half_rectangle", "none", "kinect", (640, 480), 11, "curved"),
    ("ring", "checker", "d415", (1280, 720), 14, "MESH"),
    ("half_rectangle", "stripes", "d415", (848, 480), 9, "wedge"),
    ("ring", "low_contrast", "d435", (848, 480), 15, "cylinder"),
]
_RINGS = [  # (errors, texture, sensor, part)
    ("harsh", "wood", "d415", "box"), ("moderate", "checker", "d415", "curved"), ("mild", "speckle", "d435", "wedge"),
    ("harsh", "stripes", "d415", "cylinder"), ("moderate", "none", "kinect", "l_shape"),
    ("none", "low_contrast", "d415", "sphere_cap"), ("harsh", "speckle", "d435", "extruded_polygon"),
    ("mild", "wood", "d415", "plane_top"), ("moderate", "checker", "d435", "cylinder_lying"),
    ("harsh", "low_contrast", "d415", "box"), ("moderate", "stripes", "kinect", "curved"),
    ("mild", "none", "d415", "wedge"),
]
_OTHERS = [  # (path, calibration views, errors, mount)
    ("ring", True, "harsh", "along"), ("ring", True, "moderate", "tilted"), ("ring", True, "mild", "sideways"),
    ("ring", True, "harsh", "tilted"),
    ("two_rings", False, "harsh", "along"), ("two_rings", False, "moderate", "sideways"),
    ("two_rings", False, "mild", "tilted"), ("two_rings", True, "harsh", "along"),
    ("two_rings", False, "none", "along"), ("two_rings", False, "moderate", "tilted"),
    ("random", False, "harsh", "along"), ("random", False, "moderate", "tilted"), ("random", True, "harsh", "sideways"),
    ("random", False, "mild", "along"), ("random", True, "moderate", "along"), ("random", False, "none", "tilted"),
    ("half_rectangle", False, "harsh", "along"), ("half_rectangle", False, "moderate", "sideways"),
    ("half_rectangle", True, "harsh", "tilted"), ("half_rectangle", False, "mild", "along"),
    ("half_rectangle", True, "moderate", "along"), ("half_rectangle", False, "none", "sideways"),
]


def _cycle(scenes: list[Scene]) -> list[Scene]:
    """Pin the families a scene leaves open in turn, so that the matrix covers every value
    by construction (the values' own parameters are still drawn)."""
    out = []
    for i, s in enumerate(scenes):
        pins = dict(s.pins)
        pins.setdefault("part_texture", TEXTURE_KINDS[i % len(TEXTURE_KINDS)])
        pins.setdefault("lighting", ("lens", "lens+room")[i % 2])
        if pins.get("sensor") != "kinect":
            pins.setdefault("depth_unit_m", (0.001, 0.0001)[(i // 2) % 2])
        pins.setdefault("mount", ("along", "tilted", "along", "sideways")[i % 4])
        pins.setdefault("errors", ("harsh", "moderate", "mild", "none")[i % 4])
        out.append(dataclasses.replace(s, pins=pins))
    return out


def _matrix() -> list[Scene]:
    scenes = []
    for k, (path, tex, sensor, res, step, part) in enumerate(_SWEEPS):
        pins = {"path": path, "capture": "continuous", "texture": tex, "sensor": sensor, "resolution": res,
                "step_m": step * 1e-3}
        overrides = {"workpiece": part} if part == "MESH" else {}
        if part != "MESH":
            pins["workpiece"] = part
        if k == 0:
            overrides["table_texture"] = ISSUE_CHECKER
        scenes.append(Scene(f"sweep-{k + 1:02d}", 1000 + k, pins, overrides))
    for k, (errors, tex, sensor, part) in enumerate(_RINGS):
        scenes.append(Scene(f"ring-{k + 1:02d}", 2000 + k, {"path": "ring", "capture": "stop_and_go",
                                                             "calibration_views": False, "errors": errors,
                                                             "texture": tex, "sensor": sensor, "workpiece": part}))
    for k, (path, calib, errors, mount) in enumerate(_OTHERS):
        short = {"half_rectangle": "halfrect", "two_rings": "tworings"}.get(path, path)
        scenes.append(Scene(f"{short}{'-cal' if calib else ''}-{k + 1:02d}", 3000 + k,
                            {"path": path, "capture": "stop_and_go", "calibration_views": calib, "errors": errors,
                             "mount": mount}))
    return _cycle(scenes)


#: The fixed matrix (seeds and pins fixed here; everything else drawn from the seed).
MATRIX: tuple[Scene, ...] = tuple(_matrix())
#: ``--quick``: three tiny scenes (quarter-size images, few frames).
QUICK: tuple[Scene, ...] = (
    Scene("quick-ring", 11, {"path": "ring", "capture": "stop_and_go", "views": 4, "calibration_views": False},
          {"image_scale": 0.25}),
    Scene("quick-sweep", 12, {"path": "half_rectangle", "capture": "continuous", "texture": "wood"},
          {"image_scale": 0.25, "continuous": ContinuousConfig(n_frames=10, speed_m_s=0.15)}),
    Scene("quick-random", 13, {"path": "random", "capture": "stop_and_go", "views": 4}, {"image_scale": 0.25}),
)


def _mesh_file(work: Path) -> Path:
    """A user mesh for the ``mesh file`` family: an L-bracket as an STL in millimetres."""
    path = work / "user-part-mm.stl"
    if not path.is_file():
        wp = l_shape((0.15, 0.12, 0.05))
        tmp = path.with_name(f".{path.name}.{os.getpid()}.stl")
        write_stl(tmp, wp.vertices * 1000.0 + [200.0, 100.0, 5.0], wp.triangles)
        os.replace(tmp, path)
    return path


# ------------------------------------------------------------------------------ helpers


def pose_sources(cadless: Sequence[str]) -> tuple[str, ...]:
    """The default pose sources, plus ``auto`` when ``cadless run --help`` lists it."""
    out = subprocess.run([*cadless, "run", "--help"], capture_output=True, text=True, timeout=120).stdout
    m = re.search(r"--poses\s*\{([a-z_,]+)\}", out)
    listed = m.group(1).split(",") if m else []
    return DEFAULT_SOURCES + (("auto",) if "auto" in listed else ())


def _cadless_cmd() -> list[str]:
    exe = Path(sys.executable).with_name("cadless")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "cadless.cli"]


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    """An exclusive lock on ``path`` (created), held for the block: one harness per scene."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _write_json(path: Path, doc: Any) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(doc, indent=1, default=float))
    os.replace(tmp, path)


def _digest(doc: Any) -> str:
    return hashlib.sha1(json.dumps(doc, sort_keys=True, default=float).encode()).hexdigest()[:16]


def _run(cmd: list[str], timeout_s: float) -> tuple[int, float, str]:
    """Exit code, wall seconds and the last stderr line of a child process."""
    with tempfile.TemporaryFile("w+") as err:
        t = time.perf_counter()
        try:
            rc = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=err, text=True, timeout=timeout_s).returncode
        except subprocess.TimeoutExpired:
            return 124, time.perf_counter() - t, f"timed out after {timeout_s:.0f} s"
        wall = time.perf_counter() - t
        err.seek(0)
        lines = [ln for ln in err.read().strip().splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("cadless: ") or ln.startswith("error")]
    return rc, wall, (errors[-1] if errors else (lines[-1] if lines else ""))


def _pose_error_mm_deg(a2b: Any, b2b: Any) -> tuple[float, float]:
    d = invert_transform(np.asarray(a2b)) @ np.asarray(b2b)
    return float(np.linalg.norm(d[:3, 3]) * 1e3), math.degrees(rotation_angle_rad(np.eye(3), d[:3, :3]))


def _systematic(truth: dict[str, Any]) -> bool:
    he = truth["hand_eye_error"]
    t = float(np.linalg.norm(he["translation_m"]))
    r = math.degrees(float(np.linalg.norm(he["rotation_rad"])))
    return t >= SYSTEMATIC_HAND_EYE_M or r >= SYSTEMATIC_HAND_EYE_DEG or \
        abs(truth["errors"]["depth_scale_bias"]) >= SYSTEMATIC_SCALE


# ------------------------------------------------------------------------------ one scene


@dataclass(frozen=True)
class Options:
    """Settings of :func:`run_matrix`."""

    out: Path = DEFAULT_OUT
    doc: Path | None = DOC
    quick: bool = False
    sources: tuple[str, ...] | None = None
    jobs: int = 1
    force: bool = False
    baseline: bool = True
    baseline_python: Path = ROOT / ".venv-o3d019" / "bin" / "python"
    only: tuple[str, ...] = ()
    #: Run the scenes as tasks on this Ray cluster (``auto``, ``local`` or an address; the
    #: work folder must be shared by its nodes); None: local processes (``jobs``).
    ray: str | None = None


def _ensure_scan(scene: Scene, cfg: SimConfig, work: Path, force: bool) -> Path:
    path = work / "scans" / scene.key
    meta = path / "scan.json"
    if meta.is_file() and not force:
        try:
            if json.loads(meta.read_text()).get("simulator", {}).get("config") == json.loads(json.dumps(cfg.to_json())):
                return path
        except (OSError, ValueError):
            pass
    log.info("simulating %s", scene.key)
    simulate(path, cfg, progress=False)
    return path


def _quick_config(work: Path) -> Path:
    """Full-resolution odometry strides on quarter-size images (as ``cadless bench --quick``)."""
    doc = yaml.safe_load(RunConfig().to_yaml())
    for section in ("odometry", "hybrid"):
        doc[section] = {**doc[section], "stride_px": 1}
    path = work / "quick-config.yaml"
    if not path.is_file():
        tmp = path.with_name(f".{path.name}.{os.getpid()}")
        tmp.write_text(run_config_from_dict(doc, "robustness quick config").to_yaml())
        os.replace(tmp, path)
    return path


def run_source(scene: Scene, scan: Path, source: str, work: Path, truth: dict[str, Any], quick: bool,
               cadless: Sequence[str]) -> dict[str, Any]:
    """``cadless run --poses SOURCE`` + ``cadless evaluate`` on one scan; the measured row."""
    run_dir = work / "runs" / f"{scene.key}--{source}"
    cmd = [*cadless, "run", str(scan), "--out", str(run_dir), "--poses", source]
    if quick:
        cmd += ["--config", str(_quick_config(work))]
    rc, wall, error = _run(cmd, RUN_TIMEOUT_S)
    row: dict[str, Any] = {"scene": scene.key, "source": source, "exit_code": rc, "ok": rc == 0,
                           "error": None if rc == 0 else error, "time_s": wall}
    metrics_path = run_dir / "metrics.json"
    if not (run_dir / "workpiece.ply").is_file() or not metrics_path.is_file():
        return row
    erc, ewall, eerror = _run([*cadless, "evaluate", str(run_dir), "--truth", str(scan / "truth"), "--no-execution"],
                              RUN_TIMEOUT_S)
    row["evaluate"] = {"exit_code": erc, "error": None if erc == 0 else eerror, "time_s": ewall}
    m = json.loads(metrics_path.read_text())
    acc = m.get("accuracy") or {}
    if acc:
        row["accuracy"] = {"mean_mm": acc["to_cad"]["mean"] * 1e3, "p95_mm": acc["to_cad"]["p95"] * 1e3,
                           "coverage": acc["from_cad"]["coverage_within_2mm"]}
    row["frames_used"] = (m.get("poses") or {}).get("frames_used")
    try:
        traj = run_trajectory_errors(run_dir, [f["cam2base"] for f in truth["frames"]])
    except (ValueError, OSError) as exc:
        traj = {"error": str(exc)}
    row["trajectory"] = traj
    cal = (m.get("poses") or {}).get("calibration")
    true = truth["cam2flange_true"]
    t_rep, r_rep = _pose_error_mm_deg(true, truth["cam2flange_reported"])
    true_bias = truth["errors"]["depth_scale_bias"]
    if cal and cal.get("cam2flange_estimated") is not None:
        t, r = _pose_error_mm_deg(true, cal["cam2flange_estimated"])
        applied = bool(cal.get("applied", True))
        found = cal.get("depth_scale_bias")
        row["hand_eye"] = {"of": "estimated", "translation_mm": t, "rotation_deg": r, "status": cal.get("status"),
                           "applied": applied, "used_translation_mm": t if applied else t_rep,
                           "used_rotation_deg": r if applied else r_rep}
        row["depth_scale"] = {"found": found, "true": true_bias,
                              "used": (found or 0.0) if applied else 0.0}
    else:
        row["hand_eye"] = {"of": "reported", "translation_mm": t_rep, "rotation_deg": r_rep,
                           "used_translation_mm": t_rep, "used_rotation_deg": r_rep}
        row["depth_scale"] = {"found": None, "true": true_bias, "used": 0.0}
    return row


def run_baseline(scene: Scene, scan: Path, work: Path, truth: dict[str, Any], python: Path) -> dict[str, Any]:
    """The legacy pairwise odometry chain (no fusion) on a sweep; its trajectory error."""
    out = work / "baseline" / scene.key
    cmd = [str(python), str(ROOT / "bench" / "baseline_o3d019.py"), str(scan), "--out", str(out), "--odometry",
           "--no-fusion"]
    rc, wall, error = _run(cmd, RUN_TIMEOUT_S)
    row: dict[str, Any] = {"scene": scene.key, "exit_code": rc, "completes": rc == 0, "error": None if rc == 0 else error,
                           "time_s": wall}
    if rc == 0:
        b = json.loads((out / "baseline.json").read_text())
        row["odometry_failures"] = b.get("odometry_failures")
        row["trajectory"] = trajectory_errors(b["cam2base"], [f["cam2base"] for f in truth["frames"]])
    return row


def run_scene(scene: Scene, opts: Options, sources: Sequence[str]) -> list[dict[str, Any]]:
    """Simulate one scene (if needed) and every pose source on it (those not done yet)."""
    work = Path(opts.out)
    cadless = _cadless_cmd()
    with _locked(work / "locks" / f"{scene.key}.lock"):
        try:
            cfg = scene.config(work)
            scan = _ensure_scan(scene, cfg, work, opts.force)
        except (CadlessError, OSError) as exc:   # a scene that cannot be made fails its runs, not the matrix
            info = {"scene": scene.key, "seed": scene.seed, "pins": dict(scene.pins), "families": {}, "frames": 0,
                    "sweep": scene.pins.get("capture") == "continuous", "step_mm": None, "systematic": False}
            return [{"scene": scene.key, "source": s, "exit_code": None, "ok": False, "time_s": 0.0,
                     "error": f"scene could not be simulated: {exc}", "scene_info": info} for s in sources]
        truth = json.loads((scan / "truth" / "truth.json").read_text())
        sweep = cfg.mode == "continuous"
        info = {"scene": scene.key, "seed": scene.seed, "pins": {k: v for k, v in scene.pins.items()},
                "families": scene_families(cfg), "frames": len(truth["frames"]), "sweep": sweep,
                "step_mm": (cfg.continuous.step_m or 0) * 1e3 if sweep else None, "systematic": _systematic(truth),
                "hand_eye_injected_mm_deg": _pose_error_mm_deg(truth["cam2flange_true"], truth["cam2flange_reported"]),
                "depth_scale_bias": truth["errors"]["depth_scale_bias"], "config_digest": _digest(cfg.to_json())}
        rows = []
        for source in sources:
            if source == "odometry" and not sweep:
                continue
            path = work / "results" / f"{scene.key}--{source}.json"
            if path.is_file() and not opts.force:
                old = json.loads(path.read_text())
                if old.get("scene_info", {}).get("config_digest") == info["config_digest"]:
                    rows.append(old)
                    continue
            log.info("%s: %s poses", scene.key, source)
            row = {**run_source(scene, scan, source, work, truth, opts.quick, cadless), "scene_info": info}
            path.parent.mkdir(parents=True, exist_ok=True)
            _write_json(path, row)
            rows.append(row)
        if sweep and opts.baseline and not opts.quick:
            path = work / "results" / f"{scene.key}--baseline.json"
            # a stored result of the same scene is reused even where the legacy env is absent
            if path.is_file() and not opts.force and \
                    json.loads(path.read_text()).get("scene_info", {}).get("config_digest") == info["config_digest"]:
                rows.append(json.loads(path.read_text()))
            elif Path(opts.baseline_python).exists():
                log.info("%s: legacy odometry chain", scene.key)
                row = {**run_baseline(scene, scan, work, truth, Path(opts.baseline_python)), "source": "baseline",
                       "scene_info": info}
                path.parent.mkdir(parents=True, exist_ok=True)
                _write_json(path, row)
                rows.append(row)
    return rows


def _scene_worker(args: tuple[Scene, Options, tuple[str, ...]]) -> list[dict[str, Any]]:
    return run_scene(*args)


def _on_ray(jobs: list[tuple[Scene, Options, tuple[str, ...]]], opts: Options) -> Iterator[list[dict[str, Any]]]:
    """The scenes as Ray tasks (``cadless batch`` runs scans the same way: src/cadless/batch.py),
    yielded in order; a task whose worker dies is retried once by Ray."""
    import ray  # the optional extra (pip install -e '.[ray]')

    started = not ray.is_initialized()
    if started:
        ray.init(**({"num_cpus": max(1, opts.jobs)} if opts.ray == "local" else {"address": opts.ray}),
                 include_dashboard=False, log_to_driver=False)
    try:
        task = ray.remote(num_cpus=1, max_retries=1)(_scene_worker)
        for ref in [task.remote(job) for job in jobs]:
            yield ray.get(ref)
    finally:
        if started:
            ray.shutdown()


def run_matrix(opts: Options = Options(), say: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run the matrix (or the quick one); write ``OUT/robustness.json`` and the doc section.

    Returns
    -------
    dict
        The document written to ``robustness.json``.
    """
    say = say or (lambda line: (sys.stdout.write(line + "\n"), sys.stdout.flush()))
    work = Path(opts.out)
    work.mkdir(parents=True, exist_ok=True)
    scenes = [s for s in (QUICK if opts.quick else MATRIX) if not opts.only or s.key in opts.only]
    sources = tuple(opts.sources) if opts.sources else pose_sources(_cadless_cmd())
    if opts.baseline and not opts.quick and not Path(opts.baseline_python).exists():
        log.warning("legacy baseline: %s not found, only stored results are used (run bash bench/setup_baseline_env.sh)",
                    opts.baseline_python)
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    jobs = [(s, opts, sources) for s in scenes]
    if opts.ray:
        for scene_rows in _on_ray(jobs, opts):
            rows += scene_rows
            say(summary_line(scene_rows))
    elif opts.jobs > 1:
        with ProcessPoolExecutor(opts.jobs) as pool:
            for scene_rows in pool.map(_scene_worker, jobs):
                rows += scene_rows
                say(summary_line(scene_rows))
    else:
        for job in jobs:
            scene_rows = _scene_worker(job)
            rows += scene_rows
            say(summary_line(scene_rows))
    result = {"format": "cadless-robustness", "version": 1, "quick": opts.quick, "date": time.strftime("%Y-%m-%d %H:%M"),
              "machine": machine(), "sources": list(sources), "wall_s": time.perf_counter() - t0,
              "scenes": list({r["scene_info"]["scene"]: r["scene_info"] for r in rows}.values()), "rows": rows}
    result["targets"] = targets(rows)
    _write_json(work / "robustness.json", result)
    if opts.doc is not None:
        write_section(Path(opts.doc), markdown(result))
    return result


def machine() -> str:
    try:
        model = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        model = platform.machine()
    return f"{os.cpu_count()} cores ({model}), {platform.system()} {platform.release()}, Python {platform.python_version()}"


def summary_line(rows: list[dict[str, Any]]) -> str:
    if not rows:
        return ""
    info = rows[0]["scene_info"]
    parts = []
    for r in rows:
        if r["source"] == "baseline":
            parts.append(f"legacy chain {'ok' if r['completes'] else 'FAIL'}"
                         + (f" ATE {r['trajectory']['ate_m']['rmse'] * 1e3:.1f} mm" if r.get("trajectory") else ""))
        elif "accuracy" in r:
            parts.append(f"{r['source']} {'ok' if r['ok'] else 'FAIL'} {r['accuracy']['mean_mm']:.2f} mm")
        else:
            parts.append(f"{r['source']} FAIL ({(r.get('error') or '')[:80]})")
    return f"{info['scene']:16s} {info['frames']:3d} frames: " + "; ".join(parts)


# ------------------------------------------------------------------------------ tables


def _median(values: list[float]) -> float | None:
    values = [v for v in values if v is not None and math.isfinite(v)]
    return statistics.median(values) if values else None


def _f(value: float | None, fmt: str = "{:.2f}") -> str:
    return "n/a" if value is None else fmt.format(value)


def aggregate(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Success rate and medians (over the scenes that succeeded) of a group of rows."""
    n = len(rows)
    ok = [r for r in rows if r.get("ok")]
    acc = [r["accuracy"] for r in ok if r.get("accuracy")]
    traj = [r["trajectory"] for r in ok if isinstance(r.get("trajectory"), dict) and "ate_m" in r["trajectory"]]
    he = [r["hand_eye"] for r in ok if r.get("hand_eye")]
    est = [h for h in he if h.get("of") == "estimated"]
    ds = [r["depth_scale"] for r in ok if r.get("depth_scale")]
    return {"n": n, "ok": len(ok), "mean_mm": _median([a["mean_mm"] for a in acc]),
            "p95_mm": _median([a["p95_mm"] for a in acc]),
            "coverage": _median([a["coverage"] for a in acc]),
            "ate_mm": _median([t["ate_m"]["rmse"] * 1e3 for t in traj]),
            "rpe_mm": _median([t["rpe_translation_m"]["rmse"] * 1e3 for t in traj
                               if math.isfinite(t["rpe_translation_m"]["rmse"])]),
            "hand_eye_mm": _median([h.get("used_translation_mm", h["translation_mm"]) for h in he]),
            "hand_eye_deg": _median([h.get("used_rotation_deg", h["rotation_deg"]) for h in he]),
            "estimated_mm": _median([h["translation_mm"] for h in est]),
            "estimated_deg": _median([h["rotation_deg"] for h in est]),
            "applied": sum(1 for h in est if h.get("applied")),
            "scale_err_pct": _median([100 * abs(d.get("used", 0.0) - d["true"]) for d in ds]),
            "time_s": _median([r["time_s"] for r in rows])}


def _agg_cells(a: dict[str, Any]) -> str:
    est = "-" if a["estimated_mm"] is None else \
        f"{_f(a['estimated_mm'])} / {_f(a['estimated_deg'], '{:.3f}')} ({a['applied']} applied)"
    return (f"{a['ok']}/{a['n']} | {_f(a['mean_mm'])} | {_f(a['p95_mm'])} | "
            f"{_f(None if a['coverage'] is None else 100 * a['coverage'], '{:.1f} %')} | {_f(a['ate_mm'])} | "
            f"{_f(a['rpe_mm'])} | {_f(a['hand_eye_mm'])} / {_f(a['hand_eye_deg'], '{:.3f}')} | {est} | "
            f"{_f(a['scale_err_pct'], '{:.3f}')} | {_f(a['time_s'], '{:.1f}')}")


_AGG_HEAD = ("scenes ok | mean [mm] | p95 [mm] | coverage 2 mm | ATE [mm] | RPE [mm/frame] | hand-eye err used "
             "[mm / deg] | hand-eye estimated [mm / deg] | scale err used [%] | time [s]")


def targets(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Issue 10's targets on this matrix (informational: the pose sources are being rewritten)."""
    runs = [r for r in rows if r["source"] != "baseline"]
    by = {(r["scene"], r["source"]): r for r in runs}
    sweeps = sorted({r["scene"] for r in runs if r["scene_info"]["sweep"]})
    out = []
    odo = [by[(s, "odometry")] for s in sweeps if (s, "odometry") in by]
    if odo:
        done = sum(r["ok"] for r in odo)
        out.append({"what": "odometry completes on >= 95 % of the sweeps", "value": f"{done}/{len(odo)}",
                    "ok": done >= 0.95 * len(odo)})
        base = {r["scene"]: r for r in rows if r["source"] == "baseline"}
        legacy_ok = [s for s in sweeps if base.get(s, {}).get("completes") and not base[s].get("odometry_failures")]
        if base:
            missed = [s for s in legacy_ok if not by.get((s, "odometry"), {}).get("ok")]
            out.append({"what": "odometry completes on every sweep where the legacy chain completes (no failed pair)",
                        "value": f"{len(legacy_ok) - len(missed)}/{len(legacy_ok)}" + (f", misses {', '.join(missed)}"
                                                                                      if missed else ""),
                        "ok": not missed})
        good = sum(1 for r in odo if r.get("ok") and r.get("accuracy") and r["accuracy"]["mean_mm"] <= 1.5
                   and r["accuracy"]["coverage"] >= 0.9)
        out.append({"what": "odometry mean <= 1.5 mm and coverage >= 90 % on >= 90 % of the sweeps",
                    "value": f"{good}/{len(odo)}", "ok": good >= 0.9 * len(odo)})
    for src in ("hybrid", "auto"):
        pairs = [(by[(s, "robot")], by[(s, src)]) for s, so in by if so == src and (s, "robot") in by]
        both = [(a, b) for a, b in pairs if a.get("accuracy") and b.get("accuracy")]
        if not pairs:
            continue
        worse = [b["scene"] for a, b in both if b["accuracy"]["mean_mm"] > a["accuracy"]["mean_mm"] + 0.05]
        failed = [b["scene"] for a, b in pairs if not b.get("ok")]
        out.append({"what": f"{src}: never worse than robot poses by > 0.05 mm mean (and never failing)",
                    "value": f"{len(worse)} worse, {len(failed)} failed of {len(pairs)}", "ok": not worse and not failed})
        sysl = [(a, b) for a, b in both if b["scene_info"]["systematic"]]
        better = sum(1 for a, b in sysl if b["accuracy"]["mean_mm"] <= 0.6 * a["accuracy"]["mean_mm"])
        out.append({"what": f"{src}: mean <= 0.6x robot on >= 90 % of the scenes with a systematic error",
                    "value": f"{better}/{len(sysl)}", "ok": bool(sysl) and better >= 0.9 * len(sysl)})
    return out


def _by_family(rows: list[dict[str, Any]], sources: Sequence[str]) -> list[str]:
    runs = [r for r in rows if r["source"] != "baseline"]
    families = next((list(r["scene_info"]["families"]) for r in runs if r["scene_info"]["families"]), [])
    lines: list[str] = []
    for fam in families:
        lines += ["", f"#### By {fam.replace('_', ' ')}", "", f"| {fam} | poses | {_AGG_HEAD} |",
                  "|---|---|" + "---|" * 11]
        values = sorted({r["scene_info"]["families"].get(fam, "n/a") for r in runs})
        for v in values:
            for src in sources:
                group = [r for r in runs if r["source"] == src and r["scene_info"]["families"].get(fam, "n/a") == v]
                if group:
                    lines.append(f"| {v} | {src} | {_agg_cells(aggregate(group))} |")
    return lines


def _busy_s(rows: list[dict[str, Any]]) -> float:
    """Wall time of every child process behind the rows (runs, evaluations, baselines), seconds."""
    return sum(r.get("time_s", 0.0) + (r.get("evaluate") or {}).get("time_s", 0.0) for r in rows)


def markdown(result: dict[str, Any]) -> str:
    rows, sources = result["rows"], result["sources"]
    runs = [r for r in rows if r["source"] != "baseline"]
    scenes = result["scenes"]
    n_sweeps = sum(1 for s in scenes if s["sweep"])
    lines = [SECTION_BEGIN, "", "## Robustness matrix (`cadless bench --robustness`)", "",
             f"{'QUICK RUN (tiny images, not a benchmark). ' if result['quick'] else ''}{result['date']}, "
             f"{result['machine']}; {len(scenes)} randomized scenes ({n_sweeps} continuous sweeps), pose sources "
             f"{', '.join(sources)}; runs, evaluations and baselines took {_busy_s(rows) / 60:.0f} min in all "
             f"(this invocation {result['wall_s'] / 60:.0f} min; scenes and runs already done are reused). The "
             "machine was shared with other work: times are indicative only.", "",
             "Scenes: `cadless simulate --randomize SEED` with the seeds and pinned families of `bench/robustness.py` "
             "(every family value appears; docs/simulator.md lists the ranges), full resolution. Each run is "
             "`cadless run SCAN --poses SOURCE` then `cadless evaluate OUT --truth SCAN/truth --no-execution`. "
             "Medians are over the scenes that succeeded; success = `cadless run` exit code 0. mean / p95: workpiece "
             "points to the true surface; coverage: share of the visible true surface within 2 mm; ATE / RPE: "
             "`OUT/poses.json` against the true camera poses (base frame, no alignment; n/a when the run writes no "
             "poses.json); hand-eye err used: the hand-eye the run fused with (the estimate when the calibration was "
             "applied, else the reported one) against the true one; hand-eye estimated: `metrics.json` "
             "`poses.calibration.cam2flange_estimated` against the true one, applied or not; scale err used: "
             "|depth-scale bias used - true|.", "",
             "### Per pose source", "", f"| poses | {_AGG_HEAD} |", "|---|" + "---|" * 11]
    for src in sources:
        group = [r for r in runs if r["source"] == src]
        if group:
            lines.append(f"| {src} | {_agg_cells(aggregate(group))} |")
    lines += ["", "### Issue 10's targets on this matrix (informational)", ""]
    for t in result["targets"]:
        lines.append(f"- {'pass' if t['ok'] else '**FAIL**'}: {t['what']} ({t['value']})")
    lines += ["", "### By family (rows: family value x pose source)"]
    lines += _by_family(rows, sources)
    base = [r for r in rows if r["source"] == "baseline"]
    if base:
        lines += ["", "### The legacy pairwise odometry chain on the sweeps (baseline, no fusion)", "",
                  "| scene | frames | step [mm] | completes | failed pairs | ATE [mm] | RPE [mm/frame] | cadless odometry ATE [mm] |",
                  "|---|---|---|---|---|---|---|---|"]
        by = {(r["scene"], r["source"]): r for r in runs}
        for b in base:
            i = b["scene_info"]
            t = b.get("trajectory") or {}
            odo = by.get((b["scene"], "odometry"), {})
            ot = odo.get("trajectory") if odo.get("ok") else None
            lines.append(f"| {b['scene']} | {i['frames']} | {_f(i['step_mm'], '{:.0f}')} | "
                         f"{'yes' if b['completes'] else 'no: ' + (b.get('error') or '')[:60]} | "
                         f"{b.get('odometry_failures', 'n/a')} | {_f(t.get('ate_m') and t['ate_m']['rmse'] * 1e3, '{:.1f}')} | "
                         f"{_f(t.get('rpe_translation_m') and t['rpe_translation_m']['rmse'] * 1e3)} | "
                         f"{_f(ot['ate_m']['rmse'] * 1e3, '{:.1f}') if isinstance(ot, dict) and 'ate_m' in ot else 'n/a'} |")
    lines += ["", "### Per scene (mean to the true surface [mm], or the error)", "",
              "| scene | frames | families | " + " | ".join(sources) + " |", "|---|---|---|" + "---|" * len(sources)]
    by = {(r["scene"], r["source"]): r for r in runs}
    for s in scenes:
        f = s["families"]
        desc = (f"{f['path']}, {f['capture']}, {f['sensor']}, {f['texture']}, {f['part']}, errors {f['errors']}, "
                f"mount {f['mount']}") if f else "not simulated"
        cells = []
        for src in sources:
            r = by.get((s["scene"], src))
            if r is None:
                cells.append("-")
            elif r.get("ok") and r.get("accuracy"):
                cells.append(f"{r['accuracy']['mean_mm']:.2f}")
            else:
                cells.append("FAIL: " + (r.get("error") or "no accuracy").replace("|", "/")[:90])
        lines.append(f"| {s['scene']} | {s['frames']} | {desc} | " + " | ".join(cells) + " |")
    lines += ["", SECTION_END]
    return "\n".join(lines) + "\n"


def write_section(doc: Path, section: str) -> None:
    """Replace (or append) the robustness section of ``doc``, keeping everything else."""
    text = doc.read_text() if doc.is_file() else ""
    if SECTION_BEGIN in text and SECTION_END in text:
        head, rest = text.split(SECTION_BEGIN, 1)
        tail = rest.split(SECTION_END, 1)[1]
        text = head + section.rstrip("\n") + tail
    else:
        text = text.rstrip("\n") + ("\n\n" if text else "") + section
    tmp = doc.with_name(f".{doc.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, doc)


# ------------------------------------------------------------------------------ command line


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--out", default=str(DEFAULT_OUT), help="work folder (scans, runs, results, robustness.json)")
    ap.add_argument("--doc", default=None, help="Markdown file whose robustness section is replaced "
                                                "(default: docs/benchmarks.md; quick: OUT/benchmarks.md)")
    ap.add_argument("--quick", action="store_true", help="3 tiny scenes (quarter-size images, few frames)")
    ap.add_argument("--sources", nargs="+", metavar="POSES",
                    help="pose sources to run (default: robot hybrid odometry, plus auto when cadless run lists it)")
    ap.add_argument("--jobs", type=int, default=1, help="scenes run in parallel (default 1)")
    ap.add_argument("--ray", metavar="auto|local|ADDRESS", default=None,
                    help="run the scenes as tasks on a Ray cluster (local: one started here with --jobs CPUs; "
                         "default: local processes)")
    ap.add_argument("--force", action="store_true", help="redo scenes and runs already done")
    ap.add_argument("--no-baseline", action="store_true", help="skip the legacy odometry chain on the sweeps")
    ap.add_argument("--only", nargs="*", default=[], metavar="SCENE", help="run only these scenes (keys)")


def options_from_args(args: argparse.Namespace) -> Options:
    out = Path(args.out)
    doc = Path(args.doc) if args.doc else (out / "benchmarks.md" if args.quick else DOC)
    return Options(out=out, doc=doc, quick=args.quick, sources=tuple(args.sources) if args.sources else None,
                   jobs=max(1, args.jobs), force=args.force, baseline=not args.no_baseline, only=tuple(args.only),
                   ray=getattr(args, "ray", None))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cadless bench --robustness", description=__doc__.split("\n\n")[0])
    add_arguments(ap)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    run_matrix(options_from_args(args))
    return 0


if __name__ == "__main__":
    sys.exit(main())
