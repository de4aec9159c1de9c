"""Each extension point takes one new file plus one registration line (docs/architecture.md).

Every test writes a plug-in module (the "one new file": the implementation and, as its last
line, the registration) into a temporary folder, imports it, and drives the new entry
through the public API and the command line, as a user's plug-in would be. The registries
are restored afterwards.
"""

from __future__ import annotations

import importlib
import sys
import textwrap
from types import SimpleNamespace

import numpy as np
import pytest

from cadless.poses.source import POSE_SOURCES
from cadless.robot.execution.backend import BACKENDS
from cadless.robot.exporters import EXPORT_FORMATS, EXPORTERS
from cadless.scan.importers import READERS
from cadless.select.registry import SELECTORS
from cadless.toolpath.planners import ESTIMATES, PLANNERS
from synthetic_scenes import box_points, zigzag_trajectory

REGISTRIES = (POSE_SOURCES, BACKENDS, EXPORT_FORMATS, EXPORTERS, READERS, SELECTORS, ESTIMATES, PLANNERS)


@pytest.fixture
def plugin(tmp_path, monkeypatch):
    """``plugin(name, source)``: write ``name.py`` and import it; registries restored after."""
    saved = [dict(r) for r in REGISTRIES]
    monkeypatch.syspath_prepend(str(tmp_path))

    def load(name, source):
        (tmp_path / f"{name}.py").write_text(textwrap.dedent(source))
        return importlib.import_module(name)

    yield load
    for registry, before in zip(REGISTRIES, saved):
        registry.clear()
        registry.update(before)
    for name in [m for m in sys.modules if m.startswith("dummy_")]:
        del sys.modules[name]


def _parse(argv):
    from cadless.cli import _parser

    return _parser().parse_args(argv)


def test_a_planner(plugin):
    plugin("dummy_planner", '''
        import numpy as np
        from cadless.toolpath.planners import register_planner
        from cadless.toolpath.types import ToolPath

        def plan_line(region, spec):
            """One straight pass through the region's centroid along base x."""
            c = region.points.points_m.mean(axis=0)
            x = np.arange(-0.01, 0.0101, spec.point_spacing_m)
            return [ToolPath.contact_only(c + np.outer(x, [1.0, 0.0, 0.0]), np.tile(region.mean_normal, (len(x), 1)),
                                          region.label)]

        register_planner("line", plan_line)
    ''')
    from cadless.toolpath.job import plan_job_from
    from cadless.toolpath.plan import plan_trajectory

    traj = plan_trajectory(box_points(), plan_job_from(area={"mode": "center"}, path={"pattern": "line"}))
    contact = traj.positions_m[traj.contact]
    assert traj.n_segments == 1 and np.ptp(contact[:, 1]) < 1e-3            # one line along x
    assert np.ptp(contact[:, 0]) == pytest.approx(0.020, abs=2.5e-3)
    assert contact[:, 2] == pytest.approx(0.040, abs=5e-4)                  # on the box top


def test_a_selector(plugin):
    plugin("dummy_selector", '''
        from cadless.errors import EmptyRegionError
        from cadless.jobspec import MM, read_number
        from cadless.select.registry import register_selector
        from cadless.select.types import Region

        def select_above(workpiece, spec):
            """The points above a height (base frame)."""
            mask = workpiece.points_m[:, 2] > spec.option("above_m")
            if mask.sum() < 20:
                raise EmptyRegionError(f"area {spec.describe()}: nothing above")
            return [Region(workpiece.subset(mask), spec.label)]

        def parse(d, where):
            return {"above_m": read_number(d, "above_mm", where, 10.0) * MM}

        register_selector("above", select_above, ("above_mm",), parse, lambda s: f"above {s.option('above_m')} m")
    ''')
    from cadless.errors import ConfigError
    from cadless.select.registry import parse_area, select_regions

    spec = parse_area({"mode": "above", "above_mm": 39.5})
    assert spec.describe() == "above 0.0395 m"
    (region,) = select_regions(box_points(), spec)
    assert region.points.points_m[:, 2].min() > 0.0395                      # the top face only
    with pytest.raises(ConfigError, match=r"area: unknown keys \['size_mm'\]"):
        parse_area({"mode": "above", "size_mm": [1, 2]})


def test_a_pose_source(plugin):
    plugin("dummy_poses", '''
        import numpy as np
        from cadless.poses.source import PoseResult, register_pose_source

        def still(scan, colors, depths, options):
            """Every camera at the base origin (a test source)."""
            return PoseResult(np.tile(np.eye(4), (len(scan.frames), 1, 1)), tuple(range(len(scan.frames))),
                              {"why": "a test"}, used="still")

        register_pose_source("still", still)
    ''')
    from cadless.config import RunConfig
    from cadless.poses.source import PoseOptions, camera_poses

    assert RunConfig(poses="still").check().poses == "still"
    assert not RunConfig(poses="still").early_working_volume                # not robot poses
    assert _parse(["run", "SCAN", "--out", "OUT", "--poses", "still"]).poses == "still"
    res = camera_poses("still", SimpleNamespace(frames=[0, 1, 2]), [], [], PoseOptions())
    assert res.cam2base.shape == (3, 4, 4) and res.used == "still"


def test_an_importer(plugin, tmp_path):
    plugin("dummy_importer", '''
        from cadless.scan.importers import register_reader

        def read_nothing(src, cfg):
            raise NotImplementedError(f"read {src.name}")

        register_reader("nothing", read_nothing)
    ''')
    from cadless.scan.importers import read_dataset

    assert _parse(["import", "SRC", "OUT", "--format", "nothing"]).format == "nothing"
    (tmp_path / "rec").mkdir()
    with pytest.raises(NotImplementedError, match="read rec"):
        read_dataset(tmp_path / "rec", "nothing")


def test_an_exporter(plugin, tmp_path):
    plugin("dummy_exporter", '''
        from cadless.robot.exporters import register_exporter

        def waypoints_txt(traj, ctx):
            return "\\n".join(f"{x:.4f} {y:.4f} {z:.4f}" for x, y, z in traj.positions_m) + "\\n"

        register_exporter("waypoints.txt", waypoints_txt, fmt="txt")
    ''')
    from cadless.robot.exporters import export

    traj = zigzag_trajectory([0.0, -0.47, 0.04], (0.02, 0.01), speed_m_s=0.005)  # touch-stop speed in the limits
    (path,) = export(traj, tmp_path, names=("waypoints.txt",))
    rows = np.loadtxt(path)
    assert rows.shape == (len(traj), 3) and rows == pytest.approx(traj.positions_m, abs=1e-4)
    assert _parse(["export", "OUT", "--format", "txt"]).format == "txt"


def test_an_execution_backend(plugin):
    plugin("dummy_backend", '''
        import numpy as np
        from cadless.robot.execution.backend import ExecutionLog, register_backend

        class Ideal:
            """Follows every waypoint exactly, with the commanded force."""

            name = "ideal"

            def execute(self, trajectory, progress=None):
                t = np.arange(len(trajectory)) * 0.1
                return ExecutionLog(t, trajectory.positions_m, trajectory.force_n, trajectory.force_n,
                                    trajectory.contact, np.zeros(len(t)), np.arange(len(t)), {"backend": self.name})

        register_backend("ideal", lambda **kwargs: Ideal())
    ''')
    from cadless.robot.execution.backend import ExecutionBackend, get_backend

    backend = get_backend("ideal", heightfield=None)
    assert isinstance(backend, ExecutionBackend)
    traj = zigzag_trajectory([0.0, -0.47, 0.04], (0.02, 0.01), force_n=5.0)
    log = backend.execute(traj)
    assert log.force_n[log.following] == pytest.approx(5.0) and len(log) == len(traj)
    with pytest.raises(KeyError, match="unknown execution backend 'none'"):
        get_backend("none")
