"""Human-readable job reports (HTML with embedded plots) and their JSON twin."""

from cellsvc.reports.html import ReportLimits, ReportScene, build_report

__all__ = ["ReportLimits", "ReportScene", "build_report"]
