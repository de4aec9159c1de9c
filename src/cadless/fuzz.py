"""Mutation fuzzer of the command line: broken scan folders, jobs and run folders.

Each case copies a small good simulated scan (or a finished run folder), applies one to
three random mutations (:data:`MUTATIONS`: ``scan.json`` fields, poses, intrinsics, the
hand-eye, image files, paths, job files, run-folder files), runs ``cadless run`` (or
``cadless plan``) on it in a child process capped at ``--memory-gb`` of address space and
``--timeout-s`` seconds, and sorts the outcome into one class (:data:`CLASSES`):

``clean error``
    Exit 1 or 2 with one ``cadless: error:`` line on stderr (warnings aside), nothing
    written, no temporary folder left.
``success``
    Exit 0; the program's contact waypoints lie on the reconstructed surface and on the
    true one (the simulator's ``truth/workpiece.stl``, which the mutations do not touch:
    it is the physical part the corrupted data claim to describe).
``success, off the reconstructed surface`` / ``success, off the true surface``
    Exit 0 with a program whose contact waypoints are farther than
    :data:`OFF_SURFACE_M` from ``workpiece.ply`` / from the true part (along tool z): an
    unsafe program from bad input.
``internal error``, ``traceback``, ``hang``, ``killed``, ``messy stderr``, ``leftovers``, ``unsafe program``
    Failures: exit 3, a Python traceback, the time limit, a signal (the memory cap), more
    than one error line or stray output, temporary or half-written folders left behind, a
    written program that breaks the run's own limits when checked again independently
    (the URScript lint; approach and retract clearance; free-motion speeds).

Run it as ``python -m cadless.fuzz --cases 1000 --report docs/fuzzing.md`` (``make bench``
does); ``tests/test_fuzz_cli.py`` runs a few hundred cases in the suite. Every case is
reproducible from the seed and its index.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import resource
import shutil
import struct
import subprocess
import sys
import time
import zlib
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cadless.geometry import rotvec_to_matrix
from cadless.spatial import KDTree

CLASSES = ("clean error", "success", "success, off the reconstructed surface", "success, off the true surface",
           "internal error", "traceback", "hang", "killed", "messy stderr", "leftovers", "unsafe program")
FAILURES = CLASSES[4:]
#: A contact waypoint farther than this from the surface (reconstructed or true) is off it.
OFF_SURFACE_M = 0.003
#: Arguments of every fuzzed run (quarter-resolution scans: 3 mm voxels).
RUN_ARGS = ("--voxel-mm", "3")


@dataclass
class Case:
    """One fuzz case: the folder it runs on, the command, and what was done to it."""

    index: int
    root: Path
    kind: str = "run"          # "run" (a scan folder) or "plan" (a run folder)
    job: str | None = None
    args: list[str] = field(default_factory=list)
    mutations: list[str] = field(default_factory=list)

    @property
    def scan(self) -> Path:
        return self.root / "scan"

    @property
    def out(self) -> Path:
        return self.root / "run"


# ------------------------------------------------------------------------------ mutations


def _doc(case: Case) -> dict[str, Any]:
    return json.loads((case.scan / "scan.json").read_text())


def _save(case: Case, doc: Any) -> None:
    (case.scan / "scan.json").write_text(json.dumps(doc, allow_nan=True))


def _edit(fn: Callable[[dict[str, Any], random.Random], Any]) -> Callable[[Case, random.Random], None]:
    """A mutation of ``scan.json``: ``fn(doc, rng)`` edits the parsed document in place."""
    def apply(case: Case, rng: random.Random) -> None:
        doc = _doc(case)
        fn(doc, rng)
        _save(case, doc)
    apply.__name__ = fn.__name__
    return apply


WEIRD = [None, True, "x", "", [], {}, [1, 2], -1, 0, 1e308, -1e308, float("nan"), float("inf"), 2**64, "NaN",
         [[1, 0], [0, 1]], "../../etc/passwd", "a\x00b"]


def _leaves(doc: Any, path: tuple = ()) -> list[tuple]:
    out = [path]
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _leaves(v, path + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _leaves(v, path + (i,))
    return out


def _get(doc: Any, path: tuple) -> Any:
    for k in path:
        doc = doc[k]
    return doc


@_edit
def replace_value(doc, rng):
    path = rng.choice(_leaves(doc)[1:])
    _get(doc, path[:-1])[path[-1]] = rng.choice(WEIRD)


@_edit
def delete_key(doc, rng):
    paths = [p for p in _leaves(doc)[1:] if isinstance(_get(doc, p[:-1]), dict)]
    path = rng.choice(paths)
    del _get(doc, path[:-1])[path[-1]]


@_edit
def scale_number(doc, rng):
    paths = [p for p in _leaves(doc)[1:] if isinstance(_get(doc, p), (int, float)) and not isinstance(_get(doc, p), bool)]
    path = rng.choice(paths)
    _get(doc, path[:-1])[path[-1]] = _get(doc, path) * rng.choice([-1, 0, 1e-3, 0.1, 0.5, 2, 10, 1e3, 1e9])


@_edit
def intrinsics(doc, rng):
    cam = doc["camera"]
    key = rng.choice(["fx", "fy", "cx", "cy", "depth_scale", "both_f"])
    f = rng.choice([0.1, 0.5, 0.9, 0.99, 1.01, 1.1, 2.0, 10.0])
    if key == "both_f":
        cam["fx"] *= f
        cam["fy"] *= f
    else:
        cam[key] *= f


@_edit
def resolution(doc, rng):
    cam = doc["camera"]
    cam[rng.choice(["width", "height"])] = rng.choice([1, 2, 179, 181, 100000, 30000])


def _poses(doc) -> list:
    return [f.get("flange2base") for f in doc["frames"]]


@_edit
def same_pose(doc, rng):
    for f in doc["frames"]:
        f["flange2base"] = doc["frames"][0]["flange2base"]


@_edit
def poses_shifted(doc, rng):
    p = _poses(doc)
    k = rng.choice([1, -1, 2])
    for f, q in zip(doc["frames"], p[k:] + p[:k]):
        f["flange2base"] = q


@_edit
def pose_duplicated(doc, rng):
    i = rng.randrange(1, len(doc["frames"]))
    doc["frames"][i]["flange2base"] = doc["frames"][i - 1]["flange2base"]


@_edit
def poses_swapped(doc, rng):
    i, j = rng.sample(range(len(doc["frames"])), 2)
    a, b = doc["frames"][i], doc["frames"][j]
    a["flange2base"], b["flange2base"] = b["flange2base"], a["flange2base"]


@_edit
def pose_moved(doc, rng):
    f = rng.choice(doc["frames"])
    m = np.array(f["flange2base"], dtype=float)
    m[rng.randrange(3), 3] += rng.choice([-1, 1]) * rng.choice([0.002, 0.005, 0.01, 0.03, 0.1])
    f["flange2base"] = m.tolist()


@_edit
def pose_rotated(doc, rng):
    f = rng.choice(doc["frames"])
    m = np.array(f["flange2base"], dtype=float)
    axis = np.array([rng.gauss(0, 1) for _ in range(3)])
    angle = np.radians(rng.choice([0.5, 1, 3, 10, 45]))
    m[:3, :3] = rotvec_to_matrix(axis / np.linalg.norm(axis) * angle) @ m[:3, :3]
    f["flange2base"] = m.tolist()


@_edit
def poses_in_millimetres(doc, rng):
    for f in doc["frames"]:
        for r in range(3):
            f["flange2base"][r][3] *= 1000


@_edit
def pose_not_rigid(doc, rng):
    f = rng.choice(doc["frames"])
    f["flange2base"][0][0] *= rng.choice([0.9, 1.5, -1])


@_edit
def poses_dropped(doc, rng):
    for f in doc["frames"][rng.randrange(0, 2):]:
        f.pop("flange2base", None)


@_edit
def joints_instead(doc, rng):
    f = rng.choice(doc["frames"])
    f.pop("flange2base", None)
    f["joints_rad"] = [rng.uniform(-6.5, 6.5) for _ in range(rng.choice([5, 6, 6, 7]))]


@_edit
def hand_eye(doc, rng):
    op = rng.choice(["delete", "identity", "mm", "rotate", "translate"])
    if op == "delete":
        doc.pop("cam2flange", None)
    elif op == "identity":
        doc["cam2flange"] = np.eye(4).tolist()
    elif op == "mm":
        for r in range(3):
            doc["cam2flange"][r][3] *= 1000
    else:
        m = np.array(doc["cam2flange"], dtype=float)
        if op == "translate":
            m[rng.randrange(3), 3] += rng.choice([0.005, 0.02, 0.1])
        else:
            m[:3, :3] = m[:3, :3] @ np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
        doc["cam2flange"] = m.tolist()


@_edit
def frames_edit(doc, rng):
    op = rng.choice(["one", "many", "reverse", "empty", "not_list", "same_image"])
    fr = doc["frames"]
    if op == "one":
        doc["frames"] = fr[:1]
    elif op == "many":
        doc["frames"] = fr * rng.choice([3, 20, 200])
    elif op == "reverse":
        doc["frames"] = fr[::-1]
    elif op == "empty":
        doc["frames"] = []
    elif op == "not_list":
        doc["frames"] = {"0": fr[0]}
    else:
        for f in fr:
            f["color"], f["depth"] = fr[0]["color"], fr[0]["depth"]


@_edit
def path_edit(doc, rng):
    f = rng.choice(doc["frames"])
    key = rng.choice(["color", "depth"])
    f[key] = rng.choice(["/etc/hostname", "../scan.json", "color/../../x.png", "depth/nope.png", "color",
                         f[key] + "\x00", "scan.json", "depth/" + "a" * 300 + ".png", 7, None,
                         f["depth" if key == "color" else "color"]])


@_edit
def format_edit(doc, rng):
    op = rng.choice(["version", "format", "robot"])
    if op == "version":
        doc["version"] = rng.choice([0, 2, "1", None])
    elif op == "format":
        doc["format"] = rng.choice(["cadless-trajectory", "", 1])
    else:
        doc["robot"] = rng.choice([{"model": "UR10e"}, {"model": 5}, None, "UR5e", {}])


def json_syntax(case: Case, rng: random.Random) -> None:
    p = case.scan / "scan.json"
    text = p.read_text()
    op = rng.choice(["truncate", "garbage", "deep", "empty", "bom", "huge_int"])
    if op == "truncate":
        p.write_text(text[: rng.randrange(len(text))])
    elif op == "garbage":
        p.write_bytes(bytes(rng.randrange(256) for _ in range(200)))
    elif op == "deep":
        p.write_text("[" * 50000 + "]" * 50000)
    elif op == "empty":
        p.write_text("")
    elif op == "bom":
        p.write_bytes(b"\xef\xbb\xbf" + text.encode())
    else:
        p.write_text(text.replace('"version": 1', '"version": 1' + "0" * 5000, 1))


def _image(case: Case, rng: random.Random) -> Path:
    """A random image file of the scan (regular files only: an earlier mutation may have
    made one a FIFO, which the harness itself must not open)."""
    sub = rng.choice(["color", "depth"])
    files = sorted(p for p in (case.scan / sub).iterdir() if p.is_file() and not p.is_symlink())
    return rng.choice(files)


def image_bytes(case: Case, rng: random.Random) -> None:
    p = _image(case, rng)
    b = bytearray(p.read_bytes())
    op = rng.choice(["truncate", "flip", "header", "empty", "zeros"])
    if op == "truncate":
        b = b[: rng.randrange(len(b))]
    elif op == "flip":
        for _ in range(rng.randrange(1, 20)):
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
    elif op == "header":
        b[rng.randrange(16, 26)] = rng.randrange(256)
    elif op == "empty":
        b = bytearray()
    else:
        b = bytearray(len(b))
    p.write_bytes(bytes(b))


def image_kind(case: Case, rng: random.Random) -> None:
    """Wrong-typed images: swapped colour/depth, 8-bit depth, grey colour, huge header, FIFO, folder."""
    import cv2  # start-up: OpenCV on first use

    p = _image(case, rng)
    op = rng.choice(["swap", "8bit", "grey", "huge", "fifo", "dir", "symlink_loop", "jpeg"])
    if op == "swap":
        other = case.scan / ("depth" if p.parent.name == "color" else "color") / p.name
        tmp = p.read_bytes()
        p.write_bytes(other.read_bytes())
        other.write_bytes(tmp)
    elif op in ("8bit", "grey", "jpeg"):
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        img = (img // 256).astype(np.uint8) if img.dtype == np.uint16 else img[..., 0]
        p.unlink()
        cv2.imwrite(str(p) if op != "jpeg" else str(p) + ".jpg", img)
        if op == "jpeg":
            os.replace(str(p) + ".jpg", p)
    elif op == "huge":
        ihdr = struct.pack(">IIBBBBB", 30000, 30000, 16, 0, 0, 0, 0)
        p.write_bytes(b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + ihdr
                      + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr)) + b"\x00" * 100)
    elif op == "fifo":
        p.unlink()
        os.mkfifo(p)
    elif op == "dir":
        p.unlink()
        p.mkdir()
    else:
        p.unlink()
        os.symlink(p.name, p)


def depth_values(case: Case, rng: random.Random) -> None:
    """Depth content: all zero, scaled (units), noise, a constant, saturated."""
    import cv2  # start-up: OpenCV on first use

    files = sorted(p for p in (case.scan / "depth").iterdir() if p.is_file() and not p.is_symlink())
    op = rng.choice(["zero", "scale", "noise", "constant", "saturate", "one_frame_zero"])
    targets = files[:1] if op == "one_frame_zero" else files
    r = np.random.default_rng(rng.randrange(2**31))
    for p in targets:
        d = cv2.imread(str(p), cv2.IMREAD_UNCHANGED).astype(np.float64)
        if op in ("zero", "one_frame_zero"):
            d[:] = 0
        elif op == "scale":
            d *= rng.choice([0.1, 0.5, 1.02, 2, 10])
        elif op == "noise":
            d += r.normal(0, rng.choice([10, 100, 1000]), d.shape) * (d > 0)
        elif op == "constant":
            d[:] = 5000
        else:
            d[:] = 65535
        cv2.imwrite(str(p), np.clip(d, 0, 65535).astype(np.uint16))


JOBS = [
    "area: {mode: center, size_mm: [30, 20]}", "area: {mode: face, face: front}", "area: {mode: edges}",
    "area: {mode: face, face: back}", "area: {mode: color, rgb: [0, 0, 255]}", "process: {force_n: 45}",
    "process: {travel_speed_mm_s: 100000}", "path: {approach_mm: 0.001}", "path: {stepover_mm: 0.001}",
    "tool: {tcp_mm: [0, 0, 0.1]}", "limits: {max_deviation_mm: 100}",
    "limits: {workspace_mm: {min_mm: [-1e9, -1e9, -1e9], max_mm: [1e9, 1e9, 1e9]}}",
    "cell: {working_area: {min_mm: [-200, -700, -20], max_mm: [200, -250, 250]}}",
    "cell: {working_area: {min_mm: [2000, 2000, 0], max_mm: [2100, 2100, 100]}}",
    "a: &a [x, x, x, x, x, x, x, x]\nb: [*a, *a, *a, *a, *a, *a, *a, *a]", "a: " + "[" * 3000 + "]" * 3000,
    "area: {mode: center, size_mm: [1900, 1900]}\npath: {stepover_mm: 0.5, point_spacing_mm: 0.2}",
    "areas: []", "area: [1, 2]", "- a\n- b", ":\n  :", "\x00\x01", "area: {mode: box, min_mm: [0, 0, 0], max_mm: [1, 1, 1]}",
    "path: {pattern: spot, stepover_mm: 2}", "process: {speed_mm_s: 1e-300}", "tool: {payload_kg: 1e9}",
    "area: {mode: edges, radius_mm: 1000}", "path: {max_waypoints: 100000000}", "1: 2", "limits: {min_clearance_mm: 0.1}",
]


def job_file(case: Case, rng: random.Random) -> None:
    job = case.root / "job.yaml"
    if rng.random() < 0.08:
        os.mkfifo(job)
    else:
        job.write_text(rng.choice(JOBS) + "\n")
    case.job = str(job)


def run_folder(case: Case, rng: random.Random) -> None:
    """``cadless plan`` on a damaged run folder."""
    case.kind = "plan"
    op = rng.choice(["metrics", "config", "workpiece", "delete", "table", "none"])
    if op == "metrics":
        (case.out / "metrics.json").write_text(rng.choice(['{"format": ', "[]", "null", '{"table_plane": 5}',
                                                           "[" * 20000]))
    elif op == "config":
        (case.out / "config.yaml").write_text(rng.choice(["job: 5", "poses: nope", "{", "fusion: {voxel_size_m: -1}",
                                                          "a: &a [1]\nb: *a"]))
    elif op == "workpiece":
        p = case.out / "workpiece.ply"
        p.write_bytes(p.read_bytes()[: rng.randrange(400)])
    elif op == "delete":
        (case.out / rng.choice(["workpiece.ply", "config.yaml", "metrics.json"])).unlink()
    elif op == "table":
        m = json.loads((case.out / "metrics.json").read_text())
        m["table_plane"] = {"normal": [0, 0, 1], "offset_m": rng.choice([-0.1, -0.045, 0.0]), "inliers": 1}
        (case.out / "metrics.json").write_text(json.dumps(m))


#: Mutation name -> function (case, rng). ``run_folder`` turns the case into ``cadless plan``.
MUTATIONS: dict[str, Callable[[Case, random.Random], None]] = {f.__name__: f for f in [
    replace_value, delete_key, scale_number, intrinsics, resolution, same_pose, poses_shifted, pose_duplicated,
    poses_swapped, pose_moved, pose_rotated, poses_in_millimetres, pose_not_rigid, poses_dropped, joints_instead,
    hand_eye, frames_edit, path_edit, format_edit, json_syntax, image_bytes, image_kind, depth_values, job_file,
]}
SCAN_MUTATIONS = list(MUTATIONS)


# ------------------------------------------------------------------------------ running


def _limits(memory_bytes: int) -> Callable[[], None]:
    def apply() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (memory_bytes, memory_bytes))
        os.setsid()  # its own process group: a timeout kills the whole group
    return apply


@dataclass
class Outcome:
    """What one case gave."""

    index: int
    mutations: list[str]
    kind: str
    cls: str
    code: int | None
    seconds: float
    detail: str = ""
    #: Largest distance (m) of a contact waypoint from workpiece.ply and from the true part.
    off_recon_m: float | None = None
    off_true_m: float | None = None


def run_case(case: Case, memory_gb: float, timeout_s: float) -> Outcome:
    """Run the command of ``case`` in a capped child process and classify the outcome."""
    argv = ([sys.executable, "-m", "cadless.cli", "run", str(case.scan), "--out", str(case.out), *RUN_ARGS]
            if case.kind == "run" else [sys.executable, "-m", "cadless.cli", "plan", str(case.out), "--overwrite"])
    if case.job:
        argv += ["--job", case.job]
    argv += case.args
    t0 = time.perf_counter()
    before = _listing(case.out) if case.kind == "plan" else None
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                            preexec_fn=_limits(int(memory_gb * 2**30)), cwd=case.root)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, 9)
        proc.communicate()
        return Outcome(case.index, case.mutations, case.kind, "hang", None, time.perf_counter() - t0)
    seconds = time.perf_counter() - t0
    cls, detail = classify(case, proc.returncode, err.decode(errors="replace"), before)
    off = _success_distances(case) if cls.startswith("success") else None
    return Outcome(case.index, case.mutations, case.kind, cls, proc.returncode, seconds, detail,
                   *(off or (None, None)))


def _listing(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()} if folder.is_dir() else {}


#: stderr lines that are not cadless's own: its warnings and log lines, and the C libraries'
#: notes (Open3D's coloured warnings, its PLY reader's "RPly:" lines, libpng's "libpng error:"
#: from OpenCV's decoder) around a clean error; they cannot be silenced from Python.
_KNOWN_PREFIXES = ("cadless:", "warning:", "WARNING", "INFO", "[Open3D", "\x1b[1;33m[Open3D", "RPly:",
                   "libpng error:", "libpng warning:")


def _known_line(line: str) -> bool:
    return line.startswith(_KNOWN_PREFIXES)


def classify(case: Case, code: int, stderr: str, before: dict[str, bytes] | None) -> tuple[str, str]:
    """The class of an outcome (see the module docstring) and a short detail."""
    # Open3D's PLY reader quotes the token it choked on, newlines included: one note.
    stderr = re.sub(r"RPly: [^'\n]*'[^']*'", "RPly: (note)", stderr)
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    last = lines[-1][:300] if lines else ""
    if code < 0:
        return "killed", f"signal {-code}"
    if "Traceback (most recent call last)" in stderr:
        return "traceback", last
    if code == 3:
        return "internal error", last
    leftovers = [p.name for p in case.root.iterdir() if p.name.startswith(".run.")]
    if leftovers:
        return "leftovers", ", ".join(leftovers)
    errors = [ln for ln in lines if ln.startswith("cadless:")]
    stray = [ln for ln in lines if not _known_line(ln)]
    if code != 0:
        if "out of memory" in stderr:
            return "killed", last
        if len(errors) != 1 or stray or code not in (1, 2):
            return "messy stderr", last
        if case.kind == "run" and case.out.exists() and not (case.out / "workpiece.ply").is_file():
            return "leftovers", "half-written output folder"
        if case.kind == "plan" and before is not None and _listing(case.out) != before:
            return "leftovers", "a failed plan changed the run folder"
        return "clean error", last
    if stray:
        return "messy stderr", stray[0][:200]
    return _success_class(case)


def _success_class(case: Case) -> tuple[str, str]:
    unsafe = program_violations(case.out)
    if unsafe:
        return "unsafe program", unsafe
    off = _success_distances(case)
    if off is None:
        return "success", "no program (planning skipped)"
    recon, worst = off
    detail = f"max {1e3 * recon:.1f} mm off workpiece.ply, {1e3 * worst:.1f} mm off the true part"
    if recon > OFF_SURFACE_M:
        return "success, off the reconstructed surface", detail
    if not worst <= OFF_SURFACE_M:
        return "success, off the true surface", detail
    return "success", detail


def program_violations(out: Path) -> str:
    """What a written program breaks, checked again from the files alone ("" if nothing).

    The limits are those of the run's ``config.yaml``; the program is linted against them,
    and every segment's approach and retract poses must lie at least the minimum
    clearance off their contact waypoint, reached at no more than the free-motion limit.
    """
    from cadless.config import load_run_config  # start-up: imports every stage's options
    from cadless.robot.urscript_lint import lint_program  # start-up: this fuzz case only

    if not (out / "program.script").is_file():
        return ""
    limits = load_run_config(out / "config.yaml").job.plan_job().limits
    issues = lint_program((out / "program.script").read_text(), limits)
    if issues:
        return f"lint: {issues[0]}"
    segs: dict[int, list[dict[str, Any]]] = {}
    for w in json.loads((out / "trajectory.json").read_text())["waypoints"]:
        segs.setdefault(w["segment"], []).append(w)
    for k, ws in segs.items():
        contact = [w for w in ws if w["kind"] == "contact"]
        for end, ref in ((ws[0], contact[0]), (ws[-1], contact[-1])):
            gap = float(np.linalg.norm(np.subtract(end["position_m"], ref["position_m"])))
            if end["kind"] == "contact" or gap < limits.min_clearance_m * (1 - 1e-6):
                return f"segment {k}: approach/retract {1e3 * gap:.2f} mm from the surface"
            if not 0 < end["speed_m_s"] <= limits.max_travel_speed_m_s * (1 + 1e-9):
                return f"segment {k}: free motion at {end['speed_m_s']} m/s"
    return ""


def _success_distances(case: Case) -> tuple[float, float] | None:
    """(largest distance to workpiece.ply, to the true part along tool z) of the contacts, metres."""
    traj = case.out / "trajectory.json"
    if not traj.is_file():
        return None
    from cadless.o3d_adapter import read_mesh, read_points  # start-up: Open3D on first use
    from cadless.toolpath.accuracy import trajectory_errors  # start-up: this fuzz case only

    wps = [w for w in json.loads(traj.read_text())["waypoints"] if w["force_n"] > 0]
    p = np.array([w["position_m"] for w in wps])
    z = np.array([rotvec_to_matrix(w["rotvec_rad"])[:, 2] for w in wps])
    wp = read_points(case.out / "workpiece.ply").points_m
    recon = float(KDTree(wp).query(p)[0].max())
    truth = case.scan / "truth" / "workpiece.stl"
    mesh = read_mesh(truth)
    d, _ = trajectory_errors(p, z, mesh.vertices_m, mesh.triangles)
    return recon, float(np.max(d))


# ------------------------------------------------------------------------------ the campaign


def make_base(work: Path, seed: int = 3) -> tuple[Path, Path]:
    """A small good scan and its finished run folder (built once, reused by every case)."""
    from cadless.cli import main  # the fuzzer drives the CLI, per case
    from cadless.scan.simulate import SimConfig, simulate  # start-up: the renderer, for bench scans

    scan, run = work / "base-scan", work / "base-run"
    if not (scan / "scan.json").is_file():
        simulate(scan, SimConfig(workpiece="box", views=5, image_scale=0.25, preset="d415", seed=seed),
                 progress=False)
    # the run folder is remade every time: one of an older version may not read any more
    if main(["run", str(scan), "--out", str(run), "--overwrite", *RUN_ARGS]) != 0:
        raise RuntimeError("fuzz: the base scan does not run")
    return scan, run


def prepare(index: int, seed: int, work: Path, base_scan: Path, base_run: Path) -> Case:
    """Case ``index``: a fresh copy of the base folders with its mutations applied."""
    rng = random.Random(seed * 1_000_003 + index)
    root = work / f"case-{index:05d}"
    shutil.rmtree(root, ignore_errors=True)
    root.mkdir(parents=True)
    case = Case(index, root)
    shutil.copytree(base_scan, case.scan)
    if rng.random() < 0.1:
        shutil.copytree(base_run, case.out)
        run_folder(case, rng)
        case.mutations.append("run_folder")
        if rng.random() < 0.5:
            job_file(case, rng)
            case.mutations.append("job_file")
        return case
    for name in rng.sample(SCAN_MUTATIONS, rng.choice([1, 1, 2, 3])):
        try:
            MUTATIONS[name](case, rng)
            case.mutations.append(name)
        except Exception:  # noqa: BLE001 - the folder no longer has what it edits (an earlier mutation broke it)
            case.mutations.append(name + "(n/a)")
    return case


def campaign(cases: int, seed: int, work: Path, workers: int = 2, memory_gb: float = 4.0,
             timeout_s: float = 60.0, on_case: Callable[[int, Outcome], None] | None = None) -> list[Outcome]:
    """Run ``cases`` fuzz cases; returns their outcomes (case folders removed unless failed).

    ``on_case(i, outcome)`` is called as each case ends (the command line prints a line).
    """
    work.mkdir(parents=True, exist_ok=True)
    base_scan, base_run = make_base(work)

    def one(i: int) -> Outcome:
        case = prepare(i, seed, work, base_scan, base_run)
        res = run_case(case, memory_gb, timeout_s)
        if res.cls not in FAILURES and not res.cls.startswith("success, off"):
            shutil.rmtree(case.root, ignore_errors=True)
        if on_case is not None:
            on_case(i, res)
        return res

    with ThreadPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(one, range(cases)))


def summary(outcomes: list[Outcome]) -> dict[str, Any]:
    counts = Counter(o.cls for o in outcomes)
    per_mutation: dict[str, Counter] = {}
    for o in outcomes:
        for m in o.mutations:
            per_mutation.setdefault(m.replace("(n/a)", ""), Counter())[o.cls] += 1
    return {"cases": len(outcomes), "classes": {c: counts.get(c, 0) for c in CLASSES},
            "per_mutation": {m: dict(c) for m, c in sorted(per_mutation.items())},
            "seconds": {"total": round(sum(o.seconds for o in outcomes), 1),
                        "max": round(max((o.seconds for o in outcomes), default=0.0), 1)},
            "notable": [o.__dict__ for o in outcomes if o.cls in FAILURES or o.cls.startswith("success, off")]}


def report_markdown(s: dict[str, Any], command: str) -> str:
    """The generated section of docs/fuzzing.md."""
    lines = [f"Measured with `{command}` ({s['cases']} cases, {s['seconds']['total']:.0f} s of child processes, "
             f"the longest {s['seconds']['max']:.1f} s):", "", "| class | cases |", "|---|---|"]
    lines += [f"| {c} | {n} |" for c, n in s["classes"].items()]
    lines += ["", "Per mutation (a case may carry several):", "", "| mutation | " + " | ".join(CLASSES[:4]) + " | failures |",
              "|---|" + "---|" * 5]
    for m, c in s["per_mutation"].items():
        fails = sum(c.get(k, 0) for k in FAILURES)
        lines.append(f"| {m} | " + " | ".join(str(c.get(k, 0)) for k in CLASSES[:4]) + f" | {fails} |")
    if s["notable"]:
        lines += ["", "Cases outside \"clean error\" and \"success\":", ""]
        lines += [f"- case {o['index']} ({'+'.join(o['mutations'])}, `{o['kind']}`): {o['cls']} — {o['detail']}"
                  for o in s["notable"][:40]]
    return "\n".join(lines) + "\n"


BEGIN, END = "<!-- fuzz:begin -->", "<!-- fuzz:end -->"


def write_report(path: Path, s: dict[str, Any], command: str) -> None:
    """Replace the generated block of ``path`` (between :data:`BEGIN` and :data:`END`)."""
    text = path.read_text() if path.is_file() else f"# Fuzzing\n\n{BEGIN}\n{END}\n"
    head, rest = text.split(BEGIN, 1)
    tail = rest.split(END, 1)[1]
    path.write_text(f"{head}{BEGIN}\n{report_markdown(s, command)}{END}{tail}")


def _print_case(i: int, res: Outcome) -> None:
    """The command line's progress: one line on stderr per finished case."""
    sys.stderr.write(f"{i:5d} {res.cls:40s} {res.seconds:5.1f}s {'+'.join(res.mutations)}\n")
    sys.stderr.flush()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cadless.fuzz", description=__doc__.split("\n")[0])
    ap.add_argument("--cases", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--work", default="bench/out/fuzz", help="work folder (failed cases are kept here)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--memory-gb", type=float, default=4.0)
    ap.add_argument("--timeout-s", type=float, default=60.0)
    ap.add_argument("--report", help="write the counts into this markdown file (docs/fuzzing.md)")
    ap.add_argument("--json", help="write the summary as JSON here")
    args = ap.parse_args(argv)
    outcomes = campaign(args.cases, args.seed, Path(args.work), args.workers, args.memory_gb, args.timeout_s,
                        _print_case)
    s = summary(outcomes)
    sys.stdout.write(json.dumps(s["classes"], indent=1) + "\n")
    command = f"python -m cadless.fuzz --cases {args.cases} --seed {args.seed} --memory-gb {args.memory_gb:g} " \
              f"--timeout-s {args.timeout_s:g}"
    if args.json:
        Path(args.json).write_text(json.dumps(s, indent=1, default=str))
    if args.report:
        write_report(Path(args.report), s, command)
    return 1 if any(s["classes"][c] for c in FAILURES) else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
