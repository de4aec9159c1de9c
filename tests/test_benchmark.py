"""`cadless bench` in its small mode: the harness runs end to end (the full run is a benchmark)."""

from __future__ import annotations

import json

from cadless.benchmark import BenchOptions, check_targets, markdown
from cadless.cli import main


def test_quick_bench_runs_and_writes_its_tables(tmp_path, capsys):
    out = tmp_path / "bench"
    assert main(["bench", "--quick", "--out", str(out), "--only", "robot-8", "odometry-100"]) == 0
    result = json.loads((out / "bench.json").read_text())
    assert result["quick"] is True and [r["case"] for r in result["rows"]] == ["robot-8", "odometry-100"]
    odo = result["rows"][1]
    # load + fusion + extraction measured warm (a second run in one process), for robot
    # poses; the cold run's own span to the workpiece is kept beside it.
    r8 = result["rows"][0]
    assert 0 < r8["load_fusion_extraction_s"] < r8["process_s"] and 0 < r8["to_extraction_cold_s"] < r8["process_s"]
    assert odo["load_fusion_extraction_s"] is None
    assert odo["poses"] == "odometry" and odo["frames"] == 100 and odo["poses_info"]["skipped_frames"] == []
    for r in result["rows"]:
        assert r["process_s"] > 0 and r["peak_mb"] > 0 and r["acquisition_s"] > 0
        assert r["accuracy"]["to_cad"]["mean"] < 0.003      # quarter-size images
    doc = (out / "benchmarks.md").read_text()
    assert "Quick mode" in doc and "| odometry-100 | 100 |" in doc and "## Targets" in doc
    assert "odometry-100" in capsys.readouterr().out


def test_targets_and_markdown_from_rows():
    acc = {"to_cad": {"min": 0.0, "mean": 0.0012, "max": 0.004}, "from_cad": {"coverage_within_2mm": 0.95}}
    rows = [
        {"case": "robot-8 harsh", "table": "harsh", "poses": "robot", "frames": 8, "process_s": 1.0,
         "accuracy": {**acc, "to_cad": {"min": 0, "mean": 0.0012, "max": 0.003}}, "timings_s": {}},
        {"case": "hybrid-8 harsh", "table": "harsh", "poses": "hybrid", "frames": 8, "process_s": 2.0,
         "accuracy": {**acc, "to_cad": {"min": 0, "mean": 0.0004, "max": 0.002}}, "timings_s": {},
         "hand_eye": {"estimated_error_m_deg": [0.0002, 0.05], "injected_m_deg": [0.0008, 0.15],
                      "depth_scale_bias": 0.0035, "true_depth_scale_bias": 0.003}},
        {"case": "odometry-100", "table": "table1", "poses": "odometry", "frames": 100, "process_s": 12.0,
         "acquisition_s": 9.5, "peak_mb": 800, "accuracy": acc, "timings_s": {}, "scan": "scan-x",
         "baseline": {"process_s": 180.0, "peak_mb": 9000, "mode": "odometry", "accuracy": acc}, "speedup": 15.0},
    ]
    t = {x["what"]: x["ok"] for x in check_targets(rows)}
    assert t["hybrid-8 harsh: mean <= half of robot-8 harsh"] is True
    assert t["hybrid-8 harsh: hand-eye recovered within 0.5 mm / 0.1 deg"] is True
    assert t["odometry-100: whole run <= 10 s"] is False
    assert t["odometry-100: >= 10x the straightforward pipeline"] is True
    doc = markdown({"rows": rows, "quick": False, "machine": "test", "date": "today", "targets": check_targets(rows)},
                   BenchOptions())
    assert "**FAIL**: odometry-100: whole run <= 10 s" in doc and "**15.0x**" in doc
    assert "864.00" in doc  # the papers' figure beside ours
