"""The pick page's server side without a browser: what a bad or empty area answers, and what
Save writes."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import yaml

from cadless.errors import ConfigError, InputError
from cadless.view.pick import PickSession


def _area(**kw):
    return {**kw, "path": {"pattern": "zigzag", "stepover_mm": 5, "point_spacing_mm": 2},
            "process": {"speed_mm_s": 20, "force_n": 10}}


@pytest.fixture
def session(box_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(box_run, run)
    return PickSession(run, tmp_path / "job.yaml")


def test_a_refused_or_empty_area_is_an_answer_not_an_error(session):
    top = _area(mode="face", face="top")
    res = session.plan([{**top, "process": {"speed_mm_s": 20, "force_n": 50}}])
    assert res["ok"] is False and "force_n" in res["error"] and "30 N" in res["error"]
    far = _area(mode="polygon", points_mm=[[500, 500, 0], [520, 500, 0], [510, 520, 0]])
    res = session.plan([top, far])
    assert res["ok"] is False and "polygon" in res["error"] and res["error"].count("\n") == 0
    res = session.plan([top])
    assert res["ok"] and res["summary"]["segments"] == 1 and res["summary"]["estimated_time_s"] > 60


def test_picks_name_the_face_and_the_colour_under_a_ray(session):
    wp = session.workpiece
    top = wp.points_m[wp.normals[:, 2] > 0.95].mean(axis=0) * 1e3
    down = [*(top + [0, 0, 300]), 0, 0, -1]
    sideways = [top[0], top[1] + 400, top[2] - 20, 0, -1, 0]     # toward the front face, from the base side
    miss = [top[0] + 900, top[1], top[2] + 300, 0, 0, 1]
    hits = session.pick([down, sideways, miss])["hits"]
    assert hits[0]["face"] == "top" and abs(hits[0]["point_mm"][2] - top[2]) < 2.0
    assert hits[1]["face"] == "front" and hits[2] is None
    assert len(hits[0]["rgb"]) == 3 and np.allclose(hits[0]["normal"], [0, 0, 1], atol=0.2)
    with pytest.raises(InputError, match="rays"):
        session.pick([[0, 0, 0]])


def test_save_writes_the_job_it_planned_and_keeps_the_tool(session, tmp_path):
    session.job = type(session.job)(**{**session.job.__dict__, "tool": {"tcp_mm": [0, 0, 120]}})
    areas = [_area(mode="face", face="top", label="top")]
    res = session.plan(areas)
    saved = session.save(areas)
    doc = yaml.safe_load((tmp_path / "job.yaml").read_text())
    assert doc["tool"] == {"tcp_mm": [0, 0, 120]} and doc["areas"][0]["label"] == "top"
    assert (tmp_path / "job.yaml").read_text() == res["job_yaml"] and saved["info"]["segments"] == 1
    with pytest.raises(ConfigError):
        session.save([])
