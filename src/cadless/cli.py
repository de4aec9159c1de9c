"""Command-line interface: argument parsing only; the work happens in the stages.

Commands (contracts section 4): ``demo``, ``simulate``, ``run``, ``evaluate``, ``plan``,
``bench``, ``import``, ``capture``, ``calibrate``. Every command prints a one-line error and
exits non-zero on bad input (2 bad input, 1 a stage failed, 3 a bug).

The choices of ``--poses``, ``--format``, ``--extract``, ``--align``, ``--cad-unit``,
``--sensor``, the textures, ``--mount``, ``--mode`` and ``--depth-encoding`` come from the
registries (:class:`_Choices`). A command's modules are imported when it runs (start-up:
``cadless run`` starts decoding frames before it imports Open3D).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import sys
import threading
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from cadless import __version__
from cadless.cli_choices import LazyChoices as _Choices
from cadless.cli_rescan import add_parsers as _rescan_parsers
from cadless.errors import CadlessError, InputError, StageError
from cadless.liberrors import clean_library_message, library_errors
from cadless.plausibility import CHECKS
from cadless.safeio import bound_message

log = logging.getLogger("cadless")

EXIT_INPUT = 2
EXIT_STAGE = 1
EXIT_INTERNAL = 3


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose > 1 else logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    _quiet_warnings(args.verbose)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_INPUT
    try:
        return int(args.func(args) or 0)
    except InputError as exc:
        return _fail(exc, EXIT_INPUT, args)
    except CadlessError as exc:
        return _fail(exc, EXIT_STAGE, args)
    except OSError as exc:
        return _fail(exc, EXIT_INPUT, args)
    except Terminated as exc:
        print(f"cadless: terminated by signal {exc.signum}; nothing was written", file=sys.stderr)
        return 128 + exc.signum
    except KeyboardInterrupt:
        print("cadless: interrupted", file=sys.stderr)
        return 130
    except MemoryError:
        # A guard should have refused the input before this; say so plainly, no traceback.
        print("cadless: error: out of memory (the input needs more memory than this machine has; "
              "nothing was written)", file=sys.stderr)
        return EXIT_STAGE
    except RecursionError:
        if args.debug:
            raise
        print("cadless: internal error: RecursionError (input nested too deeply; run with --debug "
              "for the traceback)", file=sys.stderr)
        return EXIT_INTERNAL
    except Exception as exc:  # noqa: BLE001 - last resort: one line, traceback with --debug
        if args.debug:
            raise
        print(f"cadless: internal error: {type(exc).__name__}: {_one_line(exc)} "
              "(run with --debug for the traceback)", file=sys.stderr)
        return EXIT_INTERNAL


def _fail(exc: BaseException, code: int, args: argparse.Namespace) -> int:
    if args.debug:
        raise exc
    print(f"cadless: error: {_one_line(exc)}", file=sys.stderr)
    return code


def _quiet_warnings(verbose: int) -> None:
    """Python warnings (numpy's RuntimeWarning on degenerate input) as one log line, shown with -v.

    A stage turns degenerate input into a named error; the numeric warnings on the way
    there are of no use to an operator, and their default form takes two lines.
    """
    import warnings

    warnings.formatwarning = lambda msg, cat, filename, lineno, line=None: (
        f"{cat.__name__}: {msg} ({Path(filename).name}:{lineno})")
    logging.captureWarnings(True)
    logging.getLogger("py.warnings").setLevel(logging.WARNING if verbose else logging.ERROR)


class Terminated(BaseException):
    """SIGTERM or SIGHUP arrived: unwind (temporary folders are removed on the way out)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _terminate(signum: int, _frame: Any) -> None:
    raise Terminated(signum)


def _one_line(exc: BaseException) -> str:
    """The error as one line of bounded length (a message never carries a whole document)."""
    try:
        text = clean_library_message(exc)  # no terminal colour codes or C++ signatures from a library
    except Exception:  # noqa: BLE001 - a message that cannot be rendered is still an error
        text = type(exc).__name__
    if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in text:
        text = f"{exc.filename}: {text}"
    return bound_message(text)


# The registries behind the choices (start-up: each is imported when its option is used).
def _pose_sources() -> Iterable[str]:
    from cadless.poses.source import POSE_SOURCES

    return POSE_SOURCES


def _formats() -> Iterable[str]:
    from cadless.scan.importers import READERS

    return READERS


def _extraction_modes() -> Iterable[str]:
    from cadless.segment.workpiece import EXTRACTION_MODES

    return EXTRACTION_MODES


def _alignments() -> Iterable[str]:
    from cadless.evaluate.distance import ALIGN_METHODS

    return ("auto", *ALIGN_METHODS)


def _cad_units() -> Iterable[str]:
    from cadless.evaluate.units import CAD_UNIT_CHOICES

    return CAD_UNIT_CHOICES


def _path_kinds() -> Iterable[str]:
    from cadless.scan.paths import PATH_KINDS

    return [k for k in PATH_KINDS if k != "plan"]  # a plan comes with --plan


def _sensors() -> Iterable[str]:
    from cadless.scan.sensor import SENSORS

    return SENSORS


def _textures() -> Iterable[str]:
    from cadless.scan.textures import TEXTURE_KINDS

    return TEXTURE_KINDS


def _mounts() -> Iterable[str]:
    from cadless.scan.randomize import MOUNTS

    return MOUNTS


def _capture_modes() -> Iterable[str]:
    from cadless.scan.capture import MODES

    return MODES


def _export_formats() -> Iterable[str]:
    from cadless.robot.exporters import EXPORT_FORMATS

    return EXPORT_FORMATS


def _depth_encodings() -> Iterable[str]:
    from cadless.scan.importers.frame_folder import DEPTH_ENCODINGS

    return DEPTH_ENCODINGS


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cadless", description=(
        "From an RGB-D scan on a robot to a force-controlled robot program, with no CAD model: scan (or "
        "simulate) a part, reconstruct it, pick the area to work, plan tool paths with speed and contact force, "
        "write URScript for a UR e-Series, and measure it all. Start with `cadless demo`; `cadless COMMAND -h` "
        "explains each command. Lengths on the command line are millimetres, speeds mm/s, angles degrees, "
        "forces newtons; files are SI (docs/formats.md)."))
    p.add_argument("--version", action="version", version=f"cadless {__version__}")
    p.add_argument("-v", "--verbose", action="count", default=0,
                   help="log more on stderr: -v progress and warnings, -vv debug (default: errors only)")
    p.add_argument("--debug", action="store_true", help="show the traceback of an error instead of one line")
    sub = p.add_subparsers(title="commands", metavar="COMMAND")
    for add in (_demo_parser, _simulate_parser, _run_parser, _evaluate_parser, _bench_parser, _plan_parser,
                _view_parsers, _device_parsers, _rescan_parsers):  # rescan, plan-scan, scan-until: issue 15
        add(sub)
    return p


def _demo_parser(sub: Any) -> None:
    d = sub.add_parser("demo", help="the whole job on the built-in simulated cell", description=(
        "Simulate the papers' 127 x 99 x 40 mm box on a table scanned by a UR5e with a RealSense D415 "
        "(stop-and-go views, realistic sensor and robot errors), reconstruct it from the robot poses, plan a "
        "zigzag over the centre of the top face at 10 N, write program.script, then evaluate: distance to the "
        "true surface, touch-stop heights and the force-controlled execution in MuJoCo. Writes DIR and "
        "DIR-scan and prints the headline figures and where report.html is."))
    d.add_argument("--out", default="demo-out", metavar="DIR",
                   help="run folder (default: demo-out; the scan goes to DIR-scan)")
    d.add_argument("--preset", default="d415", help="sensor/robot error preset: ideal, d415 or harsh (default: d415)")
    d.add_argument("--workpiece", default="box", help="built-in workpiece (box, plane_top, curved, ...; see "
                                                      "`cadless simulate -h`) or an STL/PLY file in metres "
                                                      "(default: box)")
    d.add_argument("--views", type=int, default=8, help="stop-and-go views (default: 8)")
    d.add_argument("--seed", type=int, default=0, help="seed of the simulated errors and of RANSAC (default: 0)")
    _overwrite_arg(d, "replace an existing DIR and DIR-scan")
    d.set_defaults(func=_cmd_demo)


def _simulate_parser(sub: Any) -> None:
    s = sub.add_parser("simulate", help="write a scan folder from the simulated cell", description=(
        "Render a scan folder (contracts section 1: scan.json, colour and depth PNGs) of a simulated UR5e + "
        "RGB-D camera cell, with the ground truth in OUT_SCAN/truth/ (the true surface and every simulated "
        "error) for `cadless evaluate --truth`. Scene, sensor, errors and scan path: docs/simulator.md."))
    s.add_argument("out", metavar="OUT_SCAN", help="scan folder to write")
    _simulate_args(s)
    s.set_defaults(func=_cmd_simulate)


def _run_parser(sub: Any) -> None:
    r = sub.add_parser("run", help="reconstruct a scan and plan the program: model, workpiece, trajectory, report",
                       description=(
        "Fuse the scan's frames into a coloured mesh (camera poses from the robot, odometry or both), find the "
        "workpiece on the table, select the job's areas, plan tool paths with speed and force, check them "
        "against the safety limits and the UR5e's reach, and write the run folder OUT: model.ply, "
        "workpiece.ply, trajectory.json, program.script, metrics.json, report.html, config.yaml, poses "
        "(docs/formats.md). OUT is written to a temporary folder and swapped in only when complete."))
    r.add_argument("scan", metavar="SCAN", help="a scan folder (from simulate, import or capture)")
    r.add_argument("--out", required=True, metavar="OUT", help="run folder to write (required)")
    r.add_argument("--job", metavar="JOB.yaml",
                   help="job file: areas, path, process, tool, limits (docs/jobs.md; default: the centre of the "
                        "top face, 60 x 40 mm, zigzag 5 mm stepover, 20 mm/s, 10 N)")
    r.add_argument("--poses", default=None, choices=_Choices(_pose_sources),
                   help="camera pose source (default: auto: hybrid where every frame has a robot pose and the "
                        "images pin the calibration down, else robot; odometry when only frame 0 has a pose)")
    r.add_argument("--config", metavar="CONFIG.yaml",
                   help="a run's config.yaml to reproduce it (docs/config.md; default: the built-in defaults); "
                        "the other options override it")
    r.add_argument("--add", action="append", default=[], metavar="SCAN2",
                   help="fuse this scan's frames too (repeatable; a rescan of the same part, same camera and "
                        "hand-eye: cadless rescan + simulate/capture --plan); the report shows coverage before "
                        "and after (default: none)")
    r.add_argument("--voxel-mm", type=float, help="TSDF voxel size in mm (default: derived from the scan's range, "
                                                   "noise and sample spacing; 1.3 for the D415 in the papers' cell)")
    r.add_argument("--seed", type=int, help="seed of RANSAC and the subsampling (default: 0, or the --config's)")
    r.add_argument("--extract", choices=_Choices(_extraction_modes),
                   help="auto (default): table mode when the views show a table, else scene mode; table: a "
                        "part on a table; scene: no table (shelf bin, room), keep the largest cluster in the "
                        "working area")
    _overwrite_arg(r, "replace an existing OUT (kept until the new one is complete)")
    _allow_arg(r)
    _live_args(r)
    r.set_defaults(func=_cmd_run)


def _evaluate_parser(sub: Any) -> None:
    e = sub.add_parser("evaluate", help="measure a run: distance to the true surface or CAD, touch-stop, force",
                       description=(
        "Fill metrics.json accuracy: distance of the workpiece to the true surface (--truth) or a CAD model "
        "(--cad), coverage and a histogram. With --truth also the camera poses' error (ATE/RPE), the touch-stop "
        "height error of every contact waypoint, and the program executed force-controlled in MuJoCo at 2, 5 "
        "and 10 N (15-80 s; a progress bar on a terminal), the run at the job's own setpoint as the whole program "
        "(home, travel) against the reconstructed scene: a collision, a peak force above limits.max_force_n or a "
        "force outside +-50 %% of the setpoint exits 1. Rewrites report.html (docs/evaluation.md)."))
    e.add_argument("out", metavar="OUT", help="a run folder")
    g = e.add_mutually_exclusive_group(required=True)
    g.add_argument("--truth", metavar="SCAN/truth", help="the simulator's truth folder (required: one of --truth, --cad)")
    g.add_argument("--cad", metavar="FILE", help="CAD mesh or point cloud, STL/PLY/OBJ in metres (required: one of "
                                                 "--truth, --cad)")
    e.add_argument("--cad2base", metavar="FILE",
                   help="4x4 matrix (text or JSON, metres) placing the CAD in the base frame (default: the CAD is "
                        "already in the base frame)")
    e.add_argument("--align", default="auto", choices=_Choices(_alignments),
                   help="alignment before measuring (default auto: none when the CAD is in the base frame or placed "
                        "by --cad2base, else global registration + ICP; an ICP/global alignment that is not "
                        "credible is an error)")
    e.add_argument("--cad-unit", default="auto", choices=_Choices(_cad_units),
                   help="length unit of the --cad file (default auto: from its size against the reconstruction)")
    e.add_argument("--no-execution", action="store_true",
                   help="skip the force-controlled execution in MuJoCo (touch-stop only)")
    e.add_argument("--warn-only", action="store_true",
                   help="report a failed verdict (peak force above limits.max_force_n, force outside +-50 %% of "
                        "the setpoint, a collision in the simulated execution) as a warning and exit 0 "
                        "(default: exit 1)")
    e.set_defaults(func=_cmd_evaluate)


def _bench_parser(sub: Any) -> None:
    bn = sub.add_parser("bench", help="benchmarks: the papers' Table 1 + the straightforward baseline",
                        description=(
        "Time and measure the papers' Table 1 cases (robot poses with 5 and 8 views, odometry with 100 images) "
        "beside the straightforward Open3D pipeline, and with --robustness many randomized scenes; results in "
        "docs/benchmarks.md. Slow: minutes, run on an idle machine."))
    from cadless.benchmark import add_arguments as _bench_arguments

    _bench_arguments(bn)
    bn.set_defaults(func=_cmd_bench)


def _simulate_args(s: argparse.ArgumentParser) -> None:
    s.add_argument("--scene", default="cell", choices=["cell", "room"],
                   help="cell: UR5e + camera over a part on a table (default); room: a Kinect-like camera "
                        "carried by hand through a furnished room (no robot; --frames, --seed, --speed-mm-s)")
    s.add_argument("--randomize", type=int, metavar="SEED",
                   help="draw every scene family from SEED (the family options below then pin their family, "
                        "the exact ones override the draw); see docs/simulator.md (default: off, the original "
                        "cell)")
    s.add_argument("--workpiece", default=None,
                   help="box | plane_top | curved | cylinder | cylinder_lying | sphere_cap | wedge | l_shape | "
                        "extruded_polygon | PATH.stl/ply (default: box)")
    s.add_argument("--mesh-unit", default="m", choices=["m", "mm", "cm", "in"],
                   help="length unit of a --workpiece mesh file (default m; CAD exports are usually mm)")
    s.add_argument("--preset", default=None, help="ideal | d415 | harsh (default: d415)")
    s.add_argument("--errors", choices=["none", "mild", "moderate", "harsh"],
                   help="hand-eye, depth-scale and robot errors (mild = the d415 preset's, harsh = harsh's; "
                        "default: the --preset's)")
    s.add_argument("--sensor", choices=_Choices(_sensors), help="depth camera (default: d415)")
    s.add_argument("--resolution", default=None,
                   help="WxH mode of the sensor (d415: 1280x720 (default) or 848x480; d435: 848x480 or "
                        "1280x720; kinect: 640x480)")
    s.add_argument("--depth-unit-mm", type=float, choices=[0.1, 1.0],
                   help="depth image unit, mm: 0.1 (default, close-range D415 set-up) or 1 (the SDK default)")
    s.add_argument("--texture", choices=_Choices(_textures),
                   help="table texture (default: wood)")
    s.add_argument("--part-texture", choices=_Choices(_textures),
                   help="workpiece texture (default: none, uniform metal grey)")
    s.add_argument("--texture-period-mm", type=float, help="period of a checker/stripes texture, mm (default: 30)")
    s.add_argument("--lighting", choices=["lens", "lens+room"], help="light by the lens only (default) or a room lamp too")
    s.add_argument("--path", choices=_Choices(_path_kinds),
                   help="scan path (default: half_rectangle, the papers')")
    s.add_argument("--plan", metavar="PLAN.json",
                   help="take the views of a scan plan (rescan-plan.json or plan-scan; docs/formats.md; default: "
                        "the --path)")
    s.add_argument("--calibration-views", action="store_true",
                   help="add views that make the hand-eye and depth scale observable (stop-and-go)")
    s.add_argument("--mount", choices=_Choices(_mounts),
                   help="camera mount on the flange: along its axis, tilted 30 deg, or looking sideways "
                        "(default: along)")
    s.add_argument("--standoff-mm", type=float,
                   help="camera to the nearest point of the part, mm (default: the sensor's minimum range + 70)")
    s.add_argument("--image-scale", type=float,
                   help="render at this fraction of the mode's size, for tests and previews (default: 1)")
    s.add_argument("--views", type=int, default=None, help="stop-and-go views (default: 8)")
    s.add_argument("--continuous", action="store_true", help="continuous capture instead of stop-and-go")
    s.add_argument("--frames", type=int,
                   help="continuous: number of frames n (default: 100; give two of n, step, speed, duration, fps)")
    s.add_argument("--step-mm", type=float, help="continuous: path length between frames Δl, mm (default: from the "
                                                 "other two)")
    s.add_argument("--speed-mm-s", type=float, help="robot speed V, mm/s (default: 150)")
    s.add_argument("--duration-s", type=float, help="continuous: scan time t, s (default: from the other two)")
    s.add_argument("--fps", type=float, help="continuous: camera frame rate, frames/s (default: from the other two)")
    s.add_argument("--position-mm", type=float, nargs=2, metavar=("X", "Y"),
                   help="workpiece position on the table, base frame, mm (default: 0 -470, in front of the robot)")
    s.add_argument("--yaw-deg", type=float, default=None,
                   help="workpiece rotation about the table normal, deg (default: 0)")
    s.add_argument("--spot", action="store_true", help="paint a coloured spot on the workpiece top")
    s.add_argument("--seed", type=int, default=None, help="seed of the noise and errors (default 0; with "
                                                           "--randomize its SEED)")
    _overwrite_arg(s, "replace an existing OUT_SCAN")


def _overwrite_arg(p: argparse.ArgumentParser, text: str) -> None:
    """Every command that writes a result: refuse an existing one unless --overwrite."""
    p.add_argument("--overwrite", action="store_true", help=text)


def _allow_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--allow-implausible", action="append", default=[], metavar="CHECK",
                   choices=[*CHECKS, "all"],
                   help="override one plausibility check of the scan (repeatable; docs/safety.md; default: "
                        "none, every check refuses): " + ", ".join(CHECKS))


_SIM_OPTIONS = ("workpiece", "preset", "views", "continuous", "frames", "step_mm", "speed_mm_s", "duration_s", "fps",
                "resolution", "position_mm", "yaw_deg", "spot", "seed", "sensor", "depth_unit_mm", "texture",
                "texture_period_mm", "part_texture", "lighting", "path", "plan", "calibration_views", "mount",
                "errors", "standoff_mm", "image_scale", "randomize", "mesh_unit")


def _sim_config(args: argparse.Namespace) -> Any:
    from cadless.scan.sim_options import SimOptions, sim_config_from_options

    return sim_config_from_options(SimOptions(**{k: getattr(args, k) for k in _SIM_OPTIONS}))


def _cmd_simulate(args: argparse.Namespace) -> int:
    from cadless.scan.simulate import simulate

    from cadless.outdir import check_overwrite

    out = Path(args.out)
    check_overwrite(out, args.overwrite, "scan folder")
    if args.scene == "room":
        from cadless.scan.room import room_config_from_options, simulate_room

        path = simulate_room(out, room_config_from_options(frames=args.frames, speed_mm_s=args.speed_mm_s,
                                                           fps=args.fps, seed=args.seed or 0,
                                                           image_scale=args.image_scale or 1.0))
        print(f"scan written: {path}")
        return 0
    path = simulate(out, _sim_config(args))
    print(f"scan written: {path}")
    return 0


def _run_config(args: argparse.Namespace) -> Any:
    from cadless.config import RunConfig, load_job, load_run_config

    cfg = load_run_config(args.config) if args.config else RunConfig()
    if args.job:
        cfg = dataclasses.replace(cfg, job=load_job(args.job))
    if args.poses:
        cfg = dataclasses.replace(cfg, poses=args.poses)
    if args.voxel_mm is not None:
        if not args.voxel_mm > 0:
            raise InputError(f"--voxel-mm: expected a positive number of millimetres, got {args.voxel_mm}")
        cfg = dataclasses.replace(cfg, fusion=dataclasses.replace(cfg.fusion, voxel_size_m=args.voxel_mm * 1e-3))
    if args.seed is not None:
        cfg = dataclasses.replace(cfg, seed=args.seed)
    if getattr(args, "extract", None):
        cfg = dataclasses.replace(cfg, extraction=dataclasses.replace(cfg.extraction, mode=args.extract))
    return cfg.check()


def _cmd_run(args: argparse.Namespace) -> int:
    from cadless.outdir import check_overwrite
    from cadless.scan.folder import FrameLoader, read_scan

    check_overwrite(args.out, args.overwrite)  # before the frames start decoding
    cfg = _run_config(args)
    # Start decoding the frames now: it overlaps importing Open3D with the pipeline (depth
    # first when the working volume is inferred from it alongside the imports).
    scan = read_scan(args.scan)
    if args.add:
        from cadless.scan.merge import merge_scans

        scan = merge_scans([scan] + [read_scan(a) for a in args.add])
    loader = FrameLoader(scan, cfg.load_threads, depth_first=cfg.early_working_volume)
    from cadless.pipeline import run

    res, server = _observed_run(args, lambda observer: run(args.scan, args.out, cfg, loader, observer=observer,
                                                           overwrite=args.overwrite,
                                                           allow=tuple(args.allow_implausible)))
    m = res.metrics
    t = m["timings_s"]
    print(f"run written: {res.out}  ({m['frames']} frames, {m['workpiece']['points']} workpiece points; "
          f"{_timing_line(t)})")
    ex = m.get("extraction") or {}
    if ex:
        print(f"extraction: {ex.get('mode')} mode ({ex.get('reason')}); voxel "
              f"{m['model']['voxel_size_m'] * 1e3:.2f} mm")
    if m.get("gaps"):
        print(_gaps_line(m["gaps"]))
    planning = m.get("planning") or {}
    for w in m.get("warnings", []):
        if planning.get("ok", True) is not False or not w.startswith("no trajectory planned"):
            print(f"warning: {w}", file=sys.stderr)
    if planning.get("ok", True) is False:
        # The reconstruction is kept (it is the expensive part); the job is what failed.
        print(f"cadless: error: planning failed: {planning.get('error')}; the reconstruction is in "
              f"{res.out} without trajectory.json/program.script; fix the job and run "
              f"`cadless plan {res.out} --job JOB.yaml`", file=sys.stderr)
        _linger(server)
        return EXIT_STAGE
    if planning.get("cycle_time"):
        print(_program_line(planning))
    _linger(server)
    return 0


def _program_line(planning: dict[str, Any]) -> str:
    """One line of the program's estimated cycle time and its dry run (``metrics.json`` ``planning``)."""
    c = planning["cycle_time"]
    areas = ", ".join(f"{k} {v:.1f} s" for k, v in c.get("areas_s", {}).items())
    line = (f"program: cycle time {c['total_s']:.1f} s estimated ({len(c['segments'])} segment(s): {areas}; "
            f"back home {c['home_return_s']:.1f} s; in contact {c['contact_s']:.1f} s)")
    d = planning.get("dryrun")
    if d and d.get("written"):
        line += (f"; dry run {d['file']}: {d['offset_m'] * 1e3:g} mm off the surface, {100 * d['speed_factor']:g} % "
                 f"speed, {d['cycle_time_s']:.1f} s")
    elif d:
        line += "; NO dry run (see the warning)"
    return line


def _gaps_line(g: dict[str, Any]) -> str:
    """One line of what the scan missed (``metrics.json`` ``gaps``)."""
    line = (f"gaps: coverage estimate {100 * g['coverage_estimate']:.1f} % of the workpiece; unseen "
            f"{g['unseen_workpiece_m2'] * 1e6:.0f} mm^2 in {g['patches']['unseen']} patch(es), seen by one view "
            f"{g['single_view_m2'] * 1e6:.0f} mm^2, grazing {g['grazing_m2'] * 1e6:.0f} mm^2 (gaps.json)")
    for grp in g.get("coverage_by_group") or []:
        line += f"; {grp['scans']} scan(s): {100 * grp['coverage_estimate']:.1f} %"
    return line


def _timing_line(t: dict[str, float]) -> str:
    head = f"{t['process']:.2f} s in all, start-up {t['startup']:.2f}" if "process" in t else f"{t['total']:.2f} s"
    return (f"{head}; load {t['load']:.2f} (alongside start-up), fusion {t['fusion']:.2f}, "
            f"extraction {t['extraction']:.2f}")


def _cmd_bench(args: argparse.Namespace) -> int:
    from cadless.benchmark import options_from_args, run_bench, run_robustness

    if args.robustness:
        return run_robustness(args)
    run_bench(options_from_args(args))
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from cadless.evaluate.distance import evaluate_output
    from cadless.jsonio import read_matrix_file

    cad2base = read_matrix_file(args.cad2base) if args.cad2base else None
    if args.cad2base and not args.cad:
        raise InputError("--cad2base needs --cad")
    acc = evaluate_output(args.out, truth_dir=args.truth, cad_path=args.cad, cad2base=cad2base,
                          align=args.align, cad_unit=args.cad_unit)
    if args.cad:
        c, ch = acc["cad"], acc["alignment_choice"]
        print(f"CAD unit {c['unit']} ({c.get('unit_reason', '')}); alignment {ch['method']} ({ch['reason']})")
    print(_accuracy_line(acc))
    if args.truth is not None:
        _evaluate_camera_poses(Path(args.out), Path(args.truth))
    res = _evaluate_trajectory(Path(args.out), args.truth, not args.no_execution)
    problems = ((res or {}).get("trajectory_accuracy") or {}).get("verdict", {}).get("problems", []) \
        + ((res or {}).get("force") or {}).get("verdict", {}).get("problems", [])
    force_verdict = ((res or {}).get("force") or {}).get("verdict", {})
    for line in force_verdict.get("notes", []):
        print(f"note: {line} (the program runs at {force_verdict.get('band_setpoint_n', 0):g} N: not a verdict)",
              file=sys.stderr)
    for line in problems:
        print(f"{'WARNING' if args.warn_only else 'FAILED'}: {line}", file=sys.stderr)
    if problems and not args.warn_only:
        print(f"cadless: evaluate: {len(problems)} verdict(s) failed (see above and the report; --warn-only "
              "reports them without failing)", file=sys.stderr)
        return 1
    return 0


def _evaluate_camera_poses(out: Path, truth: Path) -> None:
    """ATE / RPE of the run's poses.json against the true camera poses, into metrics.json."""
    from cadless.evaluate.trajectory_error import evaluate_poses, pose_accuracy_line
    from cadless.metrics import update_metrics

    res = evaluate_poses(out, truth)
    if res is None:
        return
    print(pose_accuracy_line(res))
    update_metrics(out / "metrics.json", pose_accuracy=res)


def _tool_axis_line(ta: dict[str, Any]) -> str:
    """The touch-stop along the tool axis (issue 14): |error| and the tool's angle to the true normal."""
    e = ta.get("tool_axis_error_m")
    if not e:
        return ""
    line = f"trajectory (along tool z): |error| mean {e['mean'] * 1e3:.3f} / max {e['max'] * 1e3:.3f} mm"
    g = ta.get("tool_angle_rad")
    if g:
        line += (f"; tool angle to the true normal mean {math.degrees(g['mean']):.1f} / "
                 f"max {math.degrees(g['max']):.1f} deg")
    v = ta.get("verdict") or {}
    if v.get("pad_cleared"):
        line += (f" ({v['pad_cleared']} waypoint(s) beyond a limit at a face's border, where the "
                 f"{v['pad_radius_m'] * 1e3:g} mm pad still rests on the surface within the limits)")
    if v.get("pad_blocked"):
        line += (f" ({v['pad_blocked']} waypoint(s) where the {v['pad_radius_m'] * 1e3:g} mm pad meets another "
                 "surface before the waypoint: a riser or wall beside the pass)")
    return line


def _evaluate_trajectory(out: Path, truth: Any, execution: bool) -> dict[str, Any] | None:
    """Touch-stop + force simulation when the run has a trajectory and truth; then the report."""
    from cadless.report import write_report

    res = None
    if truth is not None and (out / "trajectory.json").is_file():
        from cadless.evaluate.force import evaluate_trajectory_output
        from cadless.progress import progress_callback

        max_force_n, tool, keep_out = _job_limits(out)
        with progress_callback("force simulation") as cb:
            res = evaluate_trajectory_output(out, truth, execution=execution, progress=cb,
                                             max_force_n=max_force_n, tool=tool, keepout_boxes_m=keep_out)
        ta = res["trajectory_accuracy"]["abs_error_m"]
        print(f"trajectory (touch-stop): |height error| min {ta['min'] * 1e3:.3f} / mean {ta['mean'] * 1e3:.3f} / "
              f"max {ta['max'] * 1e3:.3f} mm")
        print(_tool_axis_line(res["trajectory_accuracy"]))
        for r in (res["force"] or {}).get("runs", []):
            print(f"force {r['setpoint_n']:g} N: mean {r['mean_n']:.2f} N, std {r['std_n']:.2f} N, peak "
                  f"{r['max_n']:.1f} N, outside +-50 % {100 * r.get('outside_band_fraction', 0):.1f} %, contact lost "
                  f"{100 * r['contact_lost_path_fraction']:.1f} % of the path "
                  f"({r['execution']['real_time_factor']:.1f}x real time)")
        ex = res.get("execution")
        if ex:
            print(f"execution (whole program, {ex['sim_time_s']:.1f} s simulated at {ex['setpoint_n']:g} N): "
                  f"{len(ex['collisions'])} collision(s) with the reconstructed scene "
                  f"({ex['collision_checks']} MuJoCo collision checks, {ex['collision_time_s']:.2f} s)")
            for c in ex.get("configuration_changes", [])[:3]:
                print(f"warning: execution: the move to waypoint {c['waypoint']} (segment {c['segment']}, "
                      f"{c['label'] or 'pass'}) is a movel that ends {c['max_joint_difference_rad']:.2f} rad from the "
                      "solution nearest its start: a controller follows it continuously, in the arm configuration "
                      "it started in (metrics.json execution.configuration_changes)", file=sys.stderr)
    print(f"report: {write_report(out, truth_dir=truth)}")
    return res


def _job_limits(out: Path) -> tuple[float | None, Any, Any]:
    """The run's ``limits.max_force_n``, ``tool:`` cylinder and ``cell.keep_out`` boxes (its
    ``config.yaml``), or (None, None, None): the defaults."""
    from cadless.config import load_run_config
    from cadless.robot.cellmodel import ToolGeometry

    try:
        job = load_run_config(out / "config.yaml").job
        plan = job.plan_job()
    except (InputError, OSError):
        return None, None, None
    boxes = np.array([[b.min_m, b.max_m] for b in job.keep_out]).reshape(-1, 2, 3) if job.keep_out else None
    return float(plan.limits.max_force_n), ToolGeometry(plan.tool.radius_m, plan.tool.length_m), boxes


def _accuracy_line(acc: dict[str, Any]) -> str:
    to, fr = acc["to_cad"], acc["from_cad"]
    if not acc.get("meaningful", {}).get("to_cad", True):  # a scene: the reconstruction holds more than the CAD
        return (f"CAD -> reconstruction ({acc['alignment']}): median {fr['median'] * 1e3:.3f} mm, p90 "
                f"{fr['p90'] * 1e3:.3f} mm; CAD covered within 2 mm: {100 * fr['coverage_within_2mm']:.1f} % "
                f"(workpiece -> CAD not shown: {acc['meaningful'].get('why', '')})")
    return (f"workpiece -> CAD ({acc['alignment']}): min {to['min'] * 1e3:.3f} / mean {to['mean'] * 1e3:.3f} / "
            f"max {to['max'] * 1e3:.3f} mm (p95 {to['p95'] * 1e3:.3f}); CAD covered within 2 mm: "
            f"{100 * fr['coverage_within_2mm']:.1f} %; CAD -> workpiece median {fr['median'] * 1e3:.3f} mm")


def _cmd_demo(args: argparse.Namespace) -> int:

    from cadless.evaluate.distance import evaluate_output
    from cadless.pipeline import run
    from cadless.scan.sim_options import sim_config_from_options
    from cadless.scan.simulate import simulate

    from cadless.outdir import check_overwrite

    out = Path(args.out)
    scan_dir = out.parent / f"{out.name}-scan"
    check_overwrite(out, args.overwrite)
    check_overwrite(scan_dir, args.overwrite, "scan folder")
    print(f"[1/3] simulating the cell: {args.workpiece} on the table, UR5e + D415, {args.views} views, "
          f"preset {args.preset} -> {scan_dir}")
    sim = sim_config_from_options(workpiece=args.workpiece, preset=args.preset, views=args.views,
                                  seed=args.seed)
    simulate(scan_dir, sim)
    print("[2/3] reconstructing: robot poses refined by the images where they pin the calibration down (--poses auto)")
    from cadless.config import RunConfig

    res = run(scan_dir, out, RunConfig(seed=args.seed), overwrite=args.overwrite)
    print("[3/3] evaluating against the true workpiece surface")
    acc = evaluate_output(out, truth_dir=scan_dir / "truth")
    _evaluate_trajectory(out, scan_dir / "truth", True)
    m = json.loads((out / "metrics.json").read_text())
    t = m["timings_s"]
    print()
    print(f"  frames                 {m['frames']} ({m['pose_source']} poses)")
    print(f"  acquisition (robot)    {m['acquisition_time_s']:.2f} s estimated")
    print(f"  elaboration            {t['total']:.2f} s in the pipeline (load {t['load']:.2f}, "
          f"fusion {t['fusion']:.2f}, extraction {t['extraction']:.2f}); the papers: 10.02 s for 8 views")
    print(f"  accuracy               {_accuracy_line(acc)}")
    print("                         (the papers: mean 2.58 mm, max 9.14 mm for 8 views of this box)")
    ta = m.get("trajectory_accuracy")
    if ta:
        e = ta["abs_error_m"]
        print(f"  trajectory (touch)     |height error| min {e['min'] * 1e3:.2f} / mean {e['mean'] * 1e3:.2f} / "
              f"max {e['max'] * 1e3:.2f} mm (the papers: 0.16 / 1.1 / 3 mm, cardboard box)")
        if ta.get("tool_axis_error_m"):
            print(f"  trajectory (tool z)    {_tool_axis_line(ta).split(': ', 1)[1]}")
    if (m.get("planning") or {}).get("cycle_time"):
        print(f"  program                {_program_line(m['planning']).split(': ', 1)[1]}")
    for r in (m.get("force") or {}).get("runs", []):
        print(f"  force {r['setpoint_n']:>4g} N           mean {r['mean_n']:.2f} N, std {r['std_n']:.2f} N, contact "
              f"lost {100 * r['contact_lost_path_fraction']:.1f} % of the path (simulated, MuJoCo)")
    names = ["model.ply", "workpiece.ply", "trajectory.json", "program.script", "program-dryrun.script", "report.html",
             "metrics.json", "config.yaml"]
    print(f"  outputs                {res.out}/ ({', '.join(n for n in names if (Path(res.out) / n).is_file())})")
    print(f"  scan                   {scan_dir}/")
    print(f"  report                 {(out / 'report.html').absolute()}")
    return 0


# -- import / capture / calibrate (docs/inputs/) -------------------------------------------


def _device_parsers(sub: Any) -> None:
    i = sub.add_parser("import", help="convert a dataset or recording to a scan folder", description=(
        "Convert a public RGB-D dataset or a recording (3DMatch, APC 2016 shelf, Open3D's layout, a RealSense "
        ".bag, TUM RGB-D) to a scan folder (contracts section 1) that `cadless run` reads; the dataset's own "
        "camera-to-world poses become flange2base with an identity cam2flange (docs/inputs/)."))
    i.add_argument("src", metavar="SRC", help="the dataset's folder or the recording file")
    i.add_argument("out", metavar="OUT_SCAN", help="scan folder to write")
    i.add_argument("--format", required=True, choices=_Choices(_formats),
                   help="layout of SRC (required)")
    i.add_argument("--depth-scale", type=float, help="depth units per metre (default: the format's)")
    i.add_argument("--depth-encoding", default="auto", choices=_Choices(_depth_encodings),
                   help="frame-XXXXXX folders (3dmatch, apc2016): how depth is stored (default auto: detected; "
                        "apc: 0.1 mm circularly shifted by 3 bits)")
    i.add_argument("--stride", type=int, default=1, help="keep every N-th frame (default: 1, every frame)")
    i.add_argument("--max-frames", type=int, help="keep at most N frames (default: all)")
    _overwrite_arg(i, "replace an existing OUT_SCAN")
    i.set_defaults(func=_cmd_import)

    c = sub.add_parser("capture", help="capture a scan with a RealSense (and a UR robot's flange poses)",
                       description=(
        "Record a scan folder from a RealSense D415 (pyrealsense2) and the flange poses of a UR e-Series "
        "(ur_rtde): stop-and-go, continuous (poses matched by timestamp) or free-hand. Needs the extras "
        "realsense and ur (docs/inputs/capture.md). Watch it live with `cadless run OUT_SCAN --out OUT "
        "--view` afterwards."))
    c.add_argument("out", metavar="OUT_SCAN", help="scan folder to write")
    c.add_argument("--mode", default="stop-and-go", choices=_Choices(_capture_modes),
                   help="stop-and-go: a frame at each robot stop; continuous: poses matched by timestamp; "
                        "free: no robot (default: stop-and-go)")
    c.add_argument("--robot", metavar="HOST", help="UR controller address for RTDE (required unless --mode free)")
    c.add_argument("--tcp-offset", metavar="X,Y,Z,RX,RY,RZ",
                   help="the controller's TCP offset (m, rad) to undo; default: read it from the controller")
    c.add_argument("--views", type=int, default=8, help="stop-and-go: number of stops (default: 8)")
    c.add_argument("--frames", type=int, default=60, help="continuous/free: number of frames (default: 60)")
    c.add_argument("--resolution", default="1280x720", help="WxH of colour and depth, pixels (default: 1280x720)")
    c.add_argument("--fps", type=int, default=30, help="camera frame rate, frames/s (default: 30)")
    c.add_argument("--preset", default="high-accuracy", help="D415 visual preset (default: high-accuracy)")
    c.add_argument("--serial", help="camera serial number (default: the first camera)")
    c.add_argument("--cam2flange", metavar="FILE",
                   help="hand-eye result (JSON/text 4x4, metres) to record (default: none; `cadless run` refuses "
                        "a robot scan without it: calibrate first)")
    c.add_argument("--plan", metavar="PLAN.json",
                   help="drive the robot through this scan plan (cadless plan-scan / rescan) and take a view at "
                        "each stop; refused before anything moves if a view is unreachable or not clear (default: none; "
                        "--mode and --views do not apply)")
    c.add_argument("--table-z-mm", type=float, default=0.0,
                   help="--plan: the table top's height in the base frame, mm (the clearance check; default 0)")
    c.add_argument("--serve", metavar="URL",
                   help="also stream every frame to a `cadless serve` at URL (e.g. http://127.0.0.1:8765), which "
                        "fuses the scan while it is taken and writes --serve-out (default: no service)")
    c.add_argument("--serve-out", metavar="DIR", help="with --serve: the run folder the service writes "
                                                      "(default: OUT_SCAN-run)")
    _overwrite_arg(c, "replace an existing OUT_SCAN")
    c.set_defaults(func=_cmd_capture)

    k = sub.add_parser("calibrate", help="hand-eye calibration (eye-in-hand) from target images + flange poses",
                       description=(
        "Estimate cam2flange (camera optical frame -> robot flange) from images of a ChArUco board or a "
        "chessboard taken from several flange poses (a scan folder of the target), with OpenCV's hand-eye "
        "methods; reports the residuals of every method and writes the chosen one (docs/inputs/calibration.md)."))
    k.add_argument("folder", metavar="DIR", help="a scan folder (color/ + flange2base) of a calibration target")
    k.add_argument("--target", default="charuco", choices=["charuco", "chessboard"],
                   help="calibration target (default: charuco)")
    k.add_argument("--squares", type=int, nargs=2, default=[7, 5], metavar=("NX", "NY"),
                   help="squares along x and y (chessboard: inner corners are NX-1, NY-1; default: 7 5)")
    k.add_argument("--square-mm", type=float, required=True, help="square edge, mm (required)")
    k.add_argument("--marker-mm", type=float, help="ChArUco marker edge, mm (default: 0.75 x the square)")
    k.add_argument("--dictionary", default="DICT_5X5_100", help="ArUco dictionary (default: DICT_5X5_100)")
    k.add_argument("--method", default="park",
                   help="the method whose result is written: tsai, park, horaud, andreff or daniilidis (default: park)")
    k.add_argument("--out", metavar="FILE", default=None,
                   help="write cam2flange JSON here (default: DIR/cam2flange.json)")
    k.add_argument("--apply-to", metavar="SCAN", action="append", default=[],
                   help="also set cam2flange in this scan folder's scan.json (repeatable; default: none)")
    _overwrite_arg(k, "replace an existing cam2flange file (--out)")
    k.set_defaults(func=_cmd_calibrate)

    from cadless.cli_service import add_parsers  # serve and batch (issue 17)

    add_parsers(sub, _allow_arg)


def _cmd_import(args: argparse.Namespace) -> int:
    from cadless.scan.importers import ImportConfig, import_dataset

    from cadless.outdir import check_overwrite

    check_overwrite(args.out, args.overwrite, "scan folder")
    cfg = ImportConfig(depth_scale=args.depth_scale, stride=args.stride, max_frames=args.max_frames,
                       depth_encoding=args.depth_encoding)
    out = import_dataset(args.src, args.out, args.format, cfg)
    print(f"scan written: {out}")
    return 0


def _cmd_capture(args: argparse.Namespace) -> int:
    from cadless.jsonio import read_matrix_file
    from cadless.outdir import check_overwrite
    from cadless.scan.capture import CaptureConfig, CaptureOptions, capture, parse_resolution, parse_tcp_offset

    check_overwrite(args.out, args.overwrite, "scan folder")
    w, h = parse_resolution(args.resolution)
    cfg = CaptureConfig(mode=args.mode, width=w, height=h, fps=args.fps, preset=args.preset, serial=args.serial,
                        views=args.views, frames=args.frames).check()
    cam2flange = read_matrix_file(args.cam2flange) if args.cam2flange else np.eye(4)
    sink = None
    if args.serve:  # the service fuses the frames as they come (issue 17)
        from cadless.serve.client import LiveFeed, ServeClient

        client = ServeClient(args.serve)
        client.health()  # unreachable: one line now, not after the robot moved
        sink = LiveFeed(client, str(Path(args.serve_out or f"{Path(args.out).absolute()}-run").absolute()))
    out = capture(CaptureOptions(args.out, cfg, args.robot, parse_tcp_offset(args.tcp_offset), cam2flange, sink,
                                 plan=args.plan, table_z_m=args.table_z_mm * 1e-3))
    print(f"scan written: {out}")
    if sink is not None and sink.scan_id is not None:
        doc = sink.client.wait(sink.scan_id)
        if doc["status"] != "done":
            raise StageError(f"the service's run of the scan failed: {doc['error']}")
        print(f"run written by the service: {doc['out']}")
    return 0


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from cadless.poses.calibrate import TargetConfig, calibrate_scan_folder

    out = Path(args.out) if args.out else Path(args.folder) / "cam2flange.json"
    if out.exists() and not args.overwrite:
        raise InputError(f"{out}: exists; pass --overwrite to replace it")
    with library_errors("calibrate", "OpenCV", "check the target images, --target, --squares and --square-mm"):
        target = TargetConfig(kind=args.target, squares_x=args.squares[0], squares_y=args.squares[1],
                              square_m=args.square_mm * 1e-3,
                              marker_m=None if args.marker_mm is None else args.marker_mm * 1e-3,
                              dictionary=args.dictionary)
        report = calibrate_scan_folder(args.folder, target, args.method.lower(), args.out, args.apply_to).summary()
    print(report)
    return 0


# -- plan (issue 3) -------------------------------------------------------------------------


def _plan_parser(sub: Any) -> None:
    pl = sub.add_parser("plan", help="re-plan tool paths and the robot program on a finished run folder",
                        description=(
        "Plan a job on a finished run's workpiece without fusing again (well under a second): select the areas, "
        "plan the paths, check the safety limits and the UR5e's reach, and replace trajectory.json, "
        "program.script, config.yaml (the new job), metrics.json and report.html as one set (docs/planning.md). "
        "`cadless pick OUT` does the same from a browser."))
    pl.add_argument("out", metavar="OUT", help="a finished run folder")
    pl.add_argument("--job", metavar="JOB.yaml",
                    help="job file (docs/jobs.md; default: the job in OUT/config.yaml)")
    _overwrite_arg(pl, "replace an existing trajectory.json / program.script")
    _allow_arg(pl)
    pl.set_defaults(func=_cmd_plan)


def _cmd_plan(args: argparse.Namespace) -> int:
    from cadless.config import load_job
    from cadless.pipeline import replan

    res = replan(args.out, load_job(args.job) if args.job else None, overwrite=args.overwrite,
                 allow=tuple(args.allow_implausible))
    i = res.info
    dry = ", program-dryrun.script" if (i.get("dryrun") or {}).get("written") else ""
    print(f"plan written: {args.out}/trajectory.json, program.script{dry}, report.html  ({i['segments']} segment(s), "
          f"{i['contact_waypoints']} contact waypoints, {i['contact_length_m'] * 1e3:.0f} mm in contact; "
          f"{i['time_s']:.2f} s)")
    if i.get("cycle_time"):
        print(_program_line(i))
    for w in res.warnings:
        print(f"warning: {w}", file=sys.stderr)
    return 0


# -- pick / export (issue 16) ------------------------------------------------------------


def _view_parsers(sub: Any) -> None:
    pk = sub.add_parser(
        "pick", help="choose the work areas on the model of a finished run, in a browser",
        description="Serve a local page that shows the model, the workpiece and the tool path of a finished "
                    "run. Click a face, grow a region, lasso, paint, pick a colour or an edge, draw a polyline; "
                    "set pattern, spacing, speed and force per area; every change re-plans. Save writes the "
                    "job file and re-plans the run like `cadless plan`. Nothing is loaded from the internet.")
    pk.add_argument("out", metavar="OUT", help="a finished run folder (from `cadless run`)")
    pk.add_argument("--job", metavar="JOB.yaml",
                    help="job file to start from (when it exists) and to save to (default: OUT/job.yaml, "
                         "started from the job in OUT/config.yaml)")
    pk.add_argument("--port", type=int, default=8766, help="TCP port of the page (default: 8766; 0: any free port)")
    pk.add_argument("--host", default="127.0.0.1",
                    help="interface to listen on (default: 127.0.0.1, this machine only; 0.0.0.0 exposes the "
                         "page to the network)")
    pk.set_defaults(func=_cmd_pick)

    ex = sub.add_parser(
        "export", help="write a run's trajectory as CSV, URScript or JSON",
        description="Convert OUT/trajectory.json to another format: csv (one row per waypoint, SI units: "
                    "segment, kind, x_m .. rz_rad, speed_m_s, force_n), urscript (the force-mode program for a "
                    "UR e-Series, as program.script) or json (trajectory.json itself, contracts section 2).")
    ex.add_argument("out", metavar="OUT", help="a run folder with trajectory.json")
    ex.add_argument("--format", required=True, choices=_Choices(_export_formats), help="output format (required)")
    ex.add_argument("--to", metavar="FILE",
                    help="where to write (default: OUT/trajectory.csv, OUT/program.script or stdout for json; "
                         "'-' for stdout)")
    ex.set_defaults(func=_cmd_export)


def _live_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--view", action="store_true",
                   help="show the run live in a browser: frames, camera poses, the growing model, the working "
                        "volume and the planned path (a local page; it stays open after the run until Ctrl+C)")
    p.add_argument("--view-port", type=int, default=8767, metavar="P",
                   help="TCP port of the live page (default: 8767; 0: any free port; localhost only)")
    p.add_argument("--rerun", metavar="TARGET",
                   help="log the run to Rerun: FILE.rrd, 'spawn' (a local viewer) or a viewer's gRPC address "
                        "(needs the optional extra: pip install 'cadless[rerun]'; default: off)")


def _observed_run(args: argparse.Namespace, call: Any) -> tuple[Any, Any]:
    """``call(observer)`` with the live observers ``--view`` / ``--rerun`` ask for; (result, server)."""
    if not (getattr(args, "view", False) or getattr(args, "rerun", None)):
        return call(None), None
    from cadless.observe import Observers

    observers, server = [], None
    if args.rerun:
        from cadless.view.rerun_log import RerunLog

        observers.append(RerunLog(args.rerun))
    if args.view:
        from cadless.view.live import LiveView
        from cadless.view.server import ViewServer

        live = LiveView(str(args.scan), str(args.out))
        server = ViewServer(live, port=args.view_port).start()
        observers.append(live)
        print(f"live view: {server.url}", flush=True)
    observer = Observers(*observers)
    try:
        res = call(observer)
    except CadlessError as exc:
        observer.finished(args.out, _one_line(exc))
        _linger(server)
        raise
    observer.finished(res.out)
    return res, server


def _linger(server: Any) -> None:
    """Keep the live page up after the run, until Ctrl+C."""
    if server is None:
        return
    print(f"live view stays at {server.url}; Ctrl+C to stop", flush=True)
    try:
        threading.Event().wait()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()


def _cmd_pick(args: argparse.Namespace) -> int:
    from cadless.view.pick import serve_pick

    server = serve_pick(args.out, args.job, args.host, args.port)
    print(f"cadless pick: open {server.url} in a browser (Ctrl+C to stop)", flush=True)
    try:
        threading.Event().wait()
    finally:
        server.stop()
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from cadless.export import export_run

    path = export_run(args.out, args.format, args.to)
    if path is not None:
        print(f"written: {path}")
    return 0


def entry() -> None:  # pragma: no cover - the console script
    """``cadless`` on the command line: :func:`main`, then exit without interpreter teardown.

    Every output is written and closed when :func:`main` returns. Tearing down Open3D,
    its thread pools and the decoded frames takes another 0.1-0.3 s, which would be a
    fifth of a whole ``cadless run``; the process exits directly instead, after flushing
    the streams and the logging handlers.
    """
    import os
    import signal

    # SIGTERM/SIGHUP unwind like Ctrl-C: temporary folders are removed, the old result kept.
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _terminate)
    code = main()
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":  # pragma: no cover
    entry()
