"""The report's program sections (issue 14): cycle time table, dry run written or refused, tool-axis verdict."""

from cadless.report.program import program_section, tool_axis_parts

CYCLE = {"total_s": 40.0, "contact_s": 22.9, "home_return_s": 6.2, "areas_s": {"center": 33.8},
         "segments": [{"segment": 0, "label": "center", "total_s": 33.8, "approach_s": 6.2, "touch_s": 4.2,
                       "contact_s": 22.9, "retract_s": 0.5, "contact_length_m": 0.457}],
         "definition": "estimated"}


def test_cycle_time_table_and_the_dry_run():
    page = "".join(program_section({"cycle_time": CYCLE, "dryrun": {
        "written": True, "file": "program-dryrun.script", "offset_m": 0.02, "speed_factor": 0.5,
        "max_speed_m_s": 0.1, "cycle_time_s": 77.8, "min_clearance_m": 0.017, "closest": "the tool to the workpiece"}}))
    assert "Program: cycle time and dry run" in page and "<td>0: center</td>" in page and "<td>22.9</td>" in page
    assert "program-dryrun.script" in page and "20 mm away from the surface" in page and "17.0 mm" in page
    assert program_section(None) == [] and program_section({"ok": False}) == []


def test_a_refused_dry_run_is_marked():
    page = "".join(program_section({"cycle_time": CYCLE, "dryrun": {
        "written": False, "file": None, "problem": "program-dryrun.script: segment 0 (center) brings the tool within "
                                                   "-5.8 mm of the workpiece"}}))
    assert "class='warn'><b>No dry run written:</b>" in page and "-5.8 mm of the workpiece" in page
    assert "export.dryrun: false" in "".join(program_section({"cycle_time": CYCLE, "dryrun": None}))


def test_tool_axis_verdict_is_marked():
    ta = {"tool_axis_error_m": {"min": 0.0, "mean": 0.004, "p95": 0.004, "max": 0.0041},
          "tool_angle_rad": {"mean": 0.02, "p95": 0.03, "max": 0.05},
          "verdict": {"ok": False, "problems": ["touch-stop: the path is off the true surface along the tool axis by "
                                                "up to 4.10 mm"], "max_tool_axis_error_m": 0.003,
                      "max_tool_angle_rad": 0.1745}}
    tc = {"path_s_m": [0.0, 0.002], "tool_axis_error_m": [0.004, 0.0041], "tool_angle_rad": [0.02, 0.05]}
    page = "".join(tool_axis_parts(ta, tc))
    assert "<b>FAILED:</b> touch-stop: the path is off" in page and "Error along the tool axis" in page
    assert "<td>4.100</td>" in page and tool_axis_parts({}, tc) == []
