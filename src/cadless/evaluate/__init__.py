"""Evaluation: distance to CAD, coverage of the visible surface, and the accuracy metrics."""
