"""``cadless bench``: the papers' Table 1 side by side, plus the straightforward baseline.

On the same simulated scans (box on the table, UR5e + D415 at 1280x720): robot-5,
robot-8, odometry-100, hybrid-8 and hybrid-100 (``d415`` preset), the robot and hybrid
modes on the ``harsh`` preset (hand-eye recovery), and the foundation's robot-pose cases.
Each case is the whole ``cadless run`` process (interpreter start to exit) timed as a
child process (wall time, peak RSS from ``wait4``), then evaluated against the true
surface. The straightforward pipeline the papers used (``bench/baseline_o3d019.py``:
legacy Open3D odometry per pair or robot poses, one plain TSDF over the whole view, in its
own ``.venv-o3d019``) runs on the same scans in the same session, so the speed-ups are
ratios measured on this machine. Results go to ``OUT/bench.json`` and ``docs/benchmarks.md``.

``--quick`` runs a small version (quarter-size images, no baseline) in seconds, for the
test suite; its figures are not benchmarks.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cadless.errors import InputError
from cadless.geometry import invert_transform, rotation_angle_rad

log = logging.getLogger(__name__)

ROOT = Path(__file__).resolve().parents[2]

#: The papers' Table 1 (metal box): acquisition s, elaboration s, min/mean/max mm.
PAPERS = {
    "robot-5": (10.12, 5.70, (0.0002, 2.44, 10.38)),
    "robot-8": (14.15, 10.02, (0.0001, 2.58, 9.14)),
    "odometry-100": (13.25, 864.0, (0.0009, 3.16, 10.49)),
}


@dataclass(frozen=True)
class BenchScan:
    """A simulated scan of the benchmark (``sim`` is a :class:`cadless.scan.simulate.SimConfig`)."""

    key: str
    sim: Any


@dataclass(frozen=True)
class BenchCase:
    """One ``cadless run`` (or baseline) on one scan."""

    name: str
    scan: str
    poses: str = "robot"
    table: str = "table1"          # table1 | harsh | foundation
    baseline: str | None = None    # None | "robot" | "odometry"
    config: dict[str, Any] = field(default_factory=dict)   # RunConfig overrides (sections)


def _scans(quick: bool) -> list[BenchScan]:
    from cadless.scan.simulate import ContinuousConfig, SimConfig  # start-up: the renderer, for bench scans

    s = 0.25 if quick else 1.0
    cont = ContinuousConfig(n_frames=100, speed_m_s=0.15)
    sims = {
        "box-5-1280-d415": SimConfig(views=5, image_scale=s),
        "box-8-1280-d415": SimConfig(views=8, image_scale=s),
        "box-100c-1280-d415": SimConfig(mode="continuous", continuous=cont, image_scale=s),
        "box-8-1280-harsh": SimConfig(views=8, preset="harsh", image_scale=s),
        "box-100c-1280-harsh": SimConfig(mode="continuous", continuous=cont, preset="harsh", image_scale=s),
        "box-8-1280-ideal": SimConfig(views=8, preset="ideal", image_scale=s),
        "curved-8-1280-d415": SimConfig(workpiece="curved", views=8, image_scale=s),
        "plane_top-8-1280-d415": SimConfig(workpiece="plane_top", views=8, image_scale=s),
    }
    return [BenchScan(("quick-" if quick else "") + k, v) for k, v in sims.items()]


def _cases(quick: bool) -> list[BenchCase]:
    q = "quick-" if quick else ""
    small = {"odometry": {"stride_px": 1}, "hybrid": {"stride_px": 1}} if quick else {}
    table1 = [
        BenchCase("robot-5", q + "box-5-1280-d415", baseline="robot"),
        BenchCase("robot-8", q + "box-8-1280-d415", baseline="robot"),
        BenchCase("odometry-100", q + "box-100c-1280-d415", "odometry", baseline="odometry", config=small),
        BenchCase("hybrid-8", q + "box-8-1280-d415", "hybrid", config=small),
        BenchCase("hybrid-100", q + "box-100c-1280-d415", "hybrid", config=small),
    ]
    harsh = [
        BenchCase("robot-8 harsh", q + "box-8-1280-harsh", table="harsh", baseline="robot"),
        BenchCase("hybrid-8 harsh", q + "box-8-1280-harsh", "hybrid", table="harsh", config=small),
        BenchCase("robot-100 harsh", q + "box-100c-1280-harsh", table="harsh"),
        BenchCase("hybrid-100 harsh", q + "box-100c-1280-harsh", "hybrid", table="harsh", config=small),
    ]
    foundation = [
        BenchCase("box-8-1280-ideal", q + "box-8-1280-ideal", table="foundation", baseline="robot"),
        BenchCase("curved-8-1280-d415", q + "curved-8-1280-d415", table="foundation", baseline="robot"),
        BenchCase("plane_top-8-1280-d415", q + "plane_top-8-1280-d415", table="foundation", baseline="robot"),
    ]
    if quick:
        return [dataclasses.replace(table1[1], baseline=None), table1[2],
                dataclasses.replace(harsh[0], baseline=None), harsh[1]]
    return table1 + harsh + foundation


# ------------------------------------------------------------------------------ running


def timed(cmd: list[str], env: dict[str, str] | None = None) -> tuple[float, float]:
    """Wall seconds and peak RSS (MB) of one child process (its own rusage, via ``wait4``).

    Raises
    ------
    RuntimeError
        With the child's last stderr line when it exits non-zero.
    """
    with tempfile.TemporaryFile("w+") as err:
        t = time.perf_counter()
        p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, text=True, env=env)
        _, status, ru = os.wait4(p.pid, 0)
        wall = time.perf_counter() - t
        p.returncode = os.waitstatus_to_exitcode(status)
        if p.returncode:
            err.seek(0)
            tail = err.read().strip().splitlines()[-3:]
            raise RuntimeError(f"{' '.join(cmd)} failed ({p.returncode}): {' | '.join(tail)}")
    return wall, ru.ru_maxrss / 1024


def ensure_scan(scan: BenchScan, out: Path) -> Path:
    """Simulate ``scan`` into ``out/scan-KEY`` unless an identical one is already there."""
    from cadless.scan.simulate import simulate  # start-up: the renderer, for bench scans

    path = out / f"scan-{scan.key}"
    meta = path / "scan.json"
    if meta.is_file():
        try:
            cfg = json.loads(meta.read_text()).get("simulator", {}).get("config")
            if cfg == json.loads(json.dumps(scan.sim.to_json())):
                return path
        except (OSError, ValueError):
            pass
    log.info("simulating %s", scan.key)
    simulate(path, scan.sim, progress=False)
    return path


def _cadless_cmd() -> list[str]:
    exe = Path(sys.executable).with_name("cadless")
    return [str(exe)] if exe.exists() else [sys.executable, "-c", "import sys; from cadless.cli import main; sys.exit(main())"]


#: Runs ``cadless run ARGS`` twice in one process: the second run finds Python, numpy and
#: Open3D imported, so its ``to_extraction`` is load + fusion + extraction themselves.
_WARM_RUN = "import sys; from cadless.cli import main; a = sys.argv[1:]; main(a); sys.exit(main(a))"


def warm_to_extraction_s(run_args: list[str], run_dir: Path) -> float:
    """Load + poses + working volume + fusion + extraction of a run with the imports done.

    The cold process of :func:`run_case` overlaps frame decoding with the imports, so its
    stage timings overlap and cannot be summed; this runs the same command twice in one
    child process and reads the second run's ``timings_s.to_extraction`` (wall time from
    the start of the stages to the extracted workpiece).
    """
    timed([sys.executable, "-c", _WARM_RUN, *run_args])
    return float(json.loads((run_dir / "metrics.json").read_text())["timings_s"]["to_extraction"])


def _spread(row: dict[str, Any]) -> str:
    """Median process time, with the range of the timed runs when there were several."""
    runs = row.get("process_all_s") or []
    med = f"{row['process_s']:.2f}"
    return med if len(runs) < 2 else f"{med} ({min(runs):.2f}-{max(runs):.2f})"


def _s(seconds: float | None) -> str:
    return "-" if seconds is None else f"{seconds:.2f}"


def _config_file(case: BenchCase, out: Path) -> Path | None:
    if not case.config:
        return None
    from cadless.config import RunConfig, run_config_from_dict  # start-up: imports every stage's options
    import yaml  # start-up: every CLI start imports this module (the bench parser)

    doc = yaml.safe_load(RunConfig(poses=case.poses).to_yaml())
    for section, values in case.config.items():
        doc[section] = {**doc[section], **values}
    cfg = run_config_from_dict(doc, f"bench case {case.name}")
    path = out / f"config-{_slug(case.name)}.yaml"
    path.write_text(cfg.to_yaml())
    return path


def _slug(name: str) -> str:
    return name.replace(" ", "-")


def _accuracy(run_dir: Path, scan_dir: Path) -> dict[str, Any]:
    from cadless.evaluate.distance import evaluate_output  # start-up: CAD readers, Open3D registration

    return evaluate_output(run_dir, truth_dir=scan_dir / "truth")


def _pose_error(a2b: Any, b2b: Any) -> tuple[float, float]:
    import numpy as np  # start-up: every CLI start imports this module (the bench parser)

    d = invert_transform(a2b) @ b2b
    return float(np.linalg.norm(d[:3, 3])), math.degrees(rotation_angle_rad(np.eye(3), d[:3, :3]))


def run_case(case: BenchCase, scan_dir: Path, out: Path, repeats: int, warm: bool = False) -> dict[str, Any]:
    """Run one case ``repeats`` times as a child process; median wall time, evaluated.

    With ``warm``, also load + fusion + extraction with the imports done
    (:func:`warm_to_extraction_s`).
    """
    run_dir = out / f"run-{_slug(case.name)}"
    cfg_file = _config_file(case, out)
    run_args = ["run", str(scan_dir), "--out", str(run_dir), "--poses", case.poses, "--overwrite"]
    if cfg_file is not None:
        run_args += ["--config", str(cfg_file)]
    cmd = _cadless_cmd() + run_args
    warm_s = warm_to_extraction_s(run_args, run_dir) if warm else None
    walls, peaks, stages = [], [], []
    for _ in range(repeats):
        wall, peak = timed(cmd)
        m = json.loads((run_dir / "metrics.json").read_text())
        walls.append(wall)
        peaks.append(peak)
        stages.append(m)
    med = statistics.median(walls)
    m = stages[min(range(len(walls)), key=lambda i: abs(walls[i] - med))]
    acc = _accuracy(run_dir, scan_dir)
    t = m["timings_s"]
    row: dict[str, Any] = {
        "case": case.name, "table": case.table, "scan": scan_dir.name, "poses": case.poses,
        "frames": m["frames"], "frames_used": m.get("poses", {}).get("frames_used", m["frames"]),
        "acquisition_s": m["acquisition_time_s"], "process_s": med, "process_all_s": walls,
        "load_fusion_extraction_s": warm_s,
        "to_extraction_cold_s": t.get("to_extraction"),
        "timings_s": t, "peak_mb": max(peaks), "accuracy": acc, "poses_info": m.get("poses", {}),
    }
    truth = json.loads((scan_dir / "truth" / "truth.json").read_text())
    cal = m.get("poses", {}).get("calibration")
    if cal:
        import numpy as np  # start-up: every CLI start imports this module (the bench parser)

        true = np.array(truth["cam2flange_true"])
        row["hand_eye"] = {
            "injected_m_deg": _pose_error(true, np.array(truth["cam2flange_reported"])),
            "estimated_error_m_deg": _pose_error(true, np.array(cal["cam2flange_estimated"])),
            "depth_scale_bias": cal.get("depth_scale_bias"),
            "true_depth_scale_bias": truth.get("errors", {}).get("depth_scale_bias"),
            "status": cal.get("status"),
        }
    return row


def run_baseline(case: BenchCase, scan_dir: Path, out: Path, python: Path) -> dict[str, Any]:
    """The straightforward Open3D-tutorial pipeline on the same scan (whole process timed)."""
    bdir = out / f"baseline-{_slug(case.name)}"
    cmd = [str(python), str(ROOT / "bench" / "baseline_o3d019.py"), str(scan_dir), "--out", str(bdir)]
    if case.baseline == "odometry":
        cmd.append("--odometry")
    wall, peak = timed(cmd)
    bj = json.loads((bdir / "baseline.json").read_text())
    (bdir / "metrics.json").write_text(json.dumps({"format": "cadless-metrics", "version": 1}))
    return {"process_s": wall, "peak_mb": peak, "timings_s": bj.get("timings_s"),
            "odometry_failures": bj.get("odometry_failures"), "accuracy": _accuracy(bdir, scan_dir),
            "mode": case.baseline}


@dataclass(frozen=True)
class BenchOptions:
    """Settings of :func:`run_bench`."""

    out: Path = ROOT / "bench" / "out"
    doc: Path | None = ROOT / "docs" / "benchmarks.md"
    quick: bool = False
    repeats: int = 3
    baseline: bool = True
    baseline_python: Path = ROOT / ".venv-o3d019" / "bin" / "python"
    only: tuple[str, ...] = ()


def _to_stdout(line: str) -> None:
    sys.stdout.write(line + "\n")
    sys.stdout.flush()


def run_bench(opts: BenchOptions = BenchOptions(), say: Callable[[str], None] = _to_stdout) -> dict[str, Any]:
    """Run every case (and the baselines), write ``OUT/bench.json`` and the Markdown doc.

    Returns
    -------
    dict
        ``{"rows": [...], "targets": [...], ...}`` as written to ``bench.json``.
    """
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    scans = {s.key: s for s in _scans(opts.quick)}
    cases = [c for c in _cases(opts.quick) if not opts.only or c.name in opts.only]
    baseline_ok = opts.baseline and Path(opts.baseline_python).exists()
    if opts.baseline and not baseline_ok:
        log.warning("baseline skipped: %s not found (run bash bench/setup_baseline_env.sh)", opts.baseline_python)
    rows = []
    for case in cases:
        scan_dir = ensure_scan(scans[case.scan], out)
        many = len(json.loads((scan_dir / "scan.json").read_text())["frames"]) > 20
        reps = 1 if (opts.quick or many) else opts.repeats
        # The foundation's load + fusion + extraction figure: robot-pose stop-and-go cases.
        row = run_case(case, scan_dir, out, reps, warm=case.poses == "robot" and not many)
        if baseline_ok and case.baseline:
            row["baseline"] = run_baseline(case, scan_dir, out, Path(opts.baseline_python))
            row["speedup"] = row["baseline"]["process_s"] / row["process_s"]
        rows.append(row)
        say(summary_line(row))  # one line per case as it finishes: the command's live output
    result = {"format": "cadless-bench", "version": 1, "quick": opts.quick, "date": time.strftime("%Y-%m-%d %H:%M"),
              "machine": machine(), "rows": rows}
    result["targets"] = check_targets(rows)
    for t in result["targets"]:
        say(f"target {'PASS' if t['ok'] else ('FAIL' if t['ok'] is False else 'n/a ')}: {t['what']}: {t['value']}")
    (out / "bench.json").write_text(json.dumps(result, indent=1, default=float))
    if opts.doc is not None:
        doc = Path(opts.doc)
        doc.write_text(keep_robustness_section(doc.read_text() if doc.is_file() else "", markdown(result, opts)))
    return result


#: Markers of the robustness matrix's section of docs/benchmarks.md (``cadless bench
#: --robustness``, bench/robustness.py), which a ``cadless bench`` run keeps as it was.
ROBUSTNESS_BEGIN = "<!-- robustness matrix: begin (written by `cadless bench --robustness`; replaced on each run) -->"
ROBUSTNESS_END = "<!-- robustness matrix: end -->"


def keep_robustness_section(old: str, new: str) -> str:
    """``new`` with the robustness section of ``old`` (if any) appended."""
    if ROBUSTNESS_BEGIN not in old or ROBUSTNESS_END not in old or ROBUSTNESS_BEGIN in new:
        return new
    section = ROBUSTNESS_BEGIN + old.split(ROBUSTNESS_BEGIN, 1)[1].split(ROBUSTNESS_END, 1)[0] + ROBUSTNESS_END
    return new.rstrip("\n") + "\n\n" + section + "\n"


def run_robustness(args: argparse.Namespace) -> int:
    """``cadless bench --robustness``: the randomized matrix of ``bench/robustness.py``, run as a script
    (the benchmark harnesses live in ``bench/``, outside the package)."""
    script = ROOT / "bench" / "robustness.py"
    if not script.is_file():
        raise InputError(f"{script}: not found; cadless bench --robustness runs from a source checkout")
    argv = [sys.executable, str(script), "--out", args.out or str(ROOT / "bench" / "out" / "robustness")]
    if args.doc:
        argv += ["--doc", args.doc]
    if args.quick:
        argv.append("--quick")
    if args.no_baseline:
        argv.append("--no-baseline")
    if args.force:
        argv.append("--force")
    argv += ["--jobs", str(args.jobs)]
    if args.sources:
        argv += ["--sources", *args.sources]
    if args.only:
        argv += ["--only", *args.only]
    return subprocess.call(argv)


def machine() -> str:
    try:
        model = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        model = platform.machine()
    return (f"{os.cpu_count()} cores ({model}), {platform.system()} {platform.release()}, "
            f"Python {platform.python_version()}")


def summary_line(r: dict[str, Any]) -> str:
    a = r["accuracy"]
    s = (f"{r['case']:18s} {r['frames']:3d} frames, process {r['process_s']:.2f} s, peak {r['peak_mb']:.0f} MB, "
         f"mean {a['to_cad']['mean'] * 1e3:.3f} mm, coverage {100 * a['from_cad']['coverage_within_2mm']:.1f} %")
    if "hand_eye" in r:
        e = r["hand_eye"]["estimated_error_m_deg"]
        s += f", hand-eye error {e[0] * 1e3:.2f} mm / {e[1]:.3f} deg"
    if "baseline" in r:
        s += f" | baseline {r['baseline']['process_s']:.1f} s -> {r['speedup']:.1f}x"
    return s


def check_targets(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The issue's and the foundation's must-reach figures, checked on the rows present."""
    by = {r["case"]: r for r in rows}
    t: list[dict[str, Any]] = []

    def add(what: str, ok: bool | None, value: str) -> None:
        t.append({"what": what, "ok": ok, "value": value})

    if "robot-8" in by:
        r = by["robot-8"]
        add("robot-8: whole process <= 1.5 s", r["process_s"] <= 1.5, f"{r['process_s']:.2f} s")
        lfe = r["load_fusion_extraction_s"]
        add("robot-8: load+fusion+extraction <= 1.0 s", None if lfe is None else lfe <= 1.0, _s(lfe) + " s")
        add("robot-8: peak memory < 1.5 GB", r["peak_mb"] < 1500, f"{r['peak_mb']:.0f} MB")
        if "speedup" in r:
            add("robot-8: >= 2x the tutorial baseline", r["speedup"] >= 2, f"{r['speedup']:.1f}x")
    if "odometry-100" in by:
        r = by["odometry-100"]
        a = r["accuracy"]
        add("odometry-100: whole run <= 10 s", r["process_s"] <= 10, f"{r['process_s']:.2f} s")
        add("odometry-100: mean distance to CAD <= 1.5 mm", a["to_cad"]["mean"] <= 0.0015,
            f"{a['to_cad']['mean'] * 1e3:.3f} mm")
        add("odometry-100: >= 90 % of the visible CAD within 2 mm", a["from_cad"]["coverage_within_2mm"] >= 0.9,
            f"{100 * a['from_cad']['coverage_within_2mm']:.1f} %")
        if "speedup" in r:
            add("odometry-100: >= 10x the straightforward pipeline", r["speedup"] >= 10, f"{r['speedup']:.1f}x")
    for n in ("8", "100"):
        rob, hyb = by.get(f"robot-{n} harsh"), by.get(f"hybrid-{n} harsh")
        if rob and hyb:
            mr, mh = rob["accuracy"]["to_cad"]["mean"], hyb["accuracy"]["to_cad"]["mean"]
            add(f"hybrid-{n} harsh: mean <= half of robot-{n} harsh", mh <= 0.5 * mr,
                f"{mh * 1e3:.3f} vs {mr * 1e3:.3f} mm ({mh / mr:.2f}x)")
        if hyb and "hand_eye" in hyb:
            e = hyb["hand_eye"]["estimated_error_m_deg"]
            add(f"hybrid-{n} harsh: hand-eye recovered within 0.5 mm / 0.1 deg", e[0] <= 0.0005 and e[1] <= 0.1,
                f"{e[0] * 1e3:.2f} mm / {e[1]:.3f} deg")
    return t


# ------------------------------------------------------------------------------ markdown


def _mm(v: float) -> str:
    return f"{v * 1e3:.3f}"


def markdown(result: dict[str, Any], opts: BenchOptions) -> str:
    """docs/benchmarks.md of a bench result: the tables, the targets and how the modes work."""
    rows = result["rows"]
    lines = _intro(result)
    for section in (_table1, _baseline_table, _harsh_table, _foundation_table, _stage_timings):
        lines += section(rows)
    lines += _targets(result["targets"])
    lines += _MODES
    return "\n".join(lines)


def _intro(result: dict[str, Any]) -> list[str]:
    """Title, machine, how each case is timed and measured; the Table 1 header."""
    lines = ["# Benchmarks", ""]
    if result["quick"]:
        lines += ["**Quick mode** (quarter-size images, one repeat): a smoke test of the harness, not a benchmark.", ""]
    lines += [
        f"Machine: {result['machine']}. Command: `make bench` (`.venv/bin/cadless bench`). Measured "
        f"{result['date']} UTC. The machine is shared with other work, so timings are noisy (easily "
        "+-30 %, more when other jobs run); compare ratios measured in the same run.", "",
        "Each case is the whole `cadless run` process (interpreter start to exit, including planning and the "
        "report), timed as a child process: median of 3 runs for stop-and-go scans, one run for the "
        "100-frame scans; peak memory is that process's max RSS. Accuracy: `cadless evaluate --truth` with "
        "no alignment (workpiece points to the true surface; coverage = share of the CAD surface the "
        "cameras could see that has a workpiece point within 2 mm).", "",
        "Scans: `cadless simulate` (UR5e + D415 at 1280x720, 1.3 mm voxels): stop-and-go views, or the "
        "continuous sweep along the papers' path (100 frames at 150 mm/s, 14 mm apart, robot poses "
        "recorded on every frame so all modes run on the same images).", "",
        "## Table 1: the papers' comparison, side by side (`d415` preset)", "",
        "| case | frames | acquisition [s] | elaboration [s] | peak [MB] | min / mean / max [mm] | CAD within 2 mm | papers: acq. / elab. [s], min / mean / max [mm] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    return lines


def _table1(rows: list[dict[str, Any]]) -> list[str]:
    """The rows of the papers' Table 1."""
    lines: list[str] = []
    for r in rows:
        if r["table"] != "table1":
            continue
        a = r["accuracy"]["to_cad"]
        p = PAPERS.get(r["case"])
        ps = f"{p[0]:.2f} / {p[1]:.2f}, {p[2][0]:.4f} / {p[2][1]:.2f} / {p[2][2]:.2f}" if p else "-"
        lines.append(f"| {r['case']} | {r['frames']} | {r['acquisition_s']:.2f} | {r['process_s']:.2f} | "
                     f"{r['peak_mb']:.0f} | {_mm(a['min'])} / {_mm(a['mean'])} / {_mm(a['max'])} | "
                     f"{100 * r['accuracy']['from_cad']['coverage_within_2mm']:.1f} % | {ps} |")
    return lines


def _baseline_table(rows: list[dict[str, Any]]) -> list[str]:
    """cadless beside the straightforward pipeline."""
    lines: list[str] = []
    base = [r for r in rows if "baseline" in r and r["table"] == "table1"]
    if base:
        lines += ["", "## The straightforward pipeline (baseline), same scans, same run", "",
                  "| case | cadless [s] | baseline [s] | speed-up | baseline peak [MB] | baseline mean [mm] | baseline CAD within 2 mm |",
                  "|---|---|---|---|---|---|---|"]
        for r in base:
            b = r["baseline"]
            lines.append(f"| {r['case']} (baseline: {'legacy odometry per pair' if b['mode'] == 'odometry' else 'robot poses'}) | "
                         f"{r['process_s']:.2f} | {b['process_s']:.2f} | **{r['speedup']:.1f}x** | {b['peak_mb']:.0f} | "
                         f"{_mm(b['accuracy']['to_cad']['mean'])} | "
                         f"{100 * b['accuracy']['from_cad']['coverage_within_2mm']:.1f} % |")
    return lines


def _harsh_table(rows: list[dict[str, Any]]) -> list[str]:
    """Hybrid poses and the calibration health check."""
    lines: list[str] = []
    harsh = [r for r in rows if r["table"] == "harsh"]
    if harsh:
        lines += ["", "## Hybrid poses and the calibration health check (`harsh` preset)", "",
                  "`harsh`: hand-eye error 0.8 mm / 0.15 deg and a 0.3 % depth scale bias. Hand-eye error = "
                  "estimated (or reported, for robot) cam2flange vs the true one.", "",
                  "| case | frames | elaboration [s] | mean / max [mm] | CAD within 2 mm | hand-eye error [mm / deg] | depth scale bias found (true) |",
                  "|---|---|---|---|---|---|---|"]
        for r in harsh:
            a = r["accuracy"]
            if "hand_eye" in r:
                h = r["hand_eye"]
                he = f"{h['estimated_error_m_deg'][0] * 1e3:.2f} / {h['estimated_error_m_deg'][1]:.3f} (injected " \
                     f"{h['injected_m_deg'][0] * 1e3:.2f} / {h['injected_m_deg'][1]:.3f})"
                bias = f"{100 * h['depth_scale_bias']:+.3f} % ({100 * (h['true_depth_scale_bias'] or 0):+.3f} %)" \
                    if h.get("depth_scale_bias") is not None else "-"
            else:
                he, bias = "as reported", "-"
            lines.append(f"| {r['case']} | {r['frames']} | {r['process_s']:.2f} | {_mm(a['to_cad']['mean'])} / "
                         f"{_mm(a['to_cad']['max'])} | {100 * a['from_cad']['coverage_within_2mm']:.1f} % | {he} | {bias} |")
    return lines


def _foundation_table(rows: list[dict[str, Any]]) -> list[str]:
    """The robot-pose cases, warm and cold."""
    lines: list[str] = []
    found = [r for r in rows if r["poses"] == "robot" and (r["table"] == "foundation" or "baseline" in r)]
    if found:
        lines += ["", "## Robot-pose cases (the foundation's)", "",
                  "| case | process [s] (range of runs) | load+fusion+extraction [s] | peak [MB] | mean [mm] | max [mm] | coverage 2 mm | baseline [s] | baseline mean [mm] | speed-up |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for r in found:
            a, b = r["accuracy"], r.get("baseline")
            scan = r["scan"].removeprefix("scan-")
            lines.append(f"| {r['case']}{'' if scan == r['case'] else f' ({scan})'} | {_spread(r)} | "
                         f"{_s(r['load_fusion_extraction_s'])} | {r['peak_mb']:.0f} | {_mm(a['to_cad']['mean'])} | "
                         f"{a['to_cad']['max'] * 1e3:.2f} | {100 * a['from_cad']['coverage_within_2mm']:.1f} % | "
                         + (f"{b['process_s']:.2f} | {_mm(b['accuracy']['to_cad']['mean'])} | {r['speedup']:.1f}x |"
                            if b else "- | - | - |"))
        lines += ["", "load+fusion+extraction: wall time from the start of the stages to the extracted workpiece "
                  "(load, poses, working volume, fusion, extraction), measured warm: the same `cadless run` "
                  "a second time in one process, with Python, numpy and Open3D already imported. In the cold "
                  "process of the first column the frames decode while Open3D is imported, so those stages "
                  "overlap the start-up and the stage timings below overlap each other."]
    return lines


def _stage_timings(rows: list[dict[str, Any]]) -> list[str]:
    """Stage timings of each cold run."""
    lines: list[str] = []
    lines += ["", "Stage timings of the cold `cadless run` (seconds, from metrics.json; `load` and the robot "
              "working volume run in the background from the process start):", "",
              "| case | start-up | load | poses | working volume | fusion | extraction | to workpiece | total in-process |",
              "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        t = r["timings_s"]
        lines.append(f"| {r['case']} | {t.get('startup', 0):.3f} | {t.get('load', 0):.3f} | {t.get('poses', 0):.3f} | "
                     f"{t.get('working_volume', 0):.3f} | {t.get('fusion', 0):.3f} | {t.get('extraction', 0):.3f} | "
                     f"{t.get('to_extraction', 0):.3f} | {t.get('total', 0):.3f} |")
    return lines


def _targets(targets: list[dict[str, Any]]) -> list[str]:
    """The targets, passed or failed."""
    lines: list[str] = []
    lines += ["", "## Targets", ""]
    for t in targets:
        mark = "pass" if t["ok"] else ("**FAIL**" if t["ok"] is False else "n/a")
        lines.append(f"- {mark}: {t['what']} ({t['value']})")
    return lines


#: The last section of docs/benchmarks.md.
_MODES = ["", "## How the modes work", "",
          "- **robot**: `cam2base = flange2base @ cam2flange` per frame.",
          "- **odometry** (`src/cadless/poses/odometry.py`): Open3D tensor multi-scale RGB-D odometry "
          "(hybrid photometric + geometric, the papers' Eq. 2) at half resolution; every frame is tracked "
          "against the current keyframe from a constant-velocity prediction (a new keyframe every 4 frames "
          "or when the overlap drops), so errors do not add up frame by frame; the frames between keyframes "
          "(whose errors do not chain) at half that resolution, re-tracked at keyframe resolution when they "
          "become keyframes or their texture correlation after alignment is below 0.8; anchored by frame 0's "
          "robot pose. Each pair is checked (overlap, residual, implausible motion vs the previous frame and the "
          "prediction); a pair that does not converge to the usual residual is retried longer from two "
          "starts. Loop closures with pose-graph optimisation are available (`odometry.loop_closure`) but "
          "off by default: on this sweep they cost ~2 s and changed the mean pose error by < 0.05 mm.",
          "- **hybrid** (`src/cadless/poses/hybrid.py`): robot poses as the prior; odometry between frame "
          "pairs whose views differ by 8-40 deg, started from the robot's relative pose; one shared "
          "hand-eye correction (and the depth scale) from `X A = B X` by robust least squares; "
          "`cam2base_i = flange2base_i @ cam2flange_estimated`, fused with the corrected depth scale. "
          "metrics.json `poses.calibration` is the health check.",
          "- **baseline** (`bench/baseline_o3d019.py`, see `bench/README.md`): Open3D 0.19 legacy "
          "pipeline as the tutorials write it; with `--odometry`, legacy `compute_rgbd_odometry` per "
          "consecutive pair (identity initial guess, default options), chained.", ""]


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``cadless bench`` (and ``bench/run_bench.py``)."""
    ap = argparse.ArgumentParser(prog="cadless bench", description=__doc__.split("\n\n")[0])
    add_arguments(ap)
    args = ap.parse_args(argv)
    if args.robustness:
        return run_robustness(args)
    run_bench(options_from_args(args))
    return 0


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--out", default=None, help="work folder (scans, runs, bench.json; default bench/out, "
                                                "with --robustness bench/out/robustness)")
    ap.add_argument("--doc", default=None, help="Markdown output (default: docs/benchmarks.md; quick: OUT/benchmarks.md)")
    ap.add_argument("--quick", action="store_true", help="small images, few cases, no baseline: a smoke test")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs of each stop-and-go case, the median is kept (default: 3)")
    ap.add_argument("--no-baseline", action="store_true", help="skip the Open3D 0.19 baseline")
    ap.add_argument("--only", nargs="*", default=[], metavar="CASE", help="run only these cases, by name (default: all)")
    ap.add_argument("--robustness", action="store_true",
                    help="the randomized robustness matrix instead (bench/robustness.py: scenes x pose sources, "
                         "per-family tables in docs/benchmarks.md); --only then names scenes")
    ap.add_argument("--jobs", type=int, default=1, help="--robustness: scenes run in parallel (default: 1)")
    ap.add_argument("--force", action="store_true", help="--robustness: redo scenes and runs already done")
    ap.add_argument("--sources", nargs="+", metavar="POSES",
                    help="--robustness: pose sources (default robot hybrid odometry, plus auto when listed)")


def options_from_args(args: argparse.Namespace) -> BenchOptions:
    out = Path(args.out or ROOT / "bench" / "out")
    doc = Path(args.doc) if args.doc else (out / "benchmarks.md" if args.quick else ROOT / "docs" / "benchmarks.md")
    return BenchOptions(out=out, doc=doc, quick=args.quick, repeats=max(1, args.repeats),
                        baseline=not args.no_baseline and not args.quick, only=tuple(args.only))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
