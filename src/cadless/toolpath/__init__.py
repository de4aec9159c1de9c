"""Tool paths: planners (zigzag, edge, spot), modifiers and the trajectory types."""
