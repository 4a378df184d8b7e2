"""A disinfection job end to end: request → plan → execution → verdict → report.

The composition layer: the plan holds the region, lanes, speed, robot motion and predicted dose; the
execution runs on a robot backend with the executed dose accumulated live. The CLI and the web app
drive jobs through this package and nothing else.
"""

from __future__ import annotations

from app.job.execution import ExecState, JobExecution, execute_job
from app.job.maps import SUPPORT_BAND_M, DoseMaps, ExecutionResult, maps_from
from app.job.plan import JobPlan, plan_job, plan_touch_up, preview_path, warm_up
from app.job.request import JobRequest, ResolvedDose, resolve_dose, resolve_required_dose

__all__ = [
    "SUPPORT_BAND_M",
    "DoseMaps",
    "ExecState",
    "ExecutionResult",
    "JobExecution",
    "JobPlan",
    "JobRequest",
    "ResolvedDose",
    "execute_job",
    "maps_from",
    "plan_job",
    "plan_touch_up",
    "preview_path",
    "resolve_dose",
    "resolve_required_dose",
    "warm_up",
]
