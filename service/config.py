"""Constants of the service; its settings live in solver_core.settings (one class for
every TRIFOCAL_* variable) and are re-exported here."""

from __future__ import annotations

from solver_core.settings import Settings, get_settings

__all__ = ["ESTIMATE_TASK", "SOLVE_TASK", "Settings", "get_settings"]

# The function a worker runs for one job, by dotted path (the API never imports it).
SOLVE_TASK = "worker.tasks.solve_job"
# ... for one robust estimation (POST /v1/estimations)
ESTIMATE_TASK = "worker.tasks.estimate_job"
