"""Area selection: which part of the workpiece to work (centre, face, edges, colour, box)."""

from cadless.select.registry import SELECTORS, register_selector, select_regions
from cadless.select.types import Region

__all__ = ["SELECTORS", "Region", "register_selector", "select_regions"]
