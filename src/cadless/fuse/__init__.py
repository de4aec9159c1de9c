"""TSDF integration of RGB-D frames and surface extraction."""
