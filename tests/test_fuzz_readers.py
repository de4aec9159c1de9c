"""Property-based tests (hypothesis) of the boundary readers: scan.json, job YAML,
trajectory.json and PNG images.

Whatever the input, a reader returns a valid object or raises the project's input error
(:class:`~cadless.errors.InputError`, one line); nothing else escapes (no ``KeyError``,
``TypeError``, ``RecursionError``, ``MemoryError``). What a reader accepts must also go
through the next step: a job saves to ``config.yaml`` and reads back, a trajectory exports or
is refused by the safety limits, a scan's frames decode or fail with a named error.
"""

from __future__ import annotations

import copy
import json
import os
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cadless.config import RunConfig, job_from_dict, run_config_from_dict
from cadless.errors import CadlessError, InputError
from cadless.plausibility import PlausibilityConfig, check_scan
from cadless.safeio import parse_yaml
from cadless.scan.folder import CameraIntrinsics, ScanWriter, load_frame, read_scan

# The suite (CI) runs a fixed, derandomized set of examples so that a landing never depends on
# luck; `make fuzz` (CADLESS_FUZZ_EXAMPLES=N) explores new random inputs to find new bugs.
_EXPLORE = int(os.environ.get("CADLESS_FUZZ_EXAMPLES", "0"))
SETTINGS = settings(max_examples=_EXPLORE or 120, derandomize=not _EXPLORE, database=None, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])
CAMERA = CameraIntrinsics(width=24, height=16, fx=17.0, fy=17.0, cx=11.5, cy=7.5, depth_scale=1000.0,
                          model="test")

# JSON values of every kind, including the awkward ones (NaN, huge, nested, unicode).
SCALARS = (st.none() | st.booleans() | st.integers(-10**20, 10**20) | st.floats(allow_nan=True, allow_infinity=True)
           | st.text(max_size=12) | st.sampled_from(["../x", "/etc/passwd", "a\x00b", "color/000000.png", ""]))
JSON = st.recursive(SCALARS, lambda kids: st.lists(kids, max_size=5) | st.dictionaries(st.text(max_size=8), kids,
                                                                                          max_size=5), max_leaves=20)


def _one_line(exc: BaseException) -> None:
    assert "\n" not in str(exc) and len(str(exc)) < 2000, str(exc)[:300]


def _paths(doc, prefix=()):
    """Every (path, value) in a nested JSON document."""
    yield prefix, doc
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _paths(v, prefix + (i,))


def _set(doc, path, value):
    if not path:
        return value
    node = doc
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    return doc


def _delete(doc, path):
    if not path:
        return {}
    node = doc
    for k in path[:-1]:
        node = node[k]
    del node[path[-1]]
    return doc


@st.composite
def mutated(draw, base):
    """``base`` with 1-3 random edits: a value replaced, a key deleted, a list item duplicated."""
    doc = copy.deepcopy(base)
    for _ in range(draw(st.integers(1, 3))):
        paths = [p for p, _ in _paths(doc)]
        path = draw(st.sampled_from(paths))
        op = draw(st.sampled_from(["replace", "delete", "scale", "duplicate"]))
        try:
            node = doc
            for k in path:
                node = node[k]
        except (KeyError, IndexError, TypeError):
            continue
        if op == "delete" and path:
            doc = _delete(doc, path)
        elif op == "scale" and isinstance(node, (int, float)) and not isinstance(node, bool):
            doc = _set(doc, path, node * draw(st.sampled_from([-1, 0, 1e-3, 0.1, 10, 1e3, 1e9])))
        elif op == "duplicate" and isinstance(node, list) and node:
            doc = _set(doc, path, node + node[:1] * draw(st.integers(1, 3)))
        else:
            doc = _set(doc, path, draw(JSON))
    return doc


# ------------------------------------------------------------------------------ scan.json


@pytest.fixture(scope="module")
def scan_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("fuzz") / "scan"
    rng = np.random.default_rng(0)
    with ScanWriter(out, CAMERA, np.eye(4)) as w:
        for i in range(2):
            f2b = np.eye(4)
            f2b[:3, 3] = [0.1 * i, -0.4, 0.5]
            w.add_frame(rng.integers(0, 255, (16, 24, 3), dtype=np.uint8),
                        rng.integers(400, 600, (16, 24), dtype=np.uint16), time_s=float(i), flange2base=f2b)
    return out


@SETTINGS
@given(data=st.data())
def test_scan_json_reader_accepts_or_names_the_problem(scan_dir, data):
    base = json.loads((scan_dir / "scan.json").read_text())
    doc = data.draw(mutated(base))
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "scan"
        root.mkdir()
        for sub in ("color", "depth"):
            (root / sub).symlink_to(scan_dir / sub)
        try:
            text = json.dumps(doc, allow_nan=True)
        except (ValueError, TypeError):
            return
        (root / "scan.json").write_text(text)
        try:
            scan = read_scan(root)
        except InputError as exc:
            _one_line(exc)
            return
        check_scan(scan, PlausibilityConfig())  # plausibility of whatever was accepted: no crash
        for i in range(min(len(scan.frames), 3)):
            try:
                color, depth = load_frame(scan, i)
            except InputError as exc:
                _one_line(exc)
                continue
            assert color.shape[:2] == depth.shape == (scan.camera.height, scan.camera.width)


# ------------------------------------------------------------------------------ job YAML

BAD_VALUES = (st.integers(-10**6, 10**6) | st.floats(allow_nan=True, allow_infinity=True)
              | st.sampled_from([0, 0.001, 1e9, -5, "5", None, True, [], {}, [1, 2], [1, 2, 3]]))
GOOD_VALUES = {  # values a job may well carry, so that many drawn jobs are valid
    "size_mm": st.lists(st.floats(5, 200), min_size=2, max_size=2),
    "face": st.sampled_from(["top", "front", "left"]), "rgb": st.lists(st.integers(0, 255), min_size=3, max_size=3),
    "min_mm": st.just([-50, -520, 0]), "max_mm": st.just([50, -420, 100]), "label": st.text(max_size=10),
    "pattern": st.sampled_from(["zigzag", "spot"]), "max_waypoints": st.integers(2, 5000),
    "tcp_mm": st.lists(st.floats(0, 200), min_size=3, max_size=3).filter(lambda v: 10 <= np.linalg.norm(v) <= 500),
    "tcp_rotvec_deg": st.lists(st.floats(-90, 90), min_size=3, max_size=3),
    "cog_mm": st.lists(st.floats(-50, 50), min_size=3, max_size=3),
    "workspace_mm": st.just({"min_mm": [-800, -800, -40], "max_mm": [800, 800, 800]}),
}


def _value(key):
    good = GOOD_VALUES.get(key, st.floats(0.5, 40) | st.integers(1, 40))
    return st.one_of(good, good, good, BAD_VALUES)


SECTION_KEYS = {
    "area": ["mode", "size_mm", "face", "rgb", "tolerance", "min_mm", "max_mm", "angle_deg", "radius_mm",
             "min_length_mm", "label", "top_tolerance_deg"],
    "path": ["pattern", "stepover_mm", "point_spacing_mm", "approach_mm", "max_waypoints", "margin_mm", "angle_deg"],
    "process": ["speed_mm_s", "force_n", "approach_speed_mm_s", "retract_speed_mm_s", "travel_speed_mm_s"],
    "tool": ["tcp_mm", "tcp_rotvec_deg", "payload_kg", "cog_mm"],
    "limits": ["max_force_n", "max_speed_mm_s", "max_approach_speed_mm_s", "max_deviation_mm", "workspace_mm",
               "max_travel_speed_mm_s", "max_accel_mm_s2", "min_clearance_mm"],
}
MODES = st.sampled_from(["center", "face", "edges", "color", "box", "spot", 3])


@st.composite
def job_docs(draw):
    doc = {}
    for section, keys in SECTION_KEYS.items():
        if draw(st.booleans()):
            sec = {k: draw(_value(k)) for k in draw(st.lists(st.sampled_from(keys), max_size=3, unique=True))}
            if section == "area" and draw(st.booleans()):
                sec["mode"] = draw(MODES)
            doc[section] = sec
    if draw(st.booleans()):
        lo = draw(st.lists(st.floats(-500, 500), min_size=3, max_size=3) | st.lists(BAD_VALUES, max_size=4))
        size = draw(st.lists(st.floats(1, 500), min_size=3, max_size=3))
        hi = [a + b for a, b in zip(lo, size)] if all(isinstance(v, float) for v in lo) else draw(JSON)
        doc["cell"] = {"working_area": {"min_mm": lo, "max_mm": hi}}
    if draw(st.integers(0, 4)) == 0:
        doc["areas"] = draw(st.lists(st.fixed_dictionaries({"mode": MODES}), max_size=3)) or draw(JSON)
    if draw(st.integers(0, 6)) == 0:
        doc[draw(st.text(max_size=5))] = draw(JSON)
    return doc


def _check_job(doc):
    try:
        job = job_from_dict(doc)
    except InputError as exc:
        _one_line(exc)
        return
    cfg = RunConfig(job=job)
    back = run_config_from_dict(parse_yaml(cfg.to_yaml()))  # the saved config.yaml reads back
    assert back.job.to_yaml_dict() == job.to_yaml_dict()


@SETTINGS
@given(doc=job_docs())
def test_job_reader_accepts_or_names_the_field(doc):
    _check_job(doc)


@SETTINGS
@given(text=st.text(alphabet="[]{}:,-&*!|>'\"#%@` \n\tabc01.e", max_size=200))
def test_yaml_loader_never_crashes(text):
    try:
        doc = parse_yaml(text, "job")
    except InputError as exc:
        _one_line(exc)
        return
    _check_job(doc)


def test_yaml_loader_refuses_aliases_and_deep_nesting():
    with pytest.raises(InputError, match="aliases"):
        parse_yaml("a: &x [1]\nb: *x\n")
    with pytest.raises(InputError, match="nested deeper"):
        parse_yaml("a: " + "[" * 40 + "]" * 40)
    assert parse_yaml("a: " + "[" * 30 + "]" * 30)["a"]


# ------------------------------------------------------------------------------ trajectory.json


def _trajectory_doc():
    from cadless.toolpath.types import ToolPath
    from cadless.trajectory import APPROACH, CONTACT, RETRACT, Trajectory, trajectory_to_json

    p = np.array([[0, -0.47, 0.06], [0, -0.47, 0.04], [0.002, -0.47, 0.04], [0.002, -0.47, 0.06]])
    rot = np.tile(np.diag([1.0, -1.0, -1.0]), (4, 1, 1))
    seg = ToolPath(p, np.tile([0, 0, 1.0], (4, 1)), np.array([0.1, 0.005, 0.02, 0.05]), np.array([0, 10, 10, 0.0]),
                   np.array([APPROACH, CONTACT, CONTACT, RETRACT], np.int8), rot)
    return json.loads(trajectory_to_json(Trajectory.from_passes([seg], np.eye(4) @ np.diag([1, 1, 1, 1.0]))))


TRAJ = _trajectory_doc()


@SETTINGS
@given(doc=mutated(TRAJ))
def test_trajectory_readers_accept_or_name_the_field(doc):
    from cadless.robot.exporters import ExportContext, export
    from cadless.trajectory import read_trajectory
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "trajectory.json"
        try:
            path.write_text(json.dumps(doc, allow_nan=True))
        except (ValueError, TypeError):
            return
        try:
            traj = read_trajectory(path)
        except InputError as exc:
            _one_line(exc)
            return
        try:
            export(traj, tmp, ctx=ExportContext())  # accepted by the limits and the lint, or refused
        except CadlessError as exc:
            _one_line(exc)


@pytest.mark.parametrize("segment", [[], {}, "0", None, True, 1.5])
def test_trajectory_summary_with_a_malformed_segment_number_is_ignored(tmp_path, segment):
    """CI found it: a ``segments`` summary entry whose ``segment`` is a list raised TypeError."""
    from cadless.trajectory import read_trajectory
    doc = _trajectory_doc()
    doc["segments"] = [{"segment": segment, "label": "x", "waypoints": 4}]
    (tmp_path / "t.json").write_text(json.dumps(doc))
    assert read_trajectory(tmp_path / "t.json").labels == ("",)


# ------------------------------------------------------------------------------ PNG


@pytest.fixture(scope="module")
def png_bytes(scan_dir):
    return (scan_dir / "color" / "000000.png").read_bytes(), (scan_dir / "depth" / "000000.png").read_bytes()


@st.composite
def png_mutations(draw, data):
    b = bytearray(data)
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["flip", "truncate", "header", "insert"]))
        if op == "flip" and b:
            i = draw(st.integers(0, len(b) - 1))
            b[i] ^= 1 << draw(st.integers(0, 7))
        elif op == "truncate":
            b = b[:draw(st.integers(0, len(b)))]
        elif op == "header" and len(b) >= 26:
            i = draw(st.integers(16, 25))   # width, height, bit depth, colour type
            b[i] = draw(st.integers(0, 255))
        else:
            i = draw(st.integers(0, len(b)))
            b[i:i] = draw(st.binary(max_size=16))
    return bytes(b)


@SETTINGS
@given(data=st.data(), which=st.sampled_from(["color", "depth"]))
def test_png_readers_decode_or_name_the_image(scan_dir, png_bytes, data, which):
    blob = data.draw(png_mutations(png_bytes[0 if which == "color" else 1]))
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "scan"
        root.mkdir()
        for sub in ("color", "depth"):
            (root / sub).mkdir()
            for f in (scan_dir / sub).iterdir():
                (root / sub / f.name).write_bytes(f.read_bytes())
        (root / which / "000000.png").write_bytes(blob)
        (root / "scan.json").write_text((scan_dir / "scan.json").read_text())
        try:
            scan = read_scan(root)
            color, depth = load_frame(scan, 0)
        except InputError as exc:
            _one_line(exc)
            return
        assert color.dtype == np.uint8 and depth.dtype == np.uint16 and depth.shape == (16, 24)
