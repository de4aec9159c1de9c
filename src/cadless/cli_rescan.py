"""Command-line parsing of the rescan commands (issue 15): ``rescan``, ``plan-scan``, ``scan-until``.

Argument parsing only; the work is in :mod:`cadless.rescan`, :mod:`cadless.scan.plan_scan`
and :mod:`cadless.scan_until`. Kept apart from :mod:`cadless.cli` so that the main parser
only gains one call.
"""

from __future__ import annotations

import argparse
from typing import Any

from cadless.cli_choices import LazyChoices
from cadless.errors import InputError


def _plan_scan_paths() -> tuple[str, ...]:
    from cadless.scan.plan_scan import PLAN_SCAN_PATHS  # start-up: the planner only when --path is checked

    return PLAN_SCAN_PATHS


def _sensors() -> list[str]:
    from cadless.scan.sensor import SENSORS  # start-up: as above

    return list(SENSORS)


def _path_kinds() -> list[str]:
    from cadless.scan.paths import PATH_KINDS  # start-up: as above

    return [k for k in PATH_KINDS if k != "plan"]  # a plan comes from rescan itself


def add_parsers(sub: Any) -> None:
    """Add ``rescan``, ``plan-scan`` and ``scan-until`` to the ``cadless`` subparsers."""
    r = sub.add_parser("rescan", help="propose extra views that see what a run missed (a scan plan)",
                       description=(
        "Read a finished run's gap analysis (gaps.json, gaps-state.npz), propose up to K extra views that "
        "see the largest gaps (the job's work area first), each reachable by the UR5e, in the sensor's range "
        "and clear of the scene (clearance spheres), and write them as a scan plan for `cadless simulate "
        "--plan` or `cadless capture --plan` (docs/rescan.md)."))
    r.add_argument("out", metavar="OUT", help="a finished run folder")
    r.add_argument("--views", type=int, default=3, help="at most this many views (default: 3)")
    r.add_argument("--job", metavar="JOB.yaml", help="job whose work area comes first (default: the run's job)")
    r.add_argument("--out", dest="out_file", metavar="FILE", help="plan file (default: OUT/rescan-plan.json)")
    r.add_argument("--overwrite", action="store_true", help="replace an existing plan file")
    r.set_defaults(func=cmd_rescan)

    p = sub.add_parser("plan-scan", help="write the papers' scan path (or a ring) as a scan plan for capture --plan",
                       description=(
        "Plan the simulator's scan path (the papers' half rectangle, a ring or two rings) around a part's "
        "bounds on the table, check every view for reach (UR5e IK) and clearance, and write it as a scan "
        "plan that `cadless capture --robot HOST --plan` drives (docs/rescan.md)."))
    p.add_argument("out", metavar="OUT_PLAN", help="plan file to write (JSON, contracts section 6)")
    p.add_argument("--workpiece-box", required=True, nargs="+", metavar="X0,Y0,Z0,X1,Y1,Z1",
                   help="required: the part's bounds in the robot base frame, mm (z0: the table top); six "
                        "numbers, comma- or space-separated (a first negative one: --workpiece-box=-60,...)")
    p.add_argument("--views", type=int, default=8, help="stop-and-go views (default: 8)")
    p.add_argument("--path", default="half_rectangle", choices=LazyChoices(_plan_scan_paths),
                   help="scan path family (default: half_rectangle, the papers')")
    p.add_argument("--cam2flange", metavar="FILE",
                   help="hand-eye (JSON/text 4x4, metres; default: the simulator's camera mount)")
    p.add_argument("--sensor", default="d415", choices=LazyChoices(_sensors), help="depth camera (default: d415)")
    p.add_argument("--resolution", default=None,
                   help="WxH mode, which sets the minimum range (default: the sensor's, 1280x720 for the D415)")
    p.add_argument("--standoff-mm", type=float,
                   help="camera to the part's bounds, mm (default: the sensor's minimum range + 70 mm)")
    p.add_argument("--elevation-deg", type=float, default=60.0, help="side views' elevation, deg (default: 60)")
    p.add_argument("--calibration-views", action="store_true", help="add the hand-eye calibration views")
    p.add_argument("--overwrite", action="store_true", help="replace an existing plan file")
    p.set_defaults(func=cmd_plan_scan)

    u = sub.add_parser("scan-until", help="simulator: scan, find gaps, rescan, until covered",
                       description=(
        "In the simulator: a first scan, `cadless run`, the gaps, `cadless rescan`, the plan simulated and "
        "merged into the run, round after round until the coverage estimate reaches --coverage or no "
        "reachable view would add anything; prints each round's coverage and acquisition time."))
    u.add_argument("out", metavar="DIR", help="folder for every round's scan and run")
    u.add_argument("--coverage", type=float, default=0.99, help="stop at this coverage estimate (default: 0.99)")
    u.add_argument("--max-views", type=int, default=6, help="extra views in all, at most (default: 6)")
    u.add_argument("--views-per-round", type=int, default=3, help="extra views per round (default: 3)")
    u.add_argument("--first-views", type=int, default=4, help="views of the first scan (default: 4)")
    u.add_argument("--workpiece", default="box", help="built-in workpiece or STL/PLY file (default: box)")
    u.add_argument("--preset", default="d415", help="simulator preset (default: d415)")
    u.add_argument("--path", default=None, choices=LazyChoices(_path_kinds),
                   help="first scan's path (default: half_rectangle)")
    u.add_argument("--job", metavar="JOB.yaml", help="job whose work area comes first (default: none)")
    u.add_argument("--position-mm", type=float, nargs=2, metavar=("X", "Y"),
                   help="part position on the table, mm (default: the simulator's, 470 mm in front)")
    u.add_argument("--yaw-deg", type=float, help="part yaw, deg (default: 0)")
    u.add_argument("--image-scale", type=float, help="render at this fraction of the mode's size (default: 1)")
    u.add_argument("--seed", type=int, default=0, help="simulator and run seed (default: 0)")
    u.add_argument("--overwrite", action="store_true", help="replace an existing DIR")
    u.set_defaults(func=cmd_scan_until)


def cmd_rescan(args: argparse.Namespace) -> int:
    from cadless.config import load_job  # deferred: a command loads its modules when it runs
    from cadless.rescan import rescan  # deferred: a command loads its modules when it runs

    res = rescan(args.out, args.views, load_job(args.job) if args.job else None, args.out_file, args.overwrite)
    t = res.totals
    print(f"gaps: coverage estimate {100 * t['coverage_estimate']:.1f} %; unseen {t['unseen_workpiece_m2'] * 1e6:.0f} "
          f"mm^2 on the workpiece, weak {(t['single_view_m2'] + t['grazing_m2']) * 1e6:.0f} mm^2")
    for k, v in enumerate(res.proposal.views):
        print(f"  view {k + 1}: +{v.expected_gain_m2 * 1e6:.0f} mm^2  {v.reason}")
    print(f"plan written: {res.path}  ({len(res.proposal.views)} view(s); {res.proposal.stop_reason}; "
          f"{res.seconds:.2f} s)")
    return 0


def cmd_plan_scan(args: argparse.Namespace) -> int:
    from cadless.scan.plan_scan import plan_scan_from_options  # deferred: a command loads its modules when it runs

    path, plan = plan_scan_from_options(args)
    print(f"plan written: {path}  ({len(plan.views)} views)")
    return 0


def cmd_scan_until(args: argparse.Namespace) -> int:
    from cadless.scan_until import scan_until_from_options  # deferred: a command loads its modules when it runs

    if not 0.0 < args.coverage <= 1.0:
        raise InputError(f"--coverage: expected a share in (0, 1], got {args.coverage}")
    rounds = scan_until_from_options(args, echo=lambda line: print(line, flush=True))
    return 0 if rounds else 1


__all__ = ["add_parsers", "cmd_rescan", "cmd_plan_scan", "cmd_scan_until"]
