"""The report's camera-pose section and the pose warnings a user must not miss."""

from __future__ import annotations

from types import SimpleNamespace

from cadless.pipeline import pose_warnings
from cadless.report.poses import poses_section

CAL = {"status": "recalibrate", "applied": True, "correction_translation_m": 0.0012, "correction_rotation_rad": 0.002,
       "depth_scale_bias": 0.003, "observable_correction": {"translation_m": 0.0009, "rotation_rad": 0.0026},
       "disagreement_rms_m": {"before": 0.0006, "after": 0.0001},
       "unobservable": ["depth scale with translation along the camera's optical axis"],
       "advice": "add a view at another distance from the part", "reason": ""}


def test_section_names_the_source_the_verdict_and_what_is_not_observable():
    html = "".join(poses_section({"pose_source": "auto", "poses": {"used": "hybrid", "why": "observable",
                                                                   "calibration": CAL}}))
    assert "Camera poses" in html and "hybrid (asked: auto)" in html
    assert "recalibrate" in html and "class='warn'" in html
    assert "optical axis" in html and "add a view at another distance" in html
    assert "0.90 mm / 0.149 deg" in html                   # the part the views pin down


def test_section_lists_dropped_odometry_frames_and_pose_accuracy():
    p = {"used": "odometry", "keyframes": 9, "skipped_frames": [4],
         "failures": [{"frames": [4, 3], "reason": "overlap 0.1 < odometry.min_overlap 0.3"}]}
    pa = {"frames": 10, "ate_m": {"rmse": 0.0012}, "ate_aligned_m": {"rmse": 0.0008}, "ate_share_of_path": 0.004,
          "rpe_translation_m": {"rmse": 0.0003}, "rpe_rotation_rad": {"rmse": 0.0001}}
    html = "".join(poses_section({"pose_source": "odometry", "poses": p, "pose_accuracy": pa}))
    assert "frame 4 -&gt; 3" in html and "min_overlap" in html
    assert "1.20 / 0.80 mm" in html and "0.40 %" in html
    assert poses_section({}) == []


def test_pose_warnings_name_a_calibration_that_is_off_and_dropped_frames():
    w = pose_warnings(SimpleNamespace(info={"calibration": CAL}))
    assert len(w) == 1 and "recalibrate the cell" in w[0] and "0.90 mm" in w[0]
    assert pose_warnings(SimpleNamespace(info={"calibration": {**CAL, "status": "ok"}})) == []
    w = pose_warnings(SimpleNamespace(info={"skipped_frames": [3, 7]}))
    assert len(w) == 1 and "[3, 7]" in w[0]
