"""Scan plans (contracts section 6): a list of robot flange poses to take views from.

``cadless simulate OUT --plan PLAN.json`` renders a plan's views; ``cadless rescan`` and
the path planners write plans. Format::

    {"format": "cadless-scan-plan", "version": 1, "frame": "base",
     "cam2flange": [[4x4]],
     "views": [{"flange2base": [[4x4]], "joints_rad": [6 floats],
                "expected_gain_m2": 0.0, "reason": "hole on the left face"}]}

A view needs ``flange2base`` or ``joints_rad`` (then ``flange2base`` is the UR5e's forward
kinematics); with both they must agree within :data:`FK_TOLERANCE_M` /
:data:`FK_TOLERANCE_RAD`. ``cam2flange`` is optional. Every error is one line naming the
file, the view and the field.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cadless.errors import InputError
from cadless.geometry import check_transform, invert_transform, rotation_angle_rad
from cadless.jsonio import read_json
from cadless.outdir import write_atomic
from cadless.robot.kinematics import UR5E

PLAN_FORMAT = "cadless-scan-plan"
PLAN_VERSION = 1
#: Largest accepted disagreement between a view's ``flange2base`` and the forward
#: kinematics of its ``joints_rad`` (metres, radians).
FK_TOLERANCE_M = 0.001
FK_TOLERANCE_RAD = math.radians(0.1)


@dataclass(frozen=True, eq=False)
class PlanView:
    """One view of a scan plan.

    Attributes
    ----------
    flange2base : (4, 4) float64
    joints_rad : (6,) float64 or None, radians
    expected_gain_m2 : float or None
        Surface area the view is expected to add, m^2.
    reason : str or None
    """

    flange2base: np.ndarray
    joints_rad: np.ndarray | None = None
    expected_gain_m2: float | None = None
    reason: str | None = None


@dataclass(frozen=True, eq=False)
class ScanPlan:
    """A scan plan: views in capture order and the hand-eye they were planned with."""

    views: tuple[PlanView, ...]
    cam2flange: np.ndarray | None = None

    def to_json(self) -> dict[str, Any]:
        """The plan as a contracts-section-6 document."""
        doc: dict[str, Any] = {"format": PLAN_FORMAT, "version": PLAN_VERSION, "frame": "base"}
        if self.cam2flange is not None:
            doc["cam2flange"] = np.asarray(self.cam2flange).tolist()
        views = []
        for v in self.views:
            d: dict[str, Any] = {"flange2base": np.asarray(v.flange2base).tolist()}
            if v.joints_rad is not None:
                d["joints_rad"] = [float(q) for q in v.joints_rad]
            if v.expected_gain_m2 is not None:
                d["expected_gain_m2"] = float(v.expected_gain_m2)
            if v.reason is not None:
                d["reason"] = v.reason
            views.append(d)
        doc["views"] = views
        return doc


def _joints(value: Any, where: str) -> np.ndarray:
    try:
        q = np.asarray([float(v) for v in value], dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{where}: expected 6 numbers (radians), got {value!r}") from None
    if q.shape != (6,) or not np.all(np.isfinite(q)):
        raise InputError(f"{where}: expected 6 finite numbers (radians), got {value!r}")
    return q


def _view(d: Any, where: str) -> PlanView:
    if not isinstance(d, dict):
        raise InputError(f"{where}: expected an object with flange2base or joints_rad")
    if "flange2base" not in d and "joints_rad" not in d:
        raise InputError(f"{where}: needs flange2base (4x4) or joints_rad (6 numbers)")
    joints = _joints(d["joints_rad"], f"{where}.joints_rad") if d.get("joints_rad") is not None else None
    fk = None if joints is None else UR5E.forward(joints)
    if d.get("flange2base") is not None:
        try:
            f2b = check_transform(d["flange2base"], f"{where}.flange2base")
        except InputError as exc:
            raise InputError(str(exc)) from None
        if fk is not None:
            dt = float(np.linalg.norm(fk[:3, 3] - f2b[:3, 3]))
            da = rotation_angle_rad(fk[:3, :3], f2b[:3, :3])
            if dt > FK_TOLERANCE_M or da > FK_TOLERANCE_RAD:
                raise InputError(f"{where}: flange2base and joints_rad disagree by {dt * 1e3:.2f} mm / "
                                 f"{math.degrees(da):.3f} deg (UR5e forward kinematics; tolerance "
                                 f"{FK_TOLERANCE_M * 1e3:g} mm / {math.degrees(FK_TOLERANCE_RAD):g} deg)")
    else:
        f2b = fk
    gain = d.get("expected_gain_m2")
    if gain is not None and (isinstance(gain, bool) or not isinstance(gain, (int, float)) or not math.isfinite(gain)):
        raise InputError(f"{where}.expected_gain_m2: expected a number, got {gain!r}")
    reason = d.get("reason")
    if reason is not None and not isinstance(reason, str):
        raise InputError(f"{where}.reason: expected a string, got {reason!r}")
    return PlanView(np.asarray(f2b, dtype=np.float64), joints, None if gain is None else float(gain), reason)


def scan_plan_from_dict(doc: Any, where: str = "scan plan") -> ScanPlan:
    """Validate a parsed scan plan (see the module docstring).

    Raises
    ------
    InputError
        Naming ``where``, the view and the field.
    """
    if not isinstance(doc, dict):
        raise InputError(f"{where}: expected a JSON object")
    if doc.get("format") != PLAN_FORMAT:
        raise InputError(f"{where} format: expected {PLAN_FORMAT!r}, got {doc.get('format')!r}")
    if doc.get("version") != PLAN_VERSION:
        raise InputError(f"{where} version: unsupported version {doc.get('version')!r} (expected {PLAN_VERSION})")
    if doc.get("frame", "base") != "base":
        raise InputError(f"{where} frame: expected 'base' (the robot base frame), got {doc.get('frame')!r}")
    cam2flange = None
    if doc.get("cam2flange") is not None:
        cam2flange = check_transform(doc["cam2flange"], f"{where} cam2flange")
    views = doc.get("views")
    if not isinstance(views, list) or not views:
        raise InputError(f"{where} views: expected a non-empty list of views")
    return ScanPlan(tuple(_view(v, f"{where} views[{i}]") for i, v in enumerate(views)), cam2flange)


def read_scan_plan(path: str | os.PathLike) -> ScanPlan:
    """Read and validate a scan plan file.

    Raises
    ------
    InputError
        Missing or unreadable file, invalid JSON, or an invalid field (one line naming the
        file, the view and the field).
    """
    p = Path(path)
    return scan_plan_from_dict(read_json(p, "scan plan file not found"), str(p))


def write_scan_plan(path: str | os.PathLike, plan: ScanPlan) -> Path:
    """Write ``plan`` as JSON (atomically: a temporary file renamed into place)."""
    return write_atomic(path, json.dumps(plan.to_json(), indent=1))


def cam2base_of(plan: ScanPlan, cam2flange: np.ndarray) -> np.ndarray:
    """(N, 4, 4) camera poses of the plan's views with a hand-eye ``cam2flange``."""
    c2f = check_transform(cam2flange, "cam2flange")
    return np.array([v.flange2base @ c2f for v in plan.views])


def flange_of(cam2base: np.ndarray, cam2flange: np.ndarray) -> np.ndarray:
    """(N, 4, 4) flange poses that put the camera at ``cam2base`` with ``cam2flange``."""
    return np.asarray(cam2base) @ invert_transform(cam2flange)
