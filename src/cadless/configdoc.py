"""Documentation of every key of ``config.yaml``, from the config dataclasses' own docstrings.

Each stage documents its options where it defines them (the numpydoc ``Attributes``
section of its frozen config dataclass). This module walks :class:`~cadless.config.RunConfig`
and collects, per dotted key (``fusion.voxel_size_m``), the type and unit line and the text,
plus the default. ``docs/config.md`` is generated from it, and the report links each key of
its configuration dump to the same text::

    python -m cadless.configdoc > docs/config.md   # a test checks that the file is current
"""

from __future__ import annotations

import dataclasses
import inspect
import re
import typing
from dataclasses import dataclass
from typing import Any

#: Keys of RunConfig itself (its docstring has no Attributes section of its own).
RUN_KEYS = {
    "poses": ("str", "Camera pose source: auto, robot, odometry or hybrid (docs/poses.md); `--poses`."),
    "seed": ("int", "Seed of the random generators (RANSAC, subsampling): the same seed gives the same run; "
                    "`--seed`."),
    "load_threads": ("int", "Threads decoding the scan's PNG images while the pipeline starts."),
    "job": ("mapping, job-file units (mm, mm/s, N)", "The job: areas, path, process, tool, limits, cell "
                                                     "(docs/jobs.md); `--job`."),
}
#: Keys whose dataclass lists them without a text (read from the code that uses them).
SUPPLEMENT = {
    "odometry.loop_max_deg": "Loop closure: a keyframe is linked only to earlier keyframes whose camera orientation "
                             "differs by at most this many degrees (their views can overlap).",
    "odometry.loop_edges_per_keyframe": "Loop closure: at most this many such links per keyframe, the most similar "
                                        "orientations first.",
    "hybrid.calibration.max_pairs": "At most this many overlapping view pairs enter the calibration (the most "
                                    "overlapping first, each view in at least one pair where possible).",
    "hybrid.calibration.gate_sigmas": "After the first iteration the association gate is this many robust residual "
                                      "scales (not below gate_min_m).",
    "hybrid.calibration.estimate_depth_scale": "Estimate the camera's depth scale with the hand-eye (false: keep "
                                               "the scan's).",
    # cadless.plausibility (docs/safety.md): the thresholds of the checks of its module docstring
    "plausibility.max_hand_eye_translation_m": "hand-eye check: largest plausible cam2flange translation, metres "
                                                "(a D415 sits centimetres from the flange).",
    "plausibility.fov_range_deg": "intrinsics check: plausible field of view of any camera, degrees [min, max].",
    "plausibility.aspect_range": "intrinsics check: plausible fx/fy (square pixels are 1).",
    "plausibility.d415_vfov_deg": "intrinsics check: the D415 colour camera's vertical field of view, degrees.",
    "plausibility.d415_vfov_tolerance_deg": "intrinsics check: allowed deviation from d415_vfov_deg, degrees.",
    "plausibility.d415_aspect_range": "intrinsics check: plausible fx/fy of a D415.",
    "plausibility.principal_point_offset": "intrinsics check: largest principal-point offset from the image "
                                           "centre, as a fraction of the image size.",
    "plausibility.d415_principal_point_offset": "intrinsics check: the same for a D415 (factory calibrations are "
                                                "within about 1 %).",
    "plausibility.same_pose_translation_m": "static-poses check: two frames closer than this (and "
                                            "same_pose_rotation_deg) have the same pose, metres.",
    "plausibility.same_pose_rotation_deg": "static-poses check: the rotation of 'the same pose', degrees.",
    "plausibility.view_min_disagreement_m": "view-agreement check: the refusal threshold is at least this, metres.",
    "plausibility.view_noise_factor": "view-agreement check: the threshold is this x sqrt(2) x the sensor's depth "
                                      "noise (when above view_min_disagreement_m).",
    "plausibility.view_noise_factor_unknown_sensor": "view-agreement check: the factor for a sensor without a noise "
                                                     "model of its own.",
    "plausibility.view_samples": "view-agreement check: depth samples per view.",
    "plausibility.view_max_views": "view-agreement check: at most this many views are compared.",
    "plausibility.odometry_drift_min_m": "odometry-drift check: image-only poses of a robot scan more than "
                                         "this (or the path fraction below) RMS from the robot's are refused "
                                         "when the robot's agree with the views, metres.",
    "plausibility.odometry_drift_path_fraction": "odometry-drift check: the translation limit as a share of "
                                                 "the camera's path (the odometry's 1 % ATE target).",
    "plausibility.odometry_drift_rotation_deg": "odometry-drift check: the RMS rotation limit, degrees.",
    "plausibility.max_table_tilt_deg": "table-tilt check: largest tilt of the fitted table from base z, degrees.",
    "plausibility.below_table_m": "below-table check: a contact waypoint further below the table plane is "
                                  "refused, metres.",
}
#: Job sections (documented in docs/jobs.md).
JOB_KEYS = {
    "job.area": "One area to work (mode and its keys); docs/jobs.md.",
    "job.areas": "Several areas in execution order, each with its own path and process; docs/jobs.md.",
    "job.path": "Path pattern and spacing: pattern, stepover_mm, point_spacing_mm, ...; docs/jobs.md.",
    "job.process": "Speed and force: speed_mm_s, force_n, approach/retract/travel speeds; docs/jobs.md.",
    "job.tool": "TCP offset, payload and centre of gravity; docs/jobs.md.",
    "job.limits": "Safety limits raised explicitly; docs/jobs.md and docs/planning.md.",
    "job.cell": "The cell: cell.working_area in base-frame millimetres; docs/jobs.md.",
}


@dataclass(frozen=True)
class KeyDoc:
    """One documented key: dotted name, owning dataclass, type/unit line, text, default."""

    key: str
    owner: str
    kind: str
    text: str
    default: Any


def attribute_docs(cls: type) -> dict[str, tuple[str, str]]:
    """``name -> (type line, text)`` from a class's numpydoc ``Attributes`` section."""
    doc = inspect.getdoc(cls) or ""
    m = re.search(r"^Attributes\n-+\n(.*?)(?=\n\S[^\n]*\n-+\n|\Z)", doc, re.S | re.M)
    out: dict[str, list[str]] = {}
    names: list[str] = []
    for line in (m.group(1).splitlines() if m else []):
        if line and not line[0].isspace():
            head, _, kind = line.partition(" : ")
            names = [n.strip() for n in head.split(",")]
            for n in names:
                out[n] = [kind.strip(), ""]
        elif names and line.strip():
            for n in names:
                out[n][1] = (out[n][1] + " " + line.strip()).strip()
    return {k: (v[0], v[1]) for k, v in out.items()}


def config_keys() -> list[KeyDoc]:
    """Every key of ``config.yaml`` in file order (the job's sections last)."""
    from cadless.config import RunConfig  # start-up: imports every stage's options

    out: list[KeyDoc] = []
    _walk(RunConfig, RunConfig(), "", out)
    out += [KeyDoc(k, "Job", "mapping", v, None) for k, v in JOB_KEYS.items()]
    return out


def _walk(cls: type, value: Any, prefix: str, out: list[KeyDoc]) -> None:
    docs = attribute_docs(cls)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        key, sub = prefix + f.name, getattr(value, f.name)
        if dataclasses.is_dataclass(hints[f.name]) and f.name != "job":
            _walk(hints[f.name], sub, key + ".", out)
            continue
        kind, text = docs.get(f.name, RUN_KEYS.get(key, ("", "")))
        text = text or SUPPLEMENT.get(key, "")
        default = None if f.name == "job" else (list(sub) if isinstance(sub, tuple) else sub)
        out.append(KeyDoc(key, cls.__name__, kind, text, default))


def docs_by_key() -> dict[str, KeyDoc]:
    return {k.key: k for k in config_keys()}


def markdown() -> str:
    """``docs/config.md``."""
    lines = ["# config.yaml: every key", "",
             "Every run writes the configuration that produced it to `OUT/config.yaml` (SI units; the "
             "job section in millimetres as in job files); `cadless run SCAN --out OUT2 --config "
             "OUT/config.yaml` reproduces it. This page is generated from the config dataclasses' "
             "docstrings (`python -m cadless.configdoc > docs/config.md`); the report's configuration "
             "section links each key to the same text.", ""]
    section = None
    for k in config_keys():
        top = k.key.split(".")[0] if "." in k.key else "run"
        if top != section:
            section = top
            lines += ["", f"## {section}", "", "| key | type, unit | default | meaning |", "|---|---|---|---|"]
        default = "" if k.default is None and k.owner == "Job" else f"`{k.default}`"
        lines.append(f"| `{k.key}` | {k.kind} | {default} | {k.text.replace('|', '/')} |")
    return "\n".join(lines).replace("\n\n\n", "\n\n") + "\n"


if __name__ == "__main__":  # pragma: no cover - the docs generator
    import sys

    sys.stdout.write(markdown())
