"""Scans: the scan-folder format, the simulated cell, importers and live capture."""

from cadless.camera import CameraIntrinsics
from cadless.scan.folder import Scan, ScanFrame, ScanWriter, load_frame, read_scan

__all__ = ["CameraIntrinsics", "Scan", "ScanFrame", "ScanWriter", "load_frame", "read_scan"]
