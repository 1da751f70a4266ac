"""Review pages of runs: ``runs/<name>/report.html`` (figures + page) and ``runs/index.html``."""

from robot_app.report.build import write_index, write_report

__all__ = ["write_index", "write_report"]
