"""Settings of the gap analysis (the ``gaps`` section of ``config.yaml``); no heavy imports."""

from __future__ import annotations

from dataclasses import dataclass, field

from cadless.errors import InputError
from cadless.gaps.observed import GRAZING_DEG, MAX_INCIDENCE_DEG
from cadless.gaps.space import SpaceConfig


@dataclass(frozen=True)
class GapConfig:
    """What counts as a gap (``gaps`` section of ``config.yaml``).

    Attributes
    ----------
    enabled : bool
        ``cadless run`` analyses the gaps and writes ``gaps.json`` (0.2-0.5 s).
    space : SpaceConfig
        The seen/unseen voxel grid.
    min_patch_area_m2 : float
        Smaller connected pieces are not reported (25 mm^2: four voxels of the grid; a
        single unknown voxel between seen ones is a sampling miss, not a hole).
    grazing_deg : float
        Surface seen only beyond this incidence is weak (see :mod:`cadless.gaps.observed`).
    max_incidence_deg : float
        Steepest incidence at which a view sees a surface.
    surface_cell_m : float
        Cell of the clustering of weak-surface points into patches.
    vicinity_margin_m : float
        The workpiece's bounds, widened by this, are where an unseen patch is a hole in
        the workpiece (``on: workpiece``) rather than unseen surroundings.
    """

    enabled: bool = True
    space: SpaceConfig = field(default_factory=SpaceConfig)
    min_patch_area_m2: float = 25e-6
    grazing_deg: float = GRAZING_DEG
    max_incidence_deg: float = MAX_INCIDENCE_DEG
    surface_cell_m: float = 0.004
    vicinity_margin_m: float = 0.01

    def check(self) -> GapConfig:
        self.space.check()
        if not (0.0 <= self.min_patch_area_m2 < 1.0):
            raise InputError(f"gaps.min_patch_area_m2: expected 0-1 m^2, got {self.min_patch_area_m2!r}")
        if not (0.0 < self.grazing_deg < self.max_incidence_deg <= 90.0):
            raise InputError(f"gaps.grazing_deg / max_incidence_deg: expected 0 < grazing < max <= 90 deg, got "
                             f"{self.grazing_deg!r} / {self.max_incidence_deg!r}")
        if not (0.0005 <= self.surface_cell_m <= 0.05) or not (0.0 <= self.vicinity_margin_m <= 0.2):
            raise InputError(f"gaps.surface_cell_m (0.5-50 mm) / vicinity_margin_m (0-200 mm) out of range: "
                             f"{self.surface_cell_m!r} / {self.vicinity_margin_m!r}")
        return self
