"""A finished run of the simulated box, shared by the viewer tests."""

from __future__ import annotations

import pytest

from cadless.cli import main
from cadless.scan.simulate import SimConfig, simulate


@pytest.fixture(scope="session")
def box_run(tmp_path_factory):
    """A finished run of the simulated box (5 views, half resolution, default 1.3 mm voxels)."""
    root = tmp_path_factory.mktemp("pick")
    scan, out = root / "scan", root / "run"
    simulate(scan, SimConfig(workpiece="box", views=5, image_scale=0.5, preset="d415", seed=3), progress=False)
    assert main(["run", str(scan), "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="session")
def box_scan(box_run):
    return box_run.parent / "scan"
