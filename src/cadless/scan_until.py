"""``cadless scan-until``: scan, find the gaps, rescan, until the part is covered (simulator).

Round 0 simulates a first scan (``--first-views`` views of the chosen path) and runs it
(``cadless run``: the gap analysis included). Each next round asks ``cadless rescan`` for
up to ``--views-per-round`` views (never more than ``--max-views`` extra views in all),
simulates that plan with the same seed (the same cell: part, calibration error), merges
every scan so far (:func:`cadless.scan.merge.merge_scans`) and runs again. It stops when
the run's coverage estimate (``gaps.json`` ``totals.coverage_estimate``: the share of the
workpiece surface next to seen space) reaches ``--coverage``, when the view budget is
spent, or when no reachable view would add anything (the rescan's reason is printed).
Every round's scan and run stay in ``DIR/scanN`` and ``DIR/runN``.
"""

from __future__ import annotations

import logging
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from cadless.errors import InputError, StageError
from cadless.config import RunConfig, load_job
from cadless.pipeline import run
from cadless.rescan import rescan
from cadless.scan.folder import read_scan
from cadless.scan.merge import merge_scans
from cadless.scan.sim_options import SimOptions
from cadless.scan.sim_options import sim_config_from_options
from cadless.scan.simulate import simulate

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class UntilConfig:
    """The loop's budget and goal.

    Attributes
    ----------
    coverage : float
        Stop at this coverage estimate (a share, 0-1).
    max_views : int
        Extra views in all, at most.
    views_per_round : int
    """

    coverage: float = 0.99
    max_views: int = 6
    views_per_round: int = 3

    def check(self) -> UntilConfig:
        if not 0.0 < self.coverage <= 1.0:
            raise InputError(f"--coverage: expected a share in (0, 1], got {self.coverage!r}")
        if self.max_views < 0 or self.views_per_round < 1:
            raise InputError(f"--max-views >= 0 and --views-per-round >= 1 expected, got {self.max_views!r} / "
                             f"{self.views_per_round!r}")
        return self


@dataclass(frozen=True)
class Round:
    """One round: views so far, the run's coverage estimate, acquisition time in all, and why it stopped."""

    index: int
    views: int
    coverage_estimate: float
    acquisition_time_s: float
    run: Path
    stop: str | None = None


def _run(scans: list[Path], out: Path, run_cfg: Any) -> dict[str, Any]:
    merged = merge_scans([read_scan(s) for s in scans])
    return run(merged, out, run_cfg, overwrite=True).metrics


def _line(r: Round, prev: Round | None) -> str:
    gain = "" if prev is None else f" (+{100 * (r.coverage_estimate - prev.coverage_estimate):.1f})"
    return (f"round {r.index}: {r.views} views, coverage estimate {100 * r.coverage_estimate:.1f} %{gain}, "
            f"acquisition {r.acquisition_time_s:.1f} s in all; {r.run}" + (f"; stop: {r.stop}" if r.stop else ""))


def scan_until(out: str | os.PathLike, sim: Any, cfg: UntilConfig, run_cfg: Any,
               echo: Callable[[str], None] = log.info) -> list[Round]:
    """The loop of the module docstring.

    Parameters
    ----------
    out : path
        An empty or new folder.
    sim : SimOptions
        The first scan's simulator options (its ``views``, ``path`` and ``seed`` included).
    cfg : UntilConfig
    run_cfg : RunConfig
    echo : callable
        Gets one line per round.
    """
    cfg = cfg.check()
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    simulate(folder / "scan0", sim_config_from_options(sim), progress=False)
    scans = [folder / "scan0"]
    m = _run(scans, folder / "run0", run_cfg)
    rounds = [Round(0, m["frames"], (m.get("gaps") or {}).get("coverage_estimate", 0.0),
                    float(m.get("acquisition_time_s") or 0.0), folder / "run0")]
    used = 0
    while True:
        last = rounds[-1]
        stop = None
        if last.coverage_estimate >= cfg.coverage:
            stop = f"coverage estimate {100 * last.coverage_estimate:.1f} % >= {100 * cfg.coverage:g} %"
        elif used >= cfg.max_views:
            stop = f"{cfg.max_views} extra views (--max-views) used"
        plan = None
        if stop is None:
            try:
                plan = rescan(last.run, min(cfg.views_per_round, cfg.max_views - used), run_cfg.job,
                              overwrite=True)
            except StageError as exc:
                stop = str(exc)
        if stop is not None:
            rounds[-1] = replace(last, stop=stop)
            echo(_line(rounds[-1], rounds[-2] if len(rounds) > 1 else None))
            return rounds
        echo(_line(last, rounds[-2] if len(rounds) > 1 else None))
        k = len(rounds)
        no_path = {f: None for f in ("views", "path", "calibration_views")}
        simulate(folder / f"scan{k}", sim_config_from_options(replace(sim, **no_path, plan=str(plan.path))),
                 progress=False)
        scans.append(folder / f"scan{k}")
        used += len(plan.proposal.views)
        m = _run(scans, folder / f"run{k}", run_cfg)
        rounds.append(Round(k, m["frames"], (m.get("gaps") or {}).get("coverage_estimate", 0.0),
                            float(m.get("acquisition_time_s") or 0.0), folder / f"run{k}"))


def scan_until_from_options(args: Any, echo: Callable[[str], None]) -> list[Round]:
    """Backend of ``cadless scan-until`` (options as parsed by :mod:`cadless.cli_rescan`)."""
    folder = Path(args.out)
    if folder.exists() and any(folder.iterdir()):
        if not args.overwrite:
            raise InputError(f"{folder}: exists and is not empty; pass --overwrite to replace it")
        shutil.rmtree(folder)
    sim = SimOptions(workpiece=args.workpiece, preset=args.preset, views=args.first_views, path=args.path,
                     position_mm=args.position_mm, yaw_deg=args.yaw_deg, image_scale=args.image_scale,
                     seed=args.seed)
    run_cfg = RunConfig(seed=args.seed)
    if args.job:
        run_cfg = replace(run_cfg, job=load_job(args.job))
    return scan_until(folder, sim, UntilConfig(args.coverage, args.max_views, args.views_per_round), run_cfg, echo)
