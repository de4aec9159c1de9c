"""What a run reports while it happens, for a live view (``cadless run --view`` / ``--rerun``).

:func:`cadless.pipeline.run` calls an observer's methods as the stages produce their
results; :class:`RunObserver` is the protocol and :class:`NullObserver` the default that
ignores everything. Observers run in the pipeline's thread: they must only copy or encode
what they get and return quickly (the viewer serves it from its own thread).
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np


class RunObserver(Protocol):
    def scan(self, scan: Any) -> None:
        """The scan folder was read (:class:`~cadless.scan.folder.Scan`: camera, frames)."""

    def working_volume(self, box: Any, source: str) -> None:
        """The working volume (:class:`~cadless.geometry.AxisBox`, base frame, metres) and where it came from."""

    def frame(self, index: int, color: np.ndarray, depth: np.ndarray, cam2base: np.ndarray, camera: Any) -> None:
        """One frame is being fused: (H, W, 3) uint8 RGB, (H, W) uint16 depth, its 4x4 ``cam2base``."""

    def model(self, mesh: Any) -> None:
        """The fused model (:class:`~cadless.surface.Mesh`, base frame)."""

    def workpiece(self, points: Any) -> None:
        """The extracted workpiece (:class:`~cadless.surface.PointSet`, base frame)."""

    def trajectory(self, traj: Any) -> None:
        """The planned :class:`~cadless.toolpath.types.Trajectory` (None when planning failed)."""

    def finished(self, out: Any, error: str | None = None) -> None:
        """The run folder is written (``error`` None), or the run failed with ``error``."""


class NullObserver:
    """Ignores every report (the default of :func:`cadless.pipeline.run`)."""

    def scan(self, scan: Any) -> None: ...

    def working_volume(self, box: Any, source: str) -> None: ...

    def frame(self, index: int, color: np.ndarray, depth: np.ndarray, cam2base: np.ndarray, camera: Any) -> None: ...

    def model(self, mesh: Any) -> None: ...

    def workpiece(self, points: Any) -> None: ...

    def trajectory(self, traj: Any) -> None: ...

    def finished(self, out: Any, error: str | None = None) -> None: ...


class Observers:
    """Several observers as one (``--view`` and ``--rerun`` together)."""

    def __init__(self, *observers: Any):
        self.observers = [o for o in observers if o is not None]

    def __getattr__(self, name: str) -> Any:
        def call(*args: Any, **kw: Any) -> None:
            for o in self.observers:
                getattr(o, name)(*args, **kw)
        return call
