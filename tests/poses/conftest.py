"""Fixtures of the pose-source tests: short simulated sequences with ground truth."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from cadless.scan.folder import load_frame, read_scan
from cadless.scan.simulate import ContinuousConfig, SimConfig, simulate


@dataclasses.dataclass(frozen=True, eq=False)
class Sequence:
    scan: object
    colors: list
    depths: list
    cam2base_true: np.ndarray
    truth: dict


def _sequence(path, n):
    scan = read_scan(path)
    scan = dataclasses.replace(scan, frames=scan.frames[:n])
    colors, depths = zip(*[load_frame(scan, i) for i in range(n)])
    truth = json.loads((path / "truth" / "truth.json").read_text())
    c = np.array([f["cam2base"] for f in truth["frames"][:n]])
    return Sequence(scan, list(colors), list(depths), c, truth)


@pytest.fixture(scope="session")
def sweep(tmp_path_factory):
    """The first 12 frames (14 mm apart) of the papers' continuous sweep, 320x180, d415."""
    out = tmp_path_factory.mktemp("poses") / "sweep"
    simulate(out, SimConfig(mode="continuous", continuous=ContinuousConfig(n_frames=100, speed_m_s=0.15),
                            image_scale=0.25, seed=5), progress=False)
    return _sequence(out, 12)


@pytest.fixture(scope="session")
def harsh_views(tmp_path_factory):
    """8 stop-and-go views at 640x360 on the harsh preset (0.8 mm / 0.15 deg hand-eye error)."""
    out = tmp_path_factory.mktemp("poses") / "harsh"
    simulate(out, SimConfig(views=8, preset="harsh", image_scale=0.5, seed=2), progress=False)
    return out
