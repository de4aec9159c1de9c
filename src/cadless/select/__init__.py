"""Which part of the workpiece to work: centre, face, edges, colour, box."""

from cadless.select.regions import SELECTORS, Region, select_regions

__all__ = ["SELECTORS", "Region", "select_regions"]
