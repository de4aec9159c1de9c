"""Command-line interface: argument parsing only; the work happens in the stages.

Commands (contracts section 4): ``demo``, ``simulate``, ``run``, ``evaluate``.
Every command prints a one-line error and exits non-zero on bad input.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
from pathlib import Path
from typing import Any

from cadless import __version__
from cadless.errors import CadlessError, InputError

log = logging.getLogger("cadless")

EXIT_INPUT = 2
EXIT_STAGE = 1
EXIT_INTERNAL = 3


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose > 1 else logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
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
    except KeyboardInterrupt:
        print("cadless: interrupted", file=sys.stderr)
        return 130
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


def _one_line(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in text:
        text = f"{exc.filename}: {text}"
    return " ".join(text.split())


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cadless", description=(
        "Scan a part with an RGB-D camera on a robot, reconstruct it, and measure the result."))
    p.add_argument("--version", action="version", version=f"cadless {__version__}")
    p.add_argument("-v", "--verbose", action="count", default=0, help="log more (-vv for debug)")
    p.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = p.add_subparsers(title="commands", metavar="COMMAND")

    d = sub.add_parser("demo", help="the whole job on the built-in simulated cell")
    d.add_argument("--out", default="demo-out", help="output folder (default: demo-out)")
    d.add_argument("--preset", default="d415", help="sensor/robot error preset (default: d415)")
    d.add_argument("--workpiece", default="box", help="built-in workpiece or STL/PLY file (default: box)")
    d.add_argument("--views", type=int, default=8, help="stop-and-go views (default: 8)")
    d.add_argument("--seed", type=int, default=0)
    d.set_defaults(func=_cmd_demo)

    s = sub.add_parser("simulate", help="write a scan folder from the simulated cell")
    s.add_argument("out", metavar="OUT_SCAN")
    _simulate_args(s)
    s.set_defaults(func=_cmd_simulate)

    r = sub.add_parser("run", help="reconstruct a scan: model, workpiece, metrics")
    r.add_argument("scan", metavar="SCAN")
    r.add_argument("--out", required=True, metavar="OUT")
    r.add_argument("--job", metavar="JOB.yaml", help="job file (contracts section 5)")
    r.add_argument("--poses", default=None, choices=["robot", "odometry", "hybrid"],
                   help="camera pose source (default: robot)")
    r.add_argument("--config", metavar="CONFIG.yaml", help="a saved config.yaml to reproduce a run")
    r.add_argument("--voxel-mm", type=float, help="TSDF voxel size in mm (default 1.3)")
    r.add_argument("--seed", type=int, help="random seed (RANSAC)")
    r.set_defaults(func=_cmd_run)

    e = sub.add_parser("evaluate", help="distance of the workpiece to the true surface / CAD")
    e.add_argument("out", metavar="OUT")
    g = e.add_mutually_exclusive_group(required=True)
    g.add_argument("--truth", metavar="SCAN/truth", help="the simulator's truth folder")
    g.add_argument("--cad", metavar="FILE", help="CAD mesh or point cloud (STL/PLY/OBJ)")
    e.add_argument("--cad2base", metavar="FILE", help="4x4 matrix (text or JSON) placing the CAD in the base frame")
    e.add_argument("--align", default="none", choices=["none", "bbox", "icp"],
                   help="alignment before measuring (default: none, same frame)")
    e.set_defaults(func=_cmd_evaluate)
    return p


def _simulate_args(s: argparse.ArgumentParser) -> None:
    s.add_argument("--workpiece", default="box", help="box | plane_top | curved | PATH.stl/ply (default: box)")
    s.add_argument("--preset", default="d415", help="ideal | d415 | harsh (default: d415)")
    s.add_argument("--views", type=int, default=None, help="stop-and-go views (default 8)")
    s.add_argument("--continuous", action="store_true", help="continuous capture instead of stop-and-go")
    s.add_argument("--frames", type=int, help="continuous: number of frames n")
    s.add_argument("--step-mm", type=float, help="continuous: step between frames Δl")
    s.add_argument("--speed-mm-s", type=float, help="robot speed V")
    s.add_argument("--duration-s", type=float, help="continuous: scan time t")
    s.add_argument("--fps", type=float, help="continuous: camera frame rate")
    s.add_argument("--resolution", default="1280x720", choices=["1280x720", "848x480"])
    s.add_argument("--position-mm", type=float, nargs=2, metavar=("X", "Y"),
                   help="workpiece position on the table, base frame")
    s.add_argument("--yaw-deg", type=float, default=None, help="workpiece rotation about z")
    s.add_argument("--spot", action="store_true", help="paint a coloured spot on the workpiece top")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--overwrite", action="store_true", help="replace an existing OUT_SCAN")


def _sim_config(args: argparse.Namespace) -> Any:
    from cadless.scan.simulate import sim_config_from_options

    return sim_config_from_options(
        workpiece=args.workpiece, preset=args.preset, views=args.views, continuous=args.continuous,
        frames=args.frames, step_mm=args.step_mm, speed_mm_s=args.speed_mm_s,
        duration_s=args.duration_s, fps=args.fps, resolution=args.resolution,
        position_mm=args.position_mm, yaw_deg=args.yaw_deg, spot=args.spot, seed=args.seed)


def _cmd_simulate(args: argparse.Namespace) -> int:
    from cadless.scan.simulate import simulate

    out = Path(args.out)
    occupied = any(out.iterdir()) if out.is_dir() else out.exists()
    if occupied and not args.overwrite:
        raise InputError(f"{out}: exists; pass --overwrite to replace it")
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
    return cfg.check()


def _cmd_run(args: argparse.Namespace) -> int:
    from cadless.scan.folder import FrameLoader, read_scan

    cfg = _run_config(args)
    # Start decoding the frames now: it overlaps importing Open3D with the pipeline.
    loader = FrameLoader(read_scan(args.scan), cfg.load_threads)
    from cadless.pipeline import run

    res = run(args.scan, args.out, cfg, loader)
    m = res.metrics
    t = m["timings_s"]
    print(f"run written: {res.out}  ({m['frames']} frames, {m['workpiece']['points']} workpiece points; "
          f"{_timing_line(t)})")
    for w in m.get("warnings", []):
        print(f"warning: {w}", file=sys.stderr)
    return 0


def _timing_line(t: dict[str, float]) -> str:
    head = f"{t['process']:.2f} s in all, start-up {t['startup']:.2f}" if "process" in t else f"{t['total']:.2f} s"
    return (f"{head}; load {t['load']:.2f} (alongside start-up), fusion {t['fusion']:.2f}, "
            f"extraction {t['extraction']:.2f}")


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from cadless.evaluate.distance import evaluate_output, read_matrix_file

    cad2base = read_matrix_file(args.cad2base) if args.cad2base else None
    if args.cad2base and not args.cad:
        raise InputError("--cad2base needs --cad")
    acc = evaluate_output(args.out, truth_dir=args.truth, cad_path=args.cad, cad2base=cad2base,
                          align=args.align)
    print(_accuracy_line(acc))
    return 0


def _accuracy_line(acc: dict[str, Any]) -> str:
    to, fr = acc["to_cad"], acc["from_cad"]
    return (f"workpiece -> CAD ({acc['alignment']}): min {to['min'] * 1e3:.3f} / mean {to['mean'] * 1e3:.3f} / "
            f"max {to['max'] * 1e3:.3f} mm (p95 {to['p95'] * 1e3:.3f}); CAD covered within 2 mm: "
            f"{100 * fr['coverage_within_2mm']:.1f} %")


def _cmd_demo(args: argparse.Namespace) -> int:

    from cadless.evaluate.distance import evaluate_output
    from cadless.pipeline import run
    from cadless.scan.simulate import sim_config_from_options, simulate

    out = Path(args.out)
    scan_dir = out.parent / f"{out.name}-scan"
    print(f"[1/3] simulating the cell: {args.workpiece} on the table, UR5e + D415, {args.views} views, "
          f"preset {args.preset} -> {scan_dir}")
    sim = sim_config_from_options(workpiece=args.workpiece, preset=args.preset, views=args.views,
                                  seed=args.seed)
    simulate(scan_dir, sim)
    print("[2/3] reconstructing from the robot poses")
    from cadless.config import RunConfig

    res = run(scan_dir, out, RunConfig(seed=args.seed))
    print("[3/3] evaluating against the true workpiece surface")
    acc = evaluate_output(out, truth_dir=scan_dir / "truth")
    m = json.loads((out / "metrics.json").read_text())
    t = m["timings_s"]
    print()
    print(f"  frames                 {m['frames']} ({m['pose_source']} poses)")
    print(f"  acquisition (robot)    {m['acquisition_time_s']:.2f} s estimated")
    print(f"  elaboration            {t['total']:.2f} s in the pipeline (load {t['load']:.2f}, "
          f"fusion {t['fusion']:.2f}, extraction {t['extraction']:.2f}); the papers: 10.02 s for 8 views")
    print(f"  accuracy               {_accuracy_line(acc)}")
    print("                         (the papers: mean 2.58 mm, max 9.14 mm for 8 views of this box)")
    print(f"  outputs                {res.out}/ (model.ply, workpiece.ply, metrics.json, config.yaml)")
    print(f"  scan                   {scan_dir}/")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
