"""cadless: from RGB-D scans on a robot to a force-controlled robot program, with no CAD.

The stages live in sub-packages named after the pipeline (``scan``, ``poses``, ``fuse``,
``segment``, ``select``, ``toolpath``, ``robot``, ``evaluate``, ``report``); only
:mod:`cadless.pipeline` chains them.
"""

__version__ = "0.1.0"

from cadless import o3d_lazy as _o3d_lazy

_o3d_lazy.install()  # Open3D's Plotly/Dash viewer on first use only: ~0.3 s off every start
