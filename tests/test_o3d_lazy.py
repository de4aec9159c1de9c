"""Open3D's Plotly/Dash viewer is deferred to first use, and still works when used."""

import os
import subprocess
import sys

PROBE = """
import sys, cadless, open3d as o3d, numpy as np
print("dash" in sys.modules)
cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.random.default_rng(0).random((5, 3))))
fig = o3d.visualization.get_plotly_fig([cloud])
print(type(fig).__name__, len(fig.data), "dash" in sys.modules)
"""


def _probe(**env: str) -> list[str]:
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, check=True,
                         env={**os.environ, **env}, timeout=120)
    return out.stdout.split("\n")


def test_open3d_import_skips_dash_and_the_viewer_still_works() -> None:
    lines = _probe(CADLESS_EAGER_OPEN3D="0")
    assert lines[0] == "False"               # import open3d did not pull in dash
    assert lines[1] == "Figure 1 True"       # first use loads the real viewer and delegates


def test_eager_switch_keeps_open3d_unchanged() -> None:
    assert _probe(CADLESS_EAGER_OPEN3D="1")[0] == "True"
