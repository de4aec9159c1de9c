"""The job file's planning sections: millimetres at the boundary, SI inside, one-line errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from cadless.config import RunConfig, job_from_dict, run_config_from_dict
from cadless.errors import ConfigError
from cadless.toolpath.job import parse_area, parse_tool


def test_units_are_converted_once_at_the_boundary():
    job = job_from_dict({"area": {"mode": "center", "size_mm": [50, 30], "angle_deg": 90},
                         "path": {"stepover_mm": 4, "point_spacing_mm": 1.5, "approach_mm": 15},
                         "process": {"speed_mm_s": 25, "force_n": 8, "approach_speed_mm_s": 4},
                         "tool": {"tcp_mm": [0, 10, 120], "tcp_rotvec_deg": [0, 0, 90], "payload_kg": 1.2}})
    (aj,) = job.plan_job().areas
    assert aj.area.size_m == pytest.approx((0.05, 0.03)) and aj.area.angle_rad == pytest.approx(math.pi / 2)
    assert aj.path.stepover_m == pytest.approx(0.004) and aj.path.point_spacing_m == pytest.approx(0.0015)
    assert aj.path.approach_m == pytest.approx(0.015)
    assert aj.process.speed_m_s == pytest.approx(0.025) and aj.process.approach_speed_m_s == pytest.approx(0.004)
    tool = job.plan_job().tool
    np.testing.assert_allclose(tool.tcp2flange[:3, 3], [0, 0.01, 0.12])
    np.testing.assert_allclose(tool.tcp2flange[:3, 0], [0, 1, 0], atol=1e-12)
    assert tool.payload_kg == 1.2


def test_several_areas_with_their_own_process():
    job = job_from_dict({"areas": [{"mode": "face", "face": "left"},
                                   {"mode": "color", "rgb": [200, 30, 30], "process": {"force_n": 4}}],
                         "process": {"force_n": 12}})
    a, b = job.plan_job().areas
    assert a.area.face == "left" and a.process.force_n == 12
    assert b.area.mode == "color" and b.process.force_n == 4 and b.area.tolerance == 20


def test_saved_config_keeps_the_planning_sections():
    job = job_from_dict({"areas": [{"mode": "edges"}], "tool": {"tcp_mm": [0, 0, 80]},
                         "limits": {"max_force_n": 40}, "process": {"force_n": 35}})
    cfg = RunConfig(job=job)
    back = run_config_from_dict(yaml.safe_load(cfg.to_yaml()))
    pj = back.job.plan_job()
    assert pj.areas[0].area.mode == "edges" and pj.limits.max_force_n == 40
    assert pj.tool.tcp2flange[2, 3] == pytest.approx(0.08) and pj.areas[0].process.force_n == 35


@pytest.mark.parametrize("doc, pattern", [
    ({"area": {"mode": "spot"}}, r"job area.mode: expected one of center, face, edges, color, box, polygon, region, polyline, got 'spot'"),
    ({"area": {"mode": "center", "size_mm": [60]}}, r"area.size_mm: expected 2 numbers"),
    ({"area": {"mode": "face", "size_mm": [60, 40]}}, r"area: unknown keys \['size_mm'\]"),
    ({"area": {"mode": "color"}}, r"area.rgb: color mode needs a reference colour"),
    ({"area": {"mode": "color", "rgb": [300, 0, 0]}}, r"area.rgb: expected 3 numbers in 0..255"),
    ({"area": {"mode": "box", "min_mm": [0, 0, 0]}}, r"box mode needs min_mm"),
    ({"process": {"speed_mm_s": -3}}, r"process.speed_mm_s: expected a number > 0"),
    ({"process": {"force": 3}}, r"process: unknown keys \['force'\]"),
    ({"areas": []}, r"areas: expected a non-empty list"),
    ({"areas": [{"mode": "face", "face": "up"}]}, r"areas\[0\].face: expected one of"),
    ({"tool": {"tcp_mm": [0, 0, 1000]}}, r"tool.tcp_mm: .*implausible"),
    ({"tooling": {}}, r"unknown keys \['tooling'\]"),
])
def test_bad_jobs_give_one_line_errors_naming_the_field(doc, pattern):
    with pytest.raises(ConfigError, match=pattern) as info:
        job_from_dict(doc)
    assert "\n" not in str(info.value)


def test_area_descriptions_for_messages():
    assert parse_area({"mode": "center"}).describe() == "center (size_mm [60.0, 40.0])"
    assert "tolerance 20" in parse_area({"mode": "color", "rgb": [1, 2, 3]}).describe()
    assert parse_tool(None).tcp2flange[2, 3] == pytest.approx(0.1)


def test_keep_out_boxes_of_the_job_reach_the_collision_check():
    """``cell.keep_out`` (issue 14): parsed, written back to config.yaml, and the planner keeps
    the robot out of them (a box over the top face: the centre job is refused naming it)."""
    from cadless.config import job_from_dict
    from cadless.pipeline import _cell_scene, plan_workpiece
    from synthetic_scenes import box_points

    doc = {"cell": {"keep_out": [{"min_mm": [-80, -540, 0], "max_mm": [80, -400, 1000]}]}}
    job = job_from_dict(doc)
    assert len(job.keep_out) == 1 and np.allclose(job.keep_out[0].min_m, [-0.08, -0.54, 0.0])
    assert job_from_dict(job.to_yaml_dict()).keep_out[0].max_m.tolist() == pytest.approx([0.08, -0.40, 1.0])
    wp = box_points()
    free = plan_workpiece(wp, job_from_dict({}).plan_job(), raise_errors=False, scene=_cell_scene(None, None, None))
    assert free.trajectory is not None
    blocked = plan_workpiece(wp, job.plan_job(), raise_errors=False, scene=_cell_scene(None, None, None, job.keep_out))
    assert blocked.trajectory is None and "keep-out box" in blocked.info["error"]


@pytest.mark.parametrize("cell, field", [({"keep_out": {"min_mm": [0, 0, 0]}}, "cell.keep_out"),
                                         ({"keep_out": [{"min_mm": [0, 0, 0]}]}, r"cell.keep_out\[0\]"),
                                         ({"keepout": []}, "unknown keys")])
def test_bad_keep_out_names_the_field(cell, field):
    from cadless.config import job_from_dict
    from cadless.errors import ConfigError
    with pytest.raises(ConfigError, match=field):
        job_from_dict({"cell": cell})


def test_the_pad_layer_is_read_from_the_tool_section():
    from cadless.errors import ConfigError
    from cadless.toolpath.job import parse_tool

    assert parse_tool({}).pad_m == pytest.approx(0.005)
    assert parse_tool({"pad_mm": 8}).pad_m == pytest.approx(0.008)
    with pytest.raises(ConfigError, match="tool.pad_mm"):
        parse_tool({"pad_mm": 100})            # as thick as the default tool is long
    with pytest.raises(ConfigError, match="tool.pad_mm"):
        parse_tool({"pad_mm": 0})
