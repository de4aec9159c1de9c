"""Workpiece extraction: table plane, working-area crop, outlier removal, clustering."""
