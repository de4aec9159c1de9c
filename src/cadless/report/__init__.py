"""The HTML report: one self-contained ``report.html`` per run."""

from cadless.report.html import ReportConfig, build_report, refresh_report, write_report

__all__ = ["ReportConfig", "build_report", "refresh_report", "write_report"]
